"""`tightness`: its probabilities and clearances against independent computations."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import binom, ncx2, norm

from scp_dzone.studies.runner import Backend, run_study
from scp_dzone.studies.tightness import STUDY, covariance, tightness_rows

#: brentq's xtol in the study; the probabilities it inverts are accurate to 1e-10.
CLEARANCE_TOL = 1e-8
#: Columns results.parquet must have (documented in studies/tightness.py).
REQUIRED = [
    "kind",
    "distance",
    "angle",
    "radius",
    "cov_xx",
    "cov_xy",
    "cov_yy",
    "eps",
    "p_exact",
    "p_halfspace",
    "p_mc1000",
    "clearance_exact",
    "clearance_halfspace",
]


def _rows(Sigma, radius=2.0, eps=0.1, seed=0):
    return tightness_rows(
        Sigma=Sigma,
        radius=radius,
        eps=eps,
        angles_deg=[0.0, 60.0, 135.0],
        distances=[1.0, 2.5, 3.0, 4.5],
        seed=seed,
    )


@pytest.mark.parametrize("s2", [0.05, 0.5, 2.0])
def test_isotropic_exact_probability_is_ncx2(s2):
    rows = _rows(covariance(s2, 1.0, 0.0))
    # ‖w‖²/σ² with w ~ N(m, σ²I) is non-central χ² with 2 dof and λ = ‖m‖²/σ².
    ref = ncx2.cdf(2.0**2 / s2, 2, rows["distance"] ** 2 / s2)
    np.testing.assert_allclose(rows["p_exact"], ref, rtol=0, atol=1e-9)


@pytest.mark.parametrize(("ratio", "ori"), [(4.0, 0.0), (10.0, 30.0), (4.0, 120.0)])
def test_anisotropic_exact_probability_agrees_with_monte_carlo(ratio, ori):
    Sigma = covariance(0.5, ratio, ori)
    rows = _rows(Sigma)
    n = 200_000
    rng = np.random.default_rng(7)
    th = np.radians(rows["angle"].to_numpy())
    x = rows["distance"].to_numpy()[:, None] * np.stack([np.cos(th), np.sin(th)], -1)
    src = rng.multivariate_normal(np.zeros(2), Sigma, size=n)  # zone mean at the origin
    inside = np.linalg.norm(src[None] - x[:, None], axis=-1) <= 2.0
    p_mc = inside.mean(axis=1)
    se = np.sqrt(np.maximum(p_mc * (1 - p_mc), 1 / n) / n)
    assert np.all(np.abs(rows["p_exact"] - p_mc) <= 5 * se)


def test_halfspace_bound_and_clearances_match_closed_forms():
    Sigma = covariance(0.5, 4.0, 30.0)
    eps, r = 0.1, 2.0
    rows = _rows(Sigma, radius=r, eps=eps)
    th = np.radians(rows["angle"].to_numpy())
    u = np.stack([np.cos(th), np.sin(th)], -1)
    s_a = np.sqrt(np.einsum("ni,ij,nj->n", u, Sigma, u))  # a = −u, aᵀΣa = uᵀΣu
    np.testing.assert_allclose(
        rows["p_halfspace"], norm.cdf((r - rows["distance"]) / s_a), rtol=1e-12, atol=1e-15
    )
    # eq. type_I_determin on the ray: aᵀ(μ − x) = t ≥ r + Φ⁻¹(1 − ε)·√(aᵀΣa).
    np.testing.assert_allclose(
        rows["clearance_halfspace"], r + norm.ppf(1 - eps) * s_a, atol=CLEARANCE_TOL
    )
    assert np.all(rows["p_halfspace"] >= rows["p_exact"] - 1e-10)  # the bound bounds
    assert np.all(rows["clearance_halfspace"] >= rows["clearance_exact"] - CLEARANCE_TOL)
    from scp_dzone.maths.risk import disk_probability

    for ang, c in rows.drop_duplicates("angle")[["angle", "clearance_exact"]].to_numpy():
        uk = np.array([math.cos(math.radians(ang)), math.sin(math.radians(ang))])
        assert disk_probability(-c * uk, Sigma, r) == pytest.approx(eps, abs=1e-7)


def test_misjudge_probability_is_binomial_and_mc_is_seeded():
    rows = _rows(covariance(0.5, 1.0, 0.0), eps=0.2)
    again = _rows(covariance(0.5, 1.0, 0.0), eps=0.2)
    assert rows["p_mc1000"].equals(again["p_mc1000"])  # seeded
    assert not rows["p_mc1000"].equals(
        _rows(covariance(0.5, 1.0, 0.0), eps=0.2, seed=1)["p_mc1000"]
    )
    k = 200  # 1000 samples, estimate ≤ 0.2 ⇔ at most 200 hits
    p = rows["p_exact"].to_numpy()
    ref = np.where(p <= 0.2, binom.sf(k, 1000, p), binom.cdf(k, 1000, p))
    np.testing.assert_allclose(rows["p_misjudge"], ref, rtol=1e-12)
    # The estimate is within 5 binomial standard errors of the exact probability.
    se = np.sqrt(np.maximum(p * (1 - p), 1e-3) / 1000)
    assert np.all(np.abs(rows["p_mc1000"] - p) <= 5 * se)


def test_quick_study_writes_the_documented_columns_and_tables(tmp_path):
    run = run_study(STUDY, quick=True, out=tmp_path, backend=Backend(jobs=1))
    assert run.ok
    res = run.results
    assert set(REQUIRED) <= set(res.columns)
    assert {"seed", "version", "scenario_hash", "cell", "error"} <= set(res.columns)
    comm = res[res["kind"] == "comm"]
    np.testing.assert_allclose(comm["radius"], comm["delta"] * comm["c_star"])
    assert set(res["kind"]) == {"sensing", "comm"}
    for name in ("results.parquet", "study.toml", "table.md", "table.tex", "table.csv"):
        assert (tmp_path / name).is_file(), name
    import pandas as pd

    main = pd.read_csv(tmp_path / "table.csv")
    assert list(main.columns) == [
        "kind",
        "sigma",
        "radius",
        "distance",
        "ratio_median",
        "ratio_max",
        "cases",
    ]
    assert (main["ratio_median"] >= 1 - 1e-9).all()  # the bound is an upper bound
    extra = pd.read_csv(tmp_path / "table-extra-clearance-of-the-half-space-bound.csv")
    assert (extra["extra_m_mean"] >= -CLEARANCE_TOL).all()
    noise = pd.read_csv(tmp_path / "table-the-paper-s-1000-sample-metric-against-eps.csv")
    assert set(noise.columns) >= {"kind", "eps", "misjudged", "expected_misjudged"}
    tex = (tmp_path / "table.tex").read_text()
    assert tex.count("\\begin{tabular}") == 3
