"""Metrics of a closed-loop run, computed from its tidy frames, for the simulation studies.

:func:`run_metrics` turns a :class:`~scp_dzone.reporting.result.SimulationResult` into one flat row:
tracking quality (trace, estimate RMSE, NEES), risk (the exact maximum and the paper's
1000-sample metric), geometry (minimum distance to each kind of zone mean, which pairs of
robots stay within communication range) and cost (ms per step, SCP iterations,
fallbacks). Every metric judges the executed steps 1…T; step 0 is the given start.
"""

from __future__ import annotations

import hashlib
import itertools
from dataclasses import replace
from typing import Any

import numpy as np
from scipy.stats import beta

from scp_dzone import Scenario, SimulationResult, simulate
from scp_dzone.reporting import plotting
from scp_dzone.reporting.result import BENIGN_STATUSES, RISK_TOL

from .variants import settings_columns

__all__ = [
    "CONFIDENCE",
    "NOT_FALLBACK",
    "PAPER_SAMPLES",
    "RISK_TOL",
    "clopper_pearson",
    "pair_shares",
    "paper_risk_metric",
    "run_metrics",
    "scenario_hash",
    "simulation_row",
    "with_zone_uncertainty",
]

#: Statuses that are not fallbacks: normal solves, elastic recovery and early stops of the
#: SCP loop (the step is still the engine's own answer), as in ``SimulationResult.fallbacks``.
NOT_FALLBACK = ("optimal", "initial", *BENIGN_STATUSES)
#: Samples of the paper's risk metric (Sec. Simulations).
PAPER_SAMPLES = 1000


#: Coverage of the failure-frequency intervals.
CONFIDENCE = 0.95


def clopper_pearson(k: np.ndarray, n: np.ndarray, confidence: float = CONFIDENCE):
    """Exact (Clopper–Pearson) binomial interval of k successes in n trials: (low, high)."""
    k, n = np.asarray(k, dtype=float), np.asarray(n, dtype=float)
    a = (1 - confidence) / 2
    with np.errstate(invalid="ignore"):
        low = np.where(k > 0, beta.ppf(a, k, n - k + 1), 0.0)
        high = np.where(k < n, beta.ppf(1 - a, k + 1, n - k), 1.0)
    return low, high


def scenario_hash(scenario: Scenario) -> str:
    """16 hex digits of the SHA-256 of the scenario's resolved TOML."""
    return hashlib.sha256(scenario.to_toml().encode("utf-8")).hexdigest()[:16]


def with_zone_uncertainty(
    scenario: Scenario, *, eps: float | None = None, sigma2: float | None = None
) -> Scenario:
    """The scenario with every zone's ε and/or Σ = σ²·I replaced (values checked by caller)."""

    def change(z):
        kw: dict[str, Any] = {}
        if eps is not None:
            kw["eps"] = float(eps)
        if sigma2 is not None:
            cov = float(sigma2) * np.eye(2)
            cov.flags.writeable = False
            kw["cov"] = cov
        return replace(z, **kw)

    return scenario.replace(
        sensing_zones=tuple(change(z) for z in scenario.sensing_zones),
        comm_zones=tuple(change(z) for z in scenario.comm_zones),
    )


def _positions(run: SimulationResult) -> np.ndarray:
    """Robot positions (T + 1, M, 2), by step then robot."""
    r = run.robots.sort_values(["step", "robot"])
    M = run.scenario.M
    return r[["x", "y"]].to_numpy(dtype=float).reshape(-1, M, 2)


def paper_risk_metric(run: SimulationResult, seed: int) -> dict[str, np.ndarray]:
    """The paper's risk estimate per executed step, averaged over robots, per zone: zone
    name (``sensing_l`` / ``comm_k``) → array (T,), from
    :func:`scp_dzone.reporting.plotting.paper_risk_metric` (:data:`PAPER_SAMPLES` draws per
    step)."""
    m = plotting.paper_risk_metric(run, samples=PAPER_SAMPLES, seed=seed)
    m = m[m["step"] > 0].sort_values("step")
    return {zone: g["p_paper"].to_numpy() for zone, g in m.groupby("zone", sort=False)}


def run_metrics(run: SimulationResult, *, seed: int) -> dict[str, Any]:
    """One flat row of metrics of a run (module docstring); ``seed`` seeds the paper metric.

    Keys: ``steps, mean_trace, final_trace, rmse, nees`` (the run's ``rmse`` and
    ``mean_nees``: mean eᵀP⁻¹e, 2 for a consistent filter), ``max_risk_ratio`` (max exact P/ε over
    every zone, step and robot), ``steps_over`` and ``share_safe`` (steps where some robot
    has exact P > ε in some zone, and the share without), per kind of zone present
    ``max_p_KIND``, ``eps_KIND`` (smallest ε of that kind, over zones and robots),
    ``paper_risk_KIND_max`` and ``paper_risk_KIND_mean`` (the paper's metric),
    ``min_dist_KIND``; then ``median_ms``, ``p95_ms``, ``mean_iterations``, ``fallbacks``
    (steps with a status outside :data:`NOT_FALLBACK`) and ``statuses`` (``name:count``).
    """
    sc, T = run.scenario, run.n_steps
    row: dict[str, Any] = {"steps": T, "mean_trace": run.mean_trace, "final_trace": run.final_trace}
    row["rmse"], row["nees"] = run.rmse, run.mean_nees

    rk = run.risk[run.risk["step"] > 0] if T else run.risk
    if len(rk):
        over = rk["probability"] > rk["eps"] + RISK_TOL
        row["max_risk_ratio"] = float((rk["probability"] / rk["eps"]).max())
        row["steps_over"] = int(rk.loc[over, "step"].nunique())
    else:
        row["max_risk_ratio"], row["steps_over"] = 0.0, 0
    row["share_safe"] = 1.0 - row["steps_over"] / T if T else 1.0
    X = _positions(run)[1:] if T else _positions(run)
    paper = paper_risk_metric(run, seed) if T else {}
    for kind, zones in (("sensing", sc.sensing_zones), ("comm", sc.comm_zones)):
        if not zones:
            continue
        sel = rk[rk["kind"] == kind]
        row[f"max_p_{kind}"] = float(sel["probability"].max()) if len(sel) else 0.0
        row[f"eps_{kind}"] = float(min(np.min(z.eps) for z in zones))  # ε may be per robot
        est = [v for k, v in paper.items() if k.startswith(kind)]
        row[f"paper_risk_{kind}_max"] = float(max(v.max() for v in est)) if est else 0.0
        row[f"paper_risk_{kind}_mean"] = float(np.mean([v.mean() for v in est])) if est else 0.0
        row[f"min_dist_{kind}"] = float(
            min(np.linalg.norm(X - z.mean, axis=-1).min() for z in zones)
        )

    st = run.steps[run.steps["step"] > 0] if T else run.steps
    row["median_ms"] = float(st["solve_ms"].median())
    row["p95_ms"] = float(st["solve_ms"].quantile(0.95))
    row["mean_iterations"] = float(st["iterations"].mean())
    status = st["status"].astype(str)
    row["fallbacks"] = int(sum(run.fallbacks.values()))
    row["statuses"] = ",".join(f"{k}:{v}" for k, v in status.value_counts().sort_index().items())
    return row


def pair_shares(run: SimulationResult) -> dict[str, float]:
    """Share of executed steps each pair of robots is within comm range: ``pair_i_j``."""
    X = _positions(run)[1:]
    c_max = run.scenario.robots.comm_range
    out = {}
    for i, j in itertools.combinations(range(run.scenario.M), 2):
        d = np.linalg.norm(X[:, i] - X[:, j], axis=-1)
        out[f"pair_{i}_{j}"] = float(np.mean(d <= c_max)) if len(d) else float("nan")
    return out


def simulation_row(
    scenario: Scenario,
    formulation: str,
    *,
    steps: int,
    seed: int,
    settings: dict[str, Any] | None = None,
    pairs: bool = False,
) -> dict[str, Any]:
    """Simulate and return the run's metrics with ``formulation``, ``scenario_hash`` and the
    settings in force (:func:`~scp_dzone.studies.variants.settings_columns`)."""
    run = simulate(scenario, formulation, steps=steps, seed=seed, **(settings or {}))
    row = {"formulation": formulation, "scenario_hash": scenario_hash(run.scenario)}
    row.update(settings_columns(run))
    row.update(run_metrics(run, seed=seed))
    if pairs:
        row.update(pair_shares(run))
    return row
