"""Study ``resilience``: what risk-awareness buys when the danger is real.

Each cell is one closed-loop run with ``[simulation] danger = "realised"``
(:mod:`scp_dzone.loop.danger`): the true sources are drawn from the cell's ``source_seed``, a
robot inside the true sensing disk loses its sensor (permanently), a jammed robot's
measurements do not reach the filter. The risk-aware formulations (``paper-baseline``,
``exact-integral``, ``multi-step``) run against the baselines ``risk-neutral`` (no danger
constraint) and ``deterministic`` (the zone's mean as the source), on the sensing, comm
and mixed built-ins, with every zone's ε set to the cell's ``eps``.

Per cell (:func:`resilience_row`): per kind of zone the executed robot-steps hit
(``hits_KIND``: within a true sensing disk / jammed) out of ``robot_steps``, the mean
exact probability of those robot-steps (``mean_p_KIND``: for comm zones the probability
the constraint bounds, with the capped c*_i of eq. max_dist, an upper bound on the realised
jamming probability), whether any robot was hit, the first failure step, mean trace,
estimate RMSE and RMSE from the first failure on, fallbacks.

:func:`reduce_resilience` pools the draws: the failure frequency per robot-step with its
Clopper–Pearson 95 % interval, against ε. With ``source = "per-step"`` (the quick grid) the
sources are drawn afresh every step, independently of the trajectory so far, so every
robot-step is a Bernoulli trial of probability at most ε where the planner satisfied its
chance constraint, and the interval is a test of the constraint. With ``"per-run"`` (the
realistic persistent source; in the full grid) the robot-steps of one run are correlated
and those after a first failure are conditioned on it, so the interval is only indicative.

The full grid is 5 scenarios × 5 formulations × unaware and failure-aware × 2 ε × 200 draws
of a persistent source = 20 000 runs of 60 steps on 2 cores: the unaware half (``--set
failure_aware=False``) about 50 minutes (0.61 s per run, measured on 50 of its cells), the
aware half more, since after a first failure its steps cost 0.9–1.8 times the unaware ones
(seven runs measured; the full grid was not timed); ``--set source=per-step`` or ``--set
eps=…`` change it (each ε and source adds 10 000 runs).

Axes: ``scenario``, ``formulation`` (a variant text: any registered formulation, with
settings as ``NAME:KEY=VALUE``, :mod:`~scp_dzone.studies.variants`), ``failure_aware``
(planning around the lost sensors and jammed robots, :mod:`scp_dzone.loop.aware`, or not),
``eps``, ``source``, ``steps``, ``seed`` (noise) and ``source_seed`` (the draw; ≥ 200 draws
in the full grid, 5 in the quick one). An unaware cell has no ``failure_aware`` key, so it is
the cell it was before the axis existed and its stored result is reused.

:func:`reduce_resilience` also pairs every failure-aware run with the unaware run of the same
cell otherwise (the same source draw and noise; the two are one run up to the first failure,
since a failure-aware team that nobody has hit plans as the unaware one): the table
``aware_vs_unaware`` gives, over the pairs with a failure, the mean RMSE and trace from the
first failure on, aware and unaware, and the mean paired difference aware − unaware with its
Student-t 95 % interval.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import replace

import numpy as np
import pandas as pd
from scipy.stats import t as student_t

from scp_dzone import Scenario, load_scenario, simulate
from scp_dzone.errors import SettingsError
from scp_dzone.scenario.model import SOURCE_MODES

from .metrics import CONFIDENCE, clopper_pearson, scenario_hash, with_zone_uncertainty
from .study import Axes, Cell, Study, check_integers, product_cells
from .variants import parse_variant, settings_columns

__all__ = [
    "AWARE_COLUMNS",
    "BUILTIN_SCENARIOS",
    "FOLLOW_UP_SCENARIOS",
    "FORMULATIONS",
    "STUDY",
    "TABLE_COLUMNS",
    "aware_vs_unaware",
    "clopper_pearson",
    "paired_interval",
    "reduce_resilience",
    "resilience_row",
]

#: The sensing, comm and mixed built-ins.
BUILTIN_SCENARIOS = ("paper-sensing-1", "paper-comm-1", "paper-mixed")
#: The follow-up work's configurations (resilient-target-tracking ``config/exp*.yaml``),
#: imported to TOML by ``scp-dzone import-config``: they join the grid here once the
#: importer and its two chosen configs are in the package.
FOLLOW_UP_SCENARIOS: tuple[str, ...] = ("followup-exp1", "followup-exp3")
#: Risk-aware formulations first, then the two baselines.
FORMULATIONS = ("paper-baseline", "exact-integral", "multi-step", "risk-neutral", "deterministic")
#: Kinds of zone, in table order.
KINDS = ("sensing", "comm")


#: Columns of the ``resilience`` table, in order.
TABLE_COLUMNS = (
    "scenario",
    "formulation",
    "failure_aware",
    "source",
    "kind",
    "eps",
    "draws",
    "robot_steps",
    "hits",
    "frequency",
    "ci_low",
    "ci_high",
    "mean_p",
    "share_any_failure",
    "first_failure_step",
    "mean_trace",
    "rmse",
    "rmse_after_failure",
    "fallbacks",
)


#: Columns of the ``aware_vs_unaware`` table, in order.
AWARE_COLUMNS = (
    "scenario",
    "formulation",
    "source",
    "eps",
    "pairs",
    "failed_pairs",
    "rmse_after_unaware",
    "rmse_after_aware",
    "rmse_after_diff",
    "rmse_diff_low",
    "rmse_diff_high",
    "trace_after_unaware",
    "trace_after_aware",
    "trace_after_diff",
    "trace_diff_low",
    "trace_diff_high",
)
#: What pairs an aware run with its unaware twin: every axis but ``failure_aware``.
_PAIR_KEYS = ["scenario", "formulation", "source", "eps", "steps", "seed", "source_seed"]


def _axes(quick: bool) -> Axes:
    return {
        "scenario": (*BUILTIN_SCENARIOS, *FOLLOW_UP_SCENARIOS),
        "formulation": FORMULATIONS,
        "failure_aware": (False, True),
        "eps": (0.1, 0.3),
        "source": ("per-step",) if quick else ("per-run",),
        "steps": (30,) if quick else (60,),
        "seed": (0,),
        "source_seed": tuple(range(5 if quick else 200)),
    }


@functools.cache
def _check_names(scenario: str, formulation: str) -> None:
    """Loading a scenario takes about 10 ms: once per name, not once per one of 10 000 cells."""
    load_scenario(scenario)
    parse_variant(formulation)


def _expand(axes: Axes) -> list[Cell]:
    """The product of the axes, an unaware cell without its ``failure_aware`` key (module
    docstring)."""
    cells = product_cells(axes)
    for c in cells:
        if c.get("failure_aware") is False:
            del c["failure_aware"]
    return cells


def _check(cell: Cell) -> None:
    _check_names(cell["scenario"], cell["formulation"])
    check_integers(cell, {"steps": 1, "seed": 0, "source_seed": 0})
    if not 0 < cell["eps"] < 1:
        raise SettingsError("--set eps", cell["eps"], "must lie in the open interval (0, 1)")
    if cell["source"] not in SOURCE_MODES:
        rule = f"must be one of {', '.join(SOURCE_MODES)}"
        raise SettingsError("--set source", cell["source"], rule)


def realised_scenario(scenario: Scenario, *, eps: float, source: str) -> Scenario:
    """The scenario with every zone's ε replaced and danger realised (permanent failure)."""
    sc = with_zone_uncertainty(scenario, eps=eps)
    sim = replace(sc.simulation, danger="realised", source=source, sensor_failure="permanent")
    return sc.replace(simulation=sim)


def resilience_row(run) -> dict:
    """The metrics of one realised run (module docstring)."""
    sc, T = run.scenario, run.n_steps
    rob = run.robots[run.robots["step"] > 0]
    risk = run.risk[run.risk["step"] > 0]
    first = run.first_failure_step
    steps = run.steps[run.steps["step"] > 0]
    after = steps[steps["step"] >= first] if first is not None else steps.iloc[:0]
    row = {
        "scenario_hash": scenario_hash(sc),
        "robot_steps": len(rob),
        "any_failure": first is not None,
        "first_failure_step": math.nan if first is None else float(first),
        "mean_trace": run.mean_trace,
        "rmse": run.rmse,
        "rmse_after_failure": run.rmse_after_failure,
        "trace_after_failure": float(after["trace"].mean()) if len(after) else math.nan,
        "fallbacks": int(sum(run.fallbacks.values())),
    }
    for kind, zones in (("sensing", sc.sensing_zones), ("comm", sc.comm_zones)):
        if not zones:
            continue
        cols = [f"inside_{kind}_{i}" for i in range(len(zones))]
        row[f"hits_{kind}"] = int(rob[cols].any(axis=1).sum()) if T else 0
        p = risk[risk["kind"] == kind].groupby(["step", "robot"])["probability"].max()
        row[f"mean_p_{kind}"] = float(p.mean()) if len(p) else 0.0
    return row


def run_resilience_cell(cell: Cell) -> pd.DataFrame:
    """One realised run of a variant (``formulation``: its text) on a scenario with one
    source draw."""
    variant = parse_variant(cell["formulation"])
    sc = realised_scenario(load_scenario(cell["scenario"]), eps=cell["eps"], source=cell["source"])
    aware = {"failure_aware": True} if cell.get("failure_aware", False) else {}
    run = simulate(
        sc,
        variant.formulation,
        steps=cell["steps"],
        seed=cell["seed"],
        source_seed=cell["source_seed"],
        **{**variant.settings, **aware},
    )
    return pd.DataFrame([{**resilience_row(run), **settings_columns(run)}])


def paired_interval(d: np.ndarray, confidence: float = CONFIDENCE) -> tuple[float, float, float]:
    """Mean of the paired differences ``d`` and its Student-t interval: (mean, low, high);
    NaN bounds for fewer than two pairs."""
    d = np.asarray(d, dtype=float)
    d = d[np.isfinite(d)]
    if d.size == 0:
        return math.nan, math.nan, math.nan
    mean = float(d.mean())
    if d.size < 2:
        return mean, math.nan, math.nan
    half = float(student_t.ppf(0.5 + confidence / 2, d.size - 1) * d.std(ddof=1) / np.sqrt(d.size))
    return mean, mean - half, mean + half


def aware_vs_unaware(df: pd.DataFrame) -> pd.DataFrame:
    """Every failure-aware run against its unaware twin (module docstring); one row per
    scenario × formulation × source × ε, empty when the frame has no aware run."""
    aware = df["failure_aware"].astype(bool)
    keys = [k for k in _PAIR_KEYS if k in df.columns]
    cols = [*keys, "rmse_after_failure", "trace_after_failure", "any_failure"]
    cols = [c for c in cols if c in df.columns]
    pairs = df.loc[~aware, cols].merge(
        df.loc[aware, cols], on=keys, suffixes=("_unaware", "_aware")
    )
    rows = []
    for key, g in pairs.groupby(["scenario", "formulation", "source", "eps"], sort=False):
        hit = g["any_failure_unaware"].astype(bool) & g["any_failure_aware"].astype(bool)
        row = dict(zip(["scenario", "formulation", "source", "eps"], key, strict=True))
        row.update(pairs=len(g), failed_pairs=int(hit.sum()))
        for name, col in (("rmse", "rmse_after_failure"), ("trace", "trace_after_failure")):
            u, a = g.loc[hit, f"{col}_unaware"], g.loc[hit, f"{col}_aware"]
            mean, low, high = paired_interval((a - u).to_numpy())
            row[f"{name}_after_unaware"] = float(u.mean()) if len(u) else math.nan
            row[f"{name}_after_aware"] = float(a.mean()) if len(a) else math.nan
            row.update({f"{name}_after_diff": mean, f"{name}_diff_low": low})
            row[f"{name}_diff_high"] = high
        rows.append(row)
    return pd.DataFrame(rows, columns=list(AWARE_COLUMNS))


def reduce_resilience(frames: Sequence[pd.DataFrame]) -> dict[str, pd.DataFrame]:
    """One row per scenario × formulation × failure_aware × source × ε × kind of zone,
    draws pooled; and the table ``aware_vs_unaware`` (:func:`aware_vs_unaware`) when some
    run is failure-aware.

    Columns: ``draws``, ``robot_steps``, ``hits``, ``frequency`` (hits / robot-steps) with
    ``ci_low``/``ci_high`` (Clopper–Pearson 95 %), ``eps``, ``mean_p`` (mean exact
    probability, module docstring), ``share_any_failure`` (runs with any failure, any kind),
    ``first_failure_step`` (mean over runs with one), ``mean_trace``, ``rmse``,
    ``rmse_after_failure`` (mean over runs with a failure), ``fallbacks``.
    """
    df = pd.concat(frames, ignore_index=True)
    # Unaware cells carry no failure_aware key (and results from before the axis none).
    aware = df["failure_aware"] if "failure_aware" in df.columns else pd.Series(False, df.index)
    df["failure_aware"] = aware.fillna(False).astype(bool)
    keys = ["scenario", "formulation", "failure_aware", "source", "eps"]
    # The built-in formulations in their order, then other variants in the grid's order.
    order = {f: i for i, f in enumerate(FORMULATIONS)}
    for f in pd.unique(df["formulation"]):
        order.setdefault(f, len(order))
    out = []
    for kind in KINDS:
        if f"hits_{kind}" not in df.columns:
            continue
        d = df[df[f"hits_{kind}"].notna()]
        g = d.groupby(keys, sort=False)
        t = g.agg(
            draws=("source_seed", "size"),
            robot_steps=("robot_steps", "sum"),
            hits=(f"hits_{kind}", "sum"),
            mean_p=(f"mean_p_{kind}", "mean"),
            share_any_failure=("any_failure", "mean"),
            first_failure_step=("first_failure_step", "mean"),
            mean_trace=("mean_trace", "mean"),
            rmse=("rmse", "mean"),
            rmse_after_failure=("rmse_after_failure", "mean"),
            fallbacks=("fallbacks", "sum"),
        ).reset_index()
        t.insert(len(keys), "kind", kind)
        t["hits"] = t["hits"].astype(int)
        t["frequency"] = t["hits"] / t["robot_steps"]
        t["ci_low"], t["ci_high"] = clopper_pearson(t["hits"], t["robot_steps"])
        out.append(t)
    t = pd.concat(out, ignore_index=True)
    t = t.assign(rank=t["formulation"].map(order))
    order = ["scenario", "kind", "source", "eps", "rank", "failure_aware"]
    t = t.sort_values(order).drop(columns="rank")
    out = {"resilience": t[list(TABLE_COLUMNS)].reset_index(drop=True)}
    if df["failure_aware"].any():
        out["aware_vs_unaware"] = aware_vs_unaware(df)
    return out


STUDY = Study(
    name="resilience",
    description="realised danger: failure frequency against eps, failures against trace",
    axes=_axes,
    run_cell=run_resilience_cell,
    reduce=reduce_resilience,
    expand=_expand,
    choices={"source": SOURCE_MODES},
    check=_check,
)
