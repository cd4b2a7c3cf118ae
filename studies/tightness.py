"""Study ``tightness``: how conservative the tangent half-space bound is (no planner).

A danger source x_S ~ N(μ, Σ); a robot at ``x = μ + d·(cos θ, sin θ)`` is inside the zone
when ‖x_S − x‖ ≤ r, i.e. ‖w‖ ≤ r with w ~ N(μ − x, Σ) (eq. integral_prob_typeI). Per row:

- ``p_exact``: the exact disk probability (:func:`~scp_dzone.maths.disk.disk_probability`);
- ``p_halfspace``: the tangent bound Φ((r − aᵀ(μ − x))/√(aᵀΣa)), a = (μ − x)/‖μ − x‖
  (eq. prob_ub_typeI), the quantity the paper's constraint eq. type_I_determin keeps ≤ ε;
- ``p_mc1000``: the paper's 1000-sample estimate (seeded by the cell's ``seed``), and
  ``p_misjudge``, the exact binomial probability that such an estimate puts the robot on
  the wrong side of ε;
- ``clearance_exact`` / ``clearance_halfspace``: the distances along the same ray at which
  the exact probability, and the bound, equal ε (0 if already ≤ ε at the mean). Both are
  non-increasing in the distance (Anderson's theorem for the exact one: a centred
  symmetric unimodal density, a symmetric convex set), so a bracketed Brent root is the
  one crossing.

For ``kind = "comm"`` the disk is the jamming disk of radius δ₂·c* with c* fixed (eq.
comm_prob_integrate, type_II_determin); ``radius`` then reads δ₂·c*.

Grid axes: ``kind``, ``sigma2`` (variance along the major axis), ``ratio`` (major/minor
variance; 1 is isotropic), ``orientation`` (major axis, degrees; only 0 for ratio 1),
``radius`` (sensing), ``delta`` and ``c_star`` (comm), ``eps``, ``seed``. The robot's
directions ``angle`` (degrees) and distances (multiples of the radius) are the rows;
``quick_rows`` (set by ``--quick``) takes 4 directions instead of 16.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import numpy as np
import pandas as pd
from scipy.optimize import brentq
from scipy.stats import binom

from scp_dzone import risk

from .study import Axes, Cell, Study

__all__ = ["MC_SAMPLES", "STUDY", "clearance", "covariance", "tightness_rows"]

#: The paper's Monte Carlo sample count (Sec. Simulations).
MC_SAMPLES = 1000
_DISTANCE_FACTORS = (1.25, 1.5, 2.0, 3.0, 4.0)
_ANGLES_FULL = tuple(22.5 * k for k in range(16))
_ANGLES_QUICK = (0.0, 45.0, 90.0, 135.0)
#: Below this the exact probability is too small for a meaningful ratio bound/exact.
_RATIO_FLOOR = 1e-12


def covariance(sigma2: float, ratio: float, orientation_deg: float) -> np.ndarray:
    """Σ = R diag(σ², σ²/ratio) Rᵀ, R the rotation by ``orientation_deg``."""
    c, s = math.cos(math.radians(orientation_deg)), math.sin(math.radians(orientation_deg))
    R = np.array([[c, -s], [s, c]])
    return R @ np.diag([sigma2, sigma2 / ratio]) @ R.T


def clearance(prob, eps: float, scale: float) -> float:
    """Smallest t ≥ 0 with ``prob(t) = eps`` for a non-increasing ``prob``; 0 if prob(0) ≤ ε.

    The bracket grows from ``scale`` by doubling until ``prob`` falls below ε; Brent's
    method then finds the crossing to 1e-10 m.
    """
    if prob(0.0) <= eps:
        return 0.0
    hi = max(scale, 1e-3)
    for _ in range(200):
        if prob(hi) < eps:
            break
        hi *= 2.0
    else:  # prob never falls below eps: no finite clearance
        return math.inf
    return float(brentq(lambda t: prob(t) - eps, 0.0, hi, xtol=1e-10, rtol=1e-12))


def _misjudge(p_exact: np.ndarray, eps: float) -> np.ndarray:
    """P(the 1000-sample estimate lands on the other side of ε than p_exact)."""
    k = math.floor(MC_SAMPLES * eps + 1e-9)  # estimate ≤ ε ⇔ hits ≤ k
    # sf, not 1 − cdf: the tail far from ε would cancel to 0.
    return np.where(
        p_exact <= eps, binom.sf(k, MC_SAMPLES, p_exact), binom.cdf(k, MC_SAMPLES, p_exact)
    )


def _ray_clearance(
    u: np.ndarray, Sigma: np.ndarray, radius: float, eps: float, *, exact: bool
) -> float:
    """Clearance along the ray μ + t·u: exact probability, or the bound with a = −u."""

    def prob(t: float) -> float:
        if exact:
            return risk.disk_probability(-t * u, Sigma, radius)
        return risk.halfspace_probability(-t * u, Sigma, radius, direction=-u)

    return clearance(prob, eps, radius)


def tightness_rows(
    *,
    Sigma: np.ndarray,
    radius: float,
    eps: float,
    angles_deg: Sequence[float],
    distances: Sequence[float],
    seed: int,
) -> pd.DataFrame:
    """One row per (angle, distance): probabilities and clearances (module docstring)."""
    th = np.radians(np.asarray(angles_deg, dtype=float))
    u = np.stack([np.cos(th), np.sin(th)], axis=-1)  # (A, 2) directions of the robot
    d = np.asarray(distances, dtype=float)
    A, D = len(th), len(d)
    m = -(d[None, :, None] * u[:, None, :]).reshape(-1, 2)  # w's mean μ − x, per row
    S = np.broadcast_to(Sigma, (A * D, 2, 2))
    a = -np.repeat(u, D, axis=0)  # the paper's a = (μ − x)/‖μ − x‖
    p_exact = np.asarray(risk.disk_probability(m, S, radius))
    p_half = np.asarray(risk.halfspace_probability(m, S, radius, direction=a))
    p_mc = np.asarray(risk.monte_carlo_disk_probability(m, S, radius, MC_SAMPLES, seed))
    c_exact = [_ray_clearance(uk, Sigma, radius, eps, exact=True) for uk in u]
    c_half = [_ray_clearance(uk, Sigma, radius, eps, exact=False) for uk in u]
    return pd.DataFrame(
        {
            "distance": np.tile(d, A),
            "angle": np.repeat(np.asarray(angles_deg, dtype=float), D),
            "radius": float(radius),
            "cov_xx": float(Sigma[0, 0]),
            "cov_xy": float(Sigma[0, 1]),
            "cov_yy": float(Sigma[1, 1]),
            "eps": float(eps),
            "p_exact": p_exact,
            "p_halfspace": p_half,
            "p_mc1000": p_mc,
            "p_misjudge": _misjudge(p_exact, eps),
            "clearance_exact": np.repeat(c_exact, D),
            "clearance_halfspace": np.repeat(c_half, D),
        }
    )


def _axes(quick: bool) -> Axes:
    if quick:
        return {
            "kind": ("sensing", "comm"),
            "sigma2": (0.05, 0.5),
            "ratio": (1.0, 4.0),
            "orientation": (0.0, 45.0),
            "radius": (2.0,),
            "delta": (0.6,),
            "c_star": (1.2,),
            "eps": (0.05, 0.2),
            "seed": (0,),
            "quick_rows": (True,),
        }
    return {
        "kind": ("sensing", "comm"),
        "sigma2": (0.01, 0.05, 0.2, 0.5),
        "ratio": (1.0, 4.0, 10.0),
        "orientation": (0.0, 45.0),
        "radius": (1.0, 2.0),
        "delta": (0.6,),
        "c_star": (1.2,),
        "eps": (0.02, 0.05, 0.2, 0.45),
        "seed": (0,),
        "quick_rows": (False,),
    }


def _expand(axes: Axes) -> list[Cell]:
    cells = []
    for kind in axes["kind"]:
        if kind == "sensing":
            sizes = [{"radius": r} for r in axes["radius"]]
        else:
            pairs = itertools.product(axes["delta"], axes["c_star"])
            sizes = [{"radius": dl * cs, "delta": dl, "c_star": cs} for dl, cs in pairs]
        for s2, ratio in itertools.product(axes["sigma2"], axes["ratio"]):
            orientations = axes["orientation"] if ratio != 1 else (0.0,)  # isotropic: one
            rest = itertools.product(
                orientations, sizes, axes["eps"], axes["seed"], axes["quick_rows"]
            )
            for ori, size, eps, seed, rows in rest:
                cells.append(
                    {
                        "kind": kind,
                        "sigma2": s2,
                        "ratio": ratio,
                        "orientation": ori,
                        **size,
                        "eps": eps,
                        "seed": seed,
                        "quick_rows": rows,
                    }
                )
    return cells


def _check(cell: Cell) -> None:
    from scp_dzone.errors import SettingsError

    for key in ("sigma2", "radius"):
        if not cell[key] > 0:
            raise SettingsError(f"--set {key}", cell[key], "must be > 0")
    if not cell["ratio"] >= 1:
        raise SettingsError("--set ratio", cell["ratio"], "must be >= 1 (major/minor variance)")
    if not 0 < cell["eps"] < 1:
        raise SettingsError("--set eps", cell["eps"], "must lie in the open interval (0, 1)")
    if isinstance(cell["seed"], bool) or not isinstance(cell["seed"], int) or cell["seed"] < 0:
        raise SettingsError("--set seed", cell["seed"], "must be an integer >= 0")


def run_cell(cell: Cell) -> pd.DataFrame:
    """Rows of one (kind, Σ, radius, ε, seed) cell."""
    Sigma = covariance(cell["sigma2"], cell["ratio"], cell["orientation"])
    angles = _ANGLES_QUICK if cell.get("quick_rows") else _ANGLES_FULL
    distances = [f * cell["radius"] for f in _DISTANCE_FACTORS]
    rows = tightness_rows(
        Sigma=Sigma,
        radius=cell["radius"],
        eps=cell["eps"],
        angles_deg=angles,
        distances=distances,
        seed=cell["seed"],
    )
    rows.insert(0, "kind", cell["kind"])
    rows["sigma"] = math.sqrt(cell["sigma2"])
    return rows


def reduce(frames: Sequence[pd.DataFrame]) -> dict[str, pd.DataFrame]:
    """The three tables: bound/exact ratio, extra clearance, the 1000-sample metric's noise."""
    df = pd.concat(frames, ignore_index=True)
    probs = df.drop_duplicates(
        ["kind", "cov_xx", "cov_xy", "cov_yy", "radius", "angle", "distance"]
    )  # ε does not change probabilities
    probs = probs[probs["p_exact"] > _RATIO_FLOOR].assign(
        ratio_bound=lambda f: f["p_halfspace"] / f["p_exact"]
    )
    ratio = (
        probs.groupby(["kind", "sigma", "radius", "distance"])["ratio_bound"]
        .agg(ratio_median="median", ratio_max="max", cases="size")
        .reset_index()
    )

    rays = df.drop_duplicates(["kind", "cov_xx", "cov_xy", "cov_yy", "radius", "eps", "angle"])
    rays = rays[np.isfinite(rays["clearance_exact"]) & (rays["clearance_exact"] > 0)]
    rays = rays.assign(extra_m=rays["clearance_halfspace"] - rays["clearance_exact"])
    rays = rays.assign(extra_pct=100.0 * rays["extra_m"] / rays["clearance_exact"])
    extra = (
        rays.groupby(["kind", "sigma", "eps", "radius"])
        .agg(
            clearance_exact=("clearance_exact", "mean"),
            clearance_halfspace=("clearance_halfspace", "mean"),
            extra_m_mean=("extra_m", "mean"),
            extra_m_max=("extra_m", "max"),
            extra_pct_mean=("extra_pct", "mean"),
            extra_pct_max=("extra_pct", "max"),
        )
        .reset_index()
    )

    wrong = (df["p_mc1000"] <= df["eps"]) != (df["p_exact"] <= df["eps"])
    near = (df["p_exact"] - df["eps"]).abs() <= 0.25 * df["eps"]
    noise = (
        df.assign(wrong=wrong, near=near, p_mis_near=df["p_misjudge"].where(near))
        .groupby(["kind", "eps"])
        .agg(
            cases=("wrong", "size"),
            misjudged=("wrong", "mean"),
            expected_misjudged=("p_misjudge", "mean"),
            near_eps=("near", "sum"),
            expected_misjudged_near=("p_mis_near", "mean"),
        )
        .reset_index()
    )
    return {
        "half-space bound / exact probability": ratio,
        "extra clearance of the half-space bound": extra,
        "the paper's 1000-sample metric against eps": noise,
    }


STUDY = Study(
    name="tightness",
    description="how conservative the tangent half-space bound is, against the exact risk",
    axes=_axes,
    run_cell=run_cell,
    reduce=reduce,
    expand=_expand,
    choices={"kind": ("sensing", "comm"), "quick_rows": (True, False)},
    check=_check,
)
