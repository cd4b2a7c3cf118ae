"""Studies ``paper-sensing`` and ``paper-comm``: the paper's simulation settings × seeds.

The paper (Sec. Simulations) runs three sensing settings (Σ = 0.05 I / ε₁ = 0.2,
Σ = 0.5 I / ε₁ = 0.2, Σ = 0.05 I / ε₁ = 0.05) and three comm settings (Σ = 0.01 I /
ε₂ = 0.3, Σ = 0.05 I / ε₂ = 0.3, Σ = 0.01 I / ε₂ = 0.02): the built-in scenarios
``paper-sensing-1/2/3`` and ``paper-comm-1/2/3``. Each cell is one closed-loop run; its
row holds the metrics of :func:`~scp_dzone.studies.metrics.run_metrics` (the comm study
adds which pairs of robots stay within comm range). Axes: ``scenario`` (a built-in name
or a ``.toml`` path), ``formulation``, ``steps``, ``seed``.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import partial

import pandas as pd

from scp_dzone import formulation_names, load_scenario
from scp_dzone.errors import UnknownNameError

from .metrics import simulation_row
from .study import Axes, Cell, Study, check_integers

__all__ = ["COMM", "SENSING", "check_simulation_cell"]

_SENSING = ("paper-sensing-1", "paper-sensing-2", "paper-sensing-3")
_COMM = ("paper-comm-1", "paper-comm-2", "paper-comm-3")


def check_simulation_cell(cell: Cell) -> None:
    """Refuse a cell with an unknown scenario or formulation, or bad steps/seed."""
    load_scenario(cell["scenario"])
    if "formulation" in cell and cell["formulation"] not in formulation_names():
        raise UnknownNameError("formulation", cell["formulation"], formulation_names())
    check_integers(cell, {"steps": 1, "seed": 0})


def _axes(scenarios: tuple[str, ...], quick: bool) -> Axes:
    return {
        "scenario": scenarios,
        "formulation": ("paper-baseline",),
        "steps": (30,) if quick else (60,),
        "seed": (0, 1) if quick else tuple(range(10)),
    }


def run_sensing_cell(cell: Cell) -> pd.DataFrame:
    """One closed-loop run of a sensing setting."""
    sc = load_scenario(cell["scenario"])
    row = simulation_row(sc, cell["formulation"], steps=cell["steps"], seed=cell["seed"])
    return pd.DataFrame([row])


def run_comm_cell(cell: Cell) -> pd.DataFrame:
    """One closed-loop run of a comm setting, with the pairs' shares of steps in range."""
    sc = load_scenario(cell["scenario"])
    row = simulation_row(
        sc, cell["formulation"], steps=cell["steps"], seed=cell["seed"], pairs=True
    )
    return pd.DataFrame([row])


def _summary(df: pd.DataFrame, kind: str) -> pd.DataFrame:
    g = df.groupby(["scenario", "formulation"], sort=True)
    return g.agg(
        seeds=("seed", "size"),
        mean_trace=("mean_trace", "mean"),
        final_trace=("final_trace", "mean"),
        rmse=("rmse", "mean"),
        nees=("nees", "mean"),
        eps=(f"eps_{kind}", "first"),
        max_p_exact=(f"max_p_{kind}", "max"),
        paper_metric_max=(f"paper_risk_{kind}_max", "max"),
        paper_metric_mean=(f"paper_risk_{kind}_mean", "mean"),
        min_dist=(f"min_dist_{kind}", "min"),
        share_safe=("share_safe", "mean"),
        fallbacks=("fallbacks", "sum"),
    ).reset_index()


def reduce_sensing(frames: Sequence[pd.DataFrame]) -> dict[str, pd.DataFrame]:
    """Per setting, over seeds: traces, RMSE, NEES, exact and paper risk, distance."""
    return {"sensing settings": _summary(pd.concat(frames, ignore_index=True), "sensing")}


def reduce_comm(frames: Sequence[pd.DataFrame]) -> dict[str, pd.DataFrame]:
    """The sensing table's metrics for jamming, and the pairs' shares of steps in range."""
    df = pd.concat(frames, ignore_index=True)
    pair_cols = sorted(c for c in df.columns if c.startswith("pair_"))
    pairs = df.groupby(["scenario", "formulation"], sort=True)[pair_cols].mean().reset_index()
    return {"comm settings": _summary(df, "comm"), "pairs within comm range": pairs}


SENSING = Study(
    name="paper-sensing",
    description="the paper's three sensing settings x seeds: tracking, exact and sampled risk",
    axes=partial(_axes, _SENSING),
    run_cell=run_sensing_cell,
    reduce=reduce_sensing,
    check=check_simulation_cell,
    wall_clock=("median_ms", "p95_ms"),
)

COMM = Study(
    name="paper-comm",
    description="the paper's three comm settings x seeds: jamming risk and how robots pair up",
    axes=partial(_axes, _COMM),
    run_cell=run_comm_cell,
    reduce=reduce_comm,
    check=check_simulation_cell,
    wall_clock=("median_ms", "p95_ms"),
)
