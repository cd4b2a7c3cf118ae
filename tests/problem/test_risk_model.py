"""The risk model is part of the contract: rows carry their zone, robot and ε; reports read them.

- every danger row knows its zone, robot and the ε it enforces, and its margin factor is the
  risk model's k(ε);
- the risk frame's ``eps`` is what the formulation enforces, ``eps_scenario`` the zone's own,
  ``margin`` the formulation's rows (for the paper's formulation: exactly the paper's g, h),
  ``p_any`` the union risk 1 − Π_l (1 − P_l);
- ``cantelli``'s margin is Cantelli's, ``bonferroni``'s shares never exceed the joint budget and
  its executed steps keep the union risk within it; the escape control reads the
  formulation's rows.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import ndtri

import scp_dzone as sd
from scp_dzone.formulations.bonferroni import Bonferroni
from scp_dzone.formulations.cantelli import CantelliBound
from scp_dzone.loop.planner import escape_control
from scp_dzone.maths import risk
from scp_dzone.problem.restriction import row_layout, row_margins
from scp_dzone.problem.risk_model import GAUSSIAN, Promise
from scp_dzone.reporting.result import RISK_TOL


def test_rows_know_zone_robot_and_the_eps_they_enforce():
    sc = sd.load_scenario("paper-mixed")
    lay = row_layout(sc)
    for kind, zones in (("sensing", sc.sensing_zones), ("comm", sc.comm_zones)):
        for k, zone in enumerate(zones):
            mine = (lay.is_comm == (kind == "comm")) & (lay.zone == k)
            assert mine.any()
            np.testing.assert_array_equal(lay.eps[mine], zone.eps[lay.robot[mine]])
            np.testing.assert_allclose(lay.mu[mine], np.broadcast_to(zone.mean, (mine.sum(), 2)))
    np.testing.assert_allclose(lay.quantile, ndtri(1.0 - lay.eps), rtol=1e-14)


def test_a_budget_split_and_another_risk_model_reach_the_rows():
    sc = sd.load_scenario("paper-mixed")
    split = {("sensing", k): z.eps / 4 for k, z in enumerate(sc.sensing_zones)}
    split |= {("comm", k): z.eps / 4 for k, z in enumerate(sc.comm_zones)}
    lay = row_layout(sc, risk_model=CantelliBound(), eps=split)
    np.testing.assert_allclose(lay.eps, row_layout(sc).eps / 4, rtol=1e-15)
    np.testing.assert_allclose(lay.quantile, np.sqrt((1 - lay.eps) / lay.eps), rtol=1e-15)
    # Promise.eps_of reads the per-robot ε of one zone back.
    zone = sc.sensing_zones[0]
    np.testing.assert_allclose(Promise(rows=lay).eps_of("sensing", 0, sc.M), zone.eps / 4)


def test_cantelli_bounds_every_distribution_of_the_moments():
    """One-sided Chebyshev at its worst: a two-point law attains 1/(1 + k²) = ε exactly."""
    for eps in (0.01, 0.05, 0.3, 0.7):
        k = CantelliBound().quantile(np.array([eps]))[0]
        assert 1.0 / (1.0 + k**2) == pytest.approx(eps, rel=1e-12)
        # Two points: -1/k with mass k²/(1+k²), k with 1/(1+k²): mean 0, variance 1.
        p_hi = 1.0 / (1.0 + k**2)
        mean = p_hi * k + (1 - p_hi) * (-1 / k)
        var = p_hi * k**2 + (1 - p_hi) / k**2 - mean**2
        assert mean == pytest.approx(0.0, abs=1e-12) and var == pytest.approx(1.0, rel=1e-12)
        assert k >= GAUSSIAN.quantile(np.array([eps]))[0]  # wider than the Gaussian's


@pytest.fixture(scope="module")
def mixed_runs():
    return {
        name: sd.simulate("paper-mixed", formulation=name, steps=12, seed=0, **settings)
        for name, settings in (
            ("paper-baseline", {}),
            ("cantelli", {}),
            ("bonferroni", {"allocation": "iterative"}),
        )
    }


def test_the_papers_risk_frame_keeps_the_papers_margins(mixed_runs):
    run = mixed_runs["paper-baseline"]
    r, sc = run.risk, run.scenario
    np.testing.assert_array_equal(r["eps"], r["eps_scenario"])
    for step, x in run.robots.groupby("step")[["x", "y"]]:
        pos = x.to_numpy()
        at = r[r["step"] == step]
        for k, zone in enumerate(sc.sensing_zones):
            g = risk.sensing_margin(pos, zone.mean, zone.cov, zone.radius, zone.eps)
            got = at[at["zone"] == f"sensing_{k}"].sort_values("robot")["margin"]
            np.testing.assert_allclose(got, g, rtol=1e-12, atol=1e-12)
        c_star = risk.comm_radius(pos, sc.robots.comm_range)
        for k, zone in enumerate(sc.comm_zones):
            h = risk.comm_margin(pos, c_star, zone.mean, zone.cov, zone.delta, zone.eps)
            got = at[at["zone"] == f"comm_{k}"].sort_values("robot")["margin"]
            np.testing.assert_allclose(got, h, rtol=1e-12, atol=1e-12)


def test_union_risk_is_one_minus_the_product_of_the_misses(mixed_runs):
    r = mixed_runs["paper-baseline"].risk
    expected = 1 - r.groupby(["step", "robot"])["probability"].apply(lambda p: np.prod(1 - p))
    got = r.groupby(["step", "robot"])["p_any"].first()
    np.testing.assert_allclose(got, expected, rtol=1e-13, atol=1e-15)
    assert r["eps_any"].isna().all()  # a per-zone promise has no joint ε


def test_cantellis_frame_reports_its_own_margins(mixed_runs):
    run = mixed_runs["cantelli"]
    lay = row_layout(run.scenario, risk_model=CantelliBound())
    r = run.risk
    for step, x in run.robots.groupby("step")[["x", "y"]]:
        m = row_margins(lay, x.to_numpy())
        at = r[(r["step"] == step) & (r["zone"] == "sensing_0")].sort_values("robot")
        sensing0 = (~lay.is_comm) & (lay.zone == 0)
        np.testing.assert_allclose(at["margin"], m[sensing0], rtol=1e-12, atol=1e-12)
    executed = r[r["step"] > 0]
    assert (executed["probability"] <= executed["eps"] + RISK_TOL).all()


def test_bonferroni_keeps_its_shares_within_the_joint_budget(mixed_runs):
    run = mixed_runs["bonferroni"]
    r = run.risk
    per = r.groupby(["step", "robot"]).agg(total=("eps", "sum"), joint=("eps_any", "first"))
    assert (per["total"] <= per["joint"] * (1 + 1e-12)).all()
    executed = r[r["step"] > 0].drop_duplicates(["step", "robot"])
    assert (executed["p_any"] <= executed["eps_any"] + RISK_TOL).all()
    assert run.union_risk["violated_steps"] == 0
    # Iterative allocation moved budget: some share left the equal split.
    n = len(run.scenario.sensing_zones) + len(run.scenario.comm_zones)
    assert not np.allclose(r["eps"], r["eps_any"] / n)


def test_bonferroni_equal_split_and_the_joint_eps_setting():
    sc = sd.load_scenario("paper-mixed")
    planner = sd.Planner(sc, formulation="bonferroni", joint_eps=0.09)
    form = planner.formulation
    assert isinstance(form, Bonferroni)
    n = len(sc.sensing_zones) + len(sc.comm_zones)
    np.testing.assert_allclose(form.promise().rows.eps, 0.09 / n)
    np.testing.assert_allclose(form.promise().joint_eps, 0.09)
    with pytest.raises(sd.SettingsError, match="allocation"):
        sd.Planner(sc, formulation="bonferroni", allocation="greedy")


def test_escape_control_reads_the_formulations_rows():
    """A robot outside the paper's margin but inside Cantelli's wider one escapes only under
    Cantelli's rows."""
    sc = sd.load_scenario("paper-sensing-1")
    zone = sc.sensing_zones[0]
    a = np.array([1.0, 0.0])
    sigma = float(np.sqrt(a @ zone.cov @ a))
    eps = float(zone.eps[0])
    # Between the two margins: clearance r + 1.1·Φ⁻¹(1−ε)σ, below r + k_C(ε)σ.
    gap = zone.radius + 1.1 * float(ndtri(1 - eps)) * sigma
    assert gap < zone.radius + float(np.sqrt((1 - eps) / eps)) * sigma
    x = np.repeat(zone.mean[None] - gap * a, sc.M, axis=0) + np.arange(sc.M)[:, None] * [0, 1e-3]
    _, inside_paper = escape_control(sc, x)
    _, inside_cantelli = escape_control(sc, x, row_layout(sc, risk_model=CantelliBound()))
    assert not inside_paper.any() and inside_cantelli.all()
