"""Studies ``formulations`` and ``tradeoff``: the price and the value of risk-awareness.

``formulations`` runs named *variants* (a formulation with its settings, see
:data:`VARIANTS`) on the mixed scenario, one sensing and one comm setting: mean trace,
RMSE, max exact risk / ε, share of steps over ε, ms per step, SCP iterations, fallbacks.
A variant whose formulation is not installed fails its cells with that error (recorded;
the others run).

``tradeoff`` sweeps every zone's ε and Σ = σ²·I on a sensing and a comm scenario for
``paper-baseline``, ``exact-integral`` and ``deterministic``: mean trace against the
realised max risk, the curve of the price of safety.
"""

from __future__ import annotations

import numbers
from collections.abc import Sequence

import pandas as pd

from scp_dzone import load_scenario
from scp_dzone.errors import SettingsError

from .metrics import simulation_row, with_zone_uncertainty
from .study import Axes, Cell, Study

__all__ = ["FORMULATIONS", "TRADEOFF", "VARIANTS"]

#: Variant name → (formulation, settings).
VARIANTS: dict[str, tuple[str, dict]] = {
    "paper-baseline": ("paper-baseline", {}),
    "multi-step-H3": ("multi-step", {"horizon": 3}),
    "multi-step-H5": ("multi-step", {"horizon": 5}),
    "exact-integral": ("exact-integral", {}),
    "information": ("paper-baseline", {"surrogate": "information"}),
    "risk-neutral": ("risk-neutral", {}),
    "deterministic": ("deterministic", {}),
    "reference-nlp": ("reference-nlp", {}),
}


def _check_run(cell: Cell) -> None:
    load_scenario(cell["scenario"])
    for key, low in (("steps", 1), ("seed", 0)):
        v = cell[key]
        if isinstance(v, bool) or not isinstance(v, numbers.Integral) or v < low:
            raise SettingsError(f"--set {key}", v, f"must be an integer >= {low}")


def _formulations_axes(quick: bool) -> Axes:
    return {
        "scenario": ("paper-mixed", "paper-sensing-1", "paper-comm-1"),
        "variant": tuple(VARIANTS),
        "steps": (30,) if quick else (60,),
        "seed": (0,) if quick else (0, 1, 2),
    }


def run_formulations_cell(cell: Cell) -> pd.DataFrame:
    """One closed-loop run of a variant."""
    formulation, settings = VARIANTS[cell["variant"]]
    row = simulation_row(
        load_scenario(cell["scenario"]),
        formulation,
        steps=cell["steps"],
        seed=cell["seed"],
        settings=settings,
    )
    return pd.DataFrame([row])


def reduce_formulations(frames: Sequence[pd.DataFrame]) -> dict[str, pd.DataFrame]:
    """Per scenario and variant, over seeds."""
    df = pd.concat(frames, ignore_index=True)
    df["share_over"] = 1.0 - df["share_safe"]
    order = {v: i for i, v in enumerate(VARIANTS)}
    t = (
        df.groupby(["scenario", "variant"], sort=False)
        .agg(
            seeds=("seed", "size"),
            mean_trace=("mean_trace", "mean"),
            rmse=("rmse", "mean"),
            max_risk_over_eps=("max_risk_ratio", "max"),
            share_over_eps=("share_over", "mean"),
            median_ms=("median_ms", "median"),
            p95_ms=("p95_ms", "max"),
            iterations=("mean_iterations", "mean"),
            fallbacks=("fallbacks", "sum"),
        )
        .reset_index()
    )
    t = t.assign(rank=t["variant"].map(order)).sort_values(["scenario", "rank"])
    t = t.drop(columns="rank").reset_index(drop=True)
    return {"formulations": t}


def _tradeoff_axes(quick: bool) -> Axes:
    return {
        "scenario": ("paper-sensing-1", "paper-comm-1"),
        "formulation": ("paper-baseline", "exact-integral", "deterministic"),
        "eps": (0.05, 0.3) if quick else (0.02, 0.05, 0.1, 0.2, 0.3, 0.45),
        "sigma2": (0.05,) if quick else (0.01, 0.05, 0.2, 0.5),
        "steps": (30,) if quick else (60,),
        "seed": (0,) if quick else (0, 1),
    }


def _check_tradeoff(cell: Cell) -> None:
    _check_run(cell)
    if not 0 < cell["eps"] < 1:
        raise SettingsError("--set eps", cell["eps"], "must lie in the open interval (0, 1)")
    if not cell["sigma2"] > 0:
        raise SettingsError("--set sigma2", cell["sigma2"], "must be > 0")


def run_tradeoff_cell(cell: Cell) -> pd.DataFrame:
    """One run with every zone's ε and Σ = σ²·I replaced."""
    sc = with_zone_uncertainty(
        load_scenario(cell["scenario"]), eps=cell["eps"], sigma2=cell["sigma2"]
    )
    row = simulation_row(sc, cell["formulation"], steps=cell["steps"], seed=cell["seed"])
    return pd.DataFrame([row])


def reduce_tradeoff(frames: Sequence[pd.DataFrame]) -> dict[str, pd.DataFrame]:
    """Mean trace against realised max exact risk, per scenario, formulation, σ², ε."""
    df = pd.concat(frames, ignore_index=True)
    kinds = [c for c in ("max_p_sensing", "max_p_comm") if c in df.columns]
    df["max_p"] = df[kinds].max(axis=1)
    dist = [c for c in ("min_dist_sensing", "min_dist_comm") if c in df.columns]
    df["min_dist"] = df[dist].min(axis=1)
    t = (
        df.groupby(["scenario", "formulation", "sigma2", "eps"], sort=True)
        .agg(
            seeds=("seed", "size"),
            mean_trace=("mean_trace", "mean"),
            max_p_exact=("max_p", "max"),
            max_risk_over_eps=("max_risk_ratio", "max"),
            min_dist=("min_dist", "min"),
            fallbacks=("fallbacks", "sum"),
        )
        .reset_index()
    )
    return {"price of safety": t}


FORMULATIONS = Study(
    name="formulations",
    description="every formulation variant on mixed, sensing and comm: trace, risk, speed",
    axes=_formulations_axes,
    run_cell=run_formulations_cell,
    reduce=reduce_formulations,
    choices={"variant": tuple(VARIANTS)},
    check=_check_run,
    wall_clock=("median_ms", "p95_ms"),
)

TRADEOFF = Study(
    name="tradeoff",
    description="eps and Sigma swept for baseline, exact-integral, deterministic: trace vs risk",
    axes=_tradeoff_axes,
    run_cell=run_tradeoff_cell,
    reduce=reduce_tradeoff,
    check=_check_tradeoff,
    wall_clock=("median_ms", "p95_ms"),
)
