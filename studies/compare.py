"""Studies ``formulations`` and ``tradeoff``: the price and the value of risk-awareness.

``formulations`` runs *variants* (a registered formulation with its settings, a text such
as ``multi-step:horizon=3``, see :mod:`~scp_dzone.studies.variants`; by default the named
variants of :data:`~scp_dzone.studies.variants.VARIANTS`) on the mixed scenario, one
sensing and one comm setting: mean trace, RMSE, max exact risk / ε, share of steps over ε,
ms per step, SCP iterations, fallbacks. Its axis is ``variant``; ``--set formulation=…``
names it too. A variant text is checked before any cell runs.

``tradeoff`` sweeps every zone's ε and Σ = σ²·I on a sensing and a comm scenario for
``paper-baseline``, ``exact-integral`` and ``deterministic`` (its ``formulation`` axis takes
variant texts too): mean trace against the realised max risk, the curve of the price of
safety.
"""

from __future__ import annotations

from collections.abc import Sequence

import pandas as pd

from scp_dzone import load_scenario
from scp_dzone.errors import SettingsError

from .metrics import simulation_row, with_zone_uncertainty
from .study import Axes, Cell, Study, check_integers
from .variants import VARIANTS, parse_variant

__all__ = ["FORMULATIONS", "TRADEOFF", "VARIANTS"]


def _check_run(cell: Cell) -> None:
    load_scenario(cell["scenario"])
    check_integers(cell, {"steps": 1, "seed": 0})


def _check_formulations(cell: Cell) -> None:
    parse_variant(cell["variant"], field_name="--set variant")
    _check_run(cell)


def _formulations_axes(quick: bool) -> Axes:
    return {
        "scenario": ("paper-mixed", "paper-sensing-1", "paper-comm-1"),
        "variant": tuple(VARIANTS),
        "steps": (30,) if quick else (60,),
        "seed": (0,) if quick else (0, 1, 2),
    }


def run_formulations_cell(cell: Cell) -> pd.DataFrame:
    """One closed-loop run of a variant (``formulation``: its formulation's name)."""
    variant = parse_variant(cell["variant"], field_name="--set variant")
    row = simulation_row(
        load_scenario(cell["scenario"]),
        variant.formulation,
        steps=cell["steps"],
        seed=cell["seed"],
        settings=variant.settings,
    )
    return pd.DataFrame([row])


def reduce_formulations(frames: Sequence[pd.DataFrame]) -> dict[str, pd.DataFrame]:
    """Per scenario and variant, over seeds; variants in the order of the grid."""
    df = pd.concat(frames, ignore_index=True)
    df["share_over"] = 1.0 - df["share_safe"]
    order = {v: i for i, v in enumerate(pd.unique(df["variant"]))}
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
    parse_variant(cell["formulation"])
    _check_run(cell)
    if not 0 < cell["eps"] < 1:
        raise SettingsError("--set eps", cell["eps"], "must lie in the open interval (0, 1)")
    if not cell["sigma2"] > 0:
        raise SettingsError("--set sigma2", cell["sigma2"], "must be > 0")


def run_tradeoff_cell(cell: Cell) -> pd.DataFrame:
    """One run with every zone's ε and Σ = σ²·I replaced; ``formulation`` is the variant's
    text (its label)."""
    variant = parse_variant(cell["formulation"])
    sc = with_zone_uncertainty(
        load_scenario(cell["scenario"]), eps=cell["eps"], sigma2=cell["sigma2"]
    )
    row = simulation_row(
        sc, variant.formulation, steps=cell["steps"], seed=cell["seed"], settings=variant.settings
    )
    row["formulation"] = variant.label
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
    aliases={"formulation": "variant"},
    check=_check_formulations,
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
