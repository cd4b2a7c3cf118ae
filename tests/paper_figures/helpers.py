"""Helpers of the figure tests: the image check, and small study-result frames in the column
contracts the study figures read.

The tightness cases are computed with :mod:`scp_dzone.maths.risk` (independently of the figure
code), so the figures' aggregates can be checked against real probabilities.
"""

from __future__ import annotations

import itertools

import numpy as np
import pandas as pd
from PIL import Image
from scipy.optimize import brentq

from scp_dzone import risk
from scp_dzone.paper_figures import style


def assert_image(path, figsize, dpi=style.DPI):
    """A PNG of the documented pixel size with real content (not one flat colour), and its
    PDF next to it."""
    with Image.open(path) as im:
        assert im.size == (round(figsize[0] * dpi), round(figsize[1] * dpi))
        grey = np.asarray(im.convert("L"), dtype=float) / 255.0
    assert grey.std() > 0.05  # a blank or near-blank canvas has a tiny spread
    assert np.mean(grey < 0.9) > 0.01  # at least 1 % of the pixels carry ink
    assert path.with_suffix(".pdf").read_bytes()[:5] == b"%PDF-"


def tightness_frame(
    sigmas=(0.2, 0.5, 1.0), distances=(2.5, 3.5, 4.5), radii=(1.0, 2.0), eps=(0.05, 0.2)
) -> pd.DataFrame:
    """Isotropic sensing cases (robot on the x axis) plus one anisotropic and one comm row."""
    rows = []
    for s, d, r, e in itertools.product(sigmas, distances, radii, eps):
        S = np.eye(2) * s * s
        m = np.array([-d, 0.0])  # w = x_S − x ~ N(μ − x, Σ), robot at μ + d·e1
        ce = brentq(
            lambda c, S=S, r=r, e=e: risk.disk_probability([-c, 0.0], S, r) - e, 0.0, r + 10 * s
        )
        rows.append(
            {
                "kind": "sensing",
                "distance": d,
                "angle": 0.0,
                "radius": r,
                "cov_xx": s * s,
                "cov_xy": 0.0,
                "cov_yy": s * s,
                "eps": e,
                "p_exact": risk.disk_probability(m, S, r),
                "p_halfspace": risk.halfspace_probability(m, S, r),
                "p_mc1000": risk.monte_carlo_disk_probability(m, S, r, 1000, 0),
                "clearance_exact": ce,
                "clearance_halfspace": r + risk.risk_quantile(e) * s,
            }
        )
    aniso = dict(rows[0], cov_xx=0.3, cov_xy=0.1, cov_yy=0.2)  # left out of the heat maps
    comm = dict(rows[0], kind="comm")
    return pd.DataFrame([*rows, aniso, comm])


FORMULATIONS = ("paper-baseline", "exact-integral", "deterministic")


def tradeoff_frame(seeds=(0, 1)) -> pd.DataFrame:
    """One row per cell as the tradeoff study writes it: a larger ε lowers the trace and
    raises the realised risk; the sensing scenario has ``max_p_sensing`` only, the comm one
    ``max_p_comm`` only; one failed cell (``error`` set, no metrics)."""
    rows = []
    cells = itertools.product(
        ("paper-sensing-1", "paper-comm-1"),
        FORMULATIONS,
        (0.05, 0.5),
        (0.05, 0.1, 0.2, 0.3),
        seeds,
    )
    for scen, f, sigma2, e, seed in cells:
        price = {"paper-baseline": 1.0, "exact-integral": 0.9, "deterministic": 1.3}[f]
        kind = "sensing" if "sensing" in scen else "comm"
        risk_ = (0.6 if f == "deterministic" else 0.9) * e * (1 - 0.01 * seed)
        rows.append(
            {
                "scenario": scen,
                "formulation": f,
                "sigma2": sigma2,
                "eps": e,
                "seed": seed,
                "error": "",
                "mean_trace": price * (0.2 + sigma2 / (1 + 10 * e)) + 0.01 * seed,
                f"max_p_{kind}": risk_,
            }
        )
    failed = {
        "scenario": "paper-comm-1",
        "formulation": "deterministic",
        "sigma2": 0.05,
        "eps": 0.05,
        "seed": 9,
        "error": "SolverError: every solver failed",
    }
    return pd.DataFrame([*rows, failed])


def formulations_frame(seeds=(0, 1, 2)) -> pd.DataFrame:
    """One row per cell (scenario × formulation × seed)."""
    rows = []
    names = (*FORMULATIONS, "risk-neutral", "multi-step-H3")
    for (n, f), scen, seed in itertools.product(
        enumerate(names), ("paper-mixed", "paper-sensing-1", "paper-comm-1"), seeds
    ):
        rows.append(
            {
                "scenario": scen,
                "variant": f,
                "formulation": f.removesuffix("-H3"),
                "seed": seed,
                "mean_trace": 0.1 + 0.01 * n + 0.002 * seed,
                "max_risk_ratio": 1.4 if f == "risk-neutral" else 0.8 + 0.02 * seed,
                "median_ms": 5.0 + 3 * n + seed,
            }
        )
    return pd.DataFrame(rows)
