"""Figure ``resilience``: realised danger against ε, and what failures cost in tracking.

Reads the ``resilience`` study's ``results.parquet`` (one row per realised run; see
:mod:`scp_dzone.studies.resilience`): ``scenario``, ``formulation``, ``source``, ``eps``,
``source_seed``, ``robot_steps``, ``hits_sensing`` / ``hits_comm`` (the executed
robot-steps hit by a true source) and ``mean_p_*``, ``any_failure``, ``first_failure_step``,
``mean_trace``, ``rmse``, ``rmse_after_failure``, ``fallbacks``. :func:`data` is the study's
own reduction (:func:`~scp_dzone.studies.resilience.reduce_resilience`).

Panels: per kind of zone present, the failure frequency per robot-step against ε, the
draws of every scenario pooled, one colour per formulation, the whisker its
Clopper–Pearson 95 % interval, the diagonal frequency = ε (a chance constraint kept holds
the frequency on or below it; one line style per ``source``); last, the mean trace against
the share of runs with any failure, one point per scenario × formulation × ε × source
(marker per scenario). Better is lower and further left. A failure-aware variant
(``failure_aware``) is a series of its own.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from scp_dzone.errors import SettingsError
from scp_dzone.reporting.plotting import TRACE_LABEL
from scp_dzone.studies.resilience import (
    KINDS,
    TABLE_COLUMNS,
    clopper_pearson,
    reduce_resilience,
)

from . import sources, style

__all__ = ["COLUMNS", "NAME", "PANEL", "REQUIRED", "data", "make", "pooled"]

NAME = "resilience"
#: Columns a results frame must have (besides one ``hits_KIND`` at least).
REQUIRED = (
    "scenario",
    "formulation",
    "source",
    "eps",
    "source_seed",
    "robot_steps",
    "any_failure",
    "first_failure_step",
    "mean_trace",
    "rmse",
    "rmse_after_failure",
    "fallbacks",
)
#: Columns of :func:`data` (the study's table).
COLUMNS = TABLE_COLUMNS
#: Inches per panel.
PANEL = (3.6, 3.4)
MARKERS = ("o", "s", "^", "D", "v", "P", "X")


def data(results: str | Path | pd.DataFrame | None = None, *, quick: bool = False) -> pd.DataFrame:
    """The ``resilience`` table: one row per scenario × formulation × source × kind × ε."""
    f = sources.load_study(NAME, results, quick=quick)
    missing = [c for c in REQUIRED if c not in f.columns]
    if not any(f"hits_{k}" in f.columns for k in KINDS):
        missing.append("hits_sensing or hits_comm")
    if missing or f.empty:
        rule = f"must include {missing}" if missing else "must hold at least one successful run"
        raise SettingsError("results", f"columns {sorted(f.columns)}", rule)
    return reduce_resilience([f])[NAME]


def pooled(table: pd.DataFrame) -> pd.DataFrame:
    """Scenarios pooled per formulation × source × kind × ε: ``hits``, ``robot_steps``,
    ``frequency`` and its Clopper–Pearson interval."""
    g = table.groupby(["formulation", "source", "kind", "eps"], sort=False)
    t = g.agg(hits=("hits", "sum"), robot_steps=("robot_steps", "sum")).reset_index()
    t["frequency"] = t["hits"] / t["robot_steps"]
    t["ci_low"], t["ci_high"] = clopper_pearson(t["hits"], t["robot_steps"])
    return t


def make(
    out_dir: str | Path, results: str | Path | pd.DataFrame | None = None, *, quick: bool = False
) -> list[Path]:
    """Write ``resilience.png`` and ``.pdf`` into ``out_dir``."""
    table = data(results, quick=quick)
    # A failure-aware variant is a series of its own.
    aware = table["formulation"] + " (failure-aware)"
    table = table.assign(formulation=aware.where(table["failure_aware"], table["formulation"]))
    pool = pooled(table)
    kinds = [k for k in KINDS if k in set(table["kind"])]
    forms = list(dict.fromkeys(table["formulation"]))
    srcs = list(dict.fromkeys(table["source"]))
    scens = list(dict.fromkeys(table["scenario"]))
    n = len(kinds) + 1
    with style.figure(PANEL[0] * n, PANEL[1], 1, n) as (fig, axes):
        eps_all = np.sort(table["eps"].unique())
        offset = 0.012 * (eps_all.max() - eps_all.min() + 0.1)
        for ax, kind in zip(axes[0], kinds, strict=False):
            top = float(max(eps_all.max(), pool.loc[pool["kind"] == kind, "ci_high"].max()))
            ax.plot(
                [0, top], [0, top], color="0.55", lw=0.9, ls=":", label=r"frequency $=\epsilon$"
            )
            for i, form in enumerate(forms):
                for j, src in enumerate(srcs):
                    g = pool[
                        (pool["formulation"] == form)
                        & (pool["source"] == src)
                        & (pool["kind"] == kind)
                    ].sort_values("eps")
                    if g.empty:
                        continue
                    x = g["eps"] + (i - (len(forms) - 1) / 2) * offset
                    err = [g["frequency"] - g["ci_low"], g["ci_high"] - g["frequency"]]
                    ax.errorbar(
                        x,
                        g["frequency"],
                        yerr=err,
                        color=style.series_color(i),
                        marker=MARKERS[i % len(MARKERS)],
                        ms=4,
                        lw=1.1,
                        capsize=2,
                        ls=style.series_style(j),
                        label=form if j == 0 else None,
                    )
            ax.set_title(f"{kind} zones: failures per robot-step")
            ax.set_xlabel(r"risk level $\epsilon$")
            ax.set_ylabel("realised failure frequency")
            ax.set_xlim(left=0.0)
            ax.set_ylim(bottom=0.0)
            ax.grid(True, alpha=0.25)
        for j, src in enumerate(srcs):
            axes[0][0].plot([], [], color="0.4", ls=style.series_style(j), label=f"source {src}")
        axes[0][0].legend(loc="upper left", fontsize=6.5)
        ax = axes[0][-1]
        runs = table.drop_duplicates(["scenario", "formulation", "source", "eps"])
        for i, form in enumerate(forms):
            for m, scen in enumerate(scens):
                g = runs[(runs["formulation"] == form) & (runs["scenario"] == scen)]
                marker = MARKERS[m % len(MARKERS)]
                ax.scatter(
                    g["share_any_failure"],
                    g["mean_trace"],
                    s=18,
                    color=style.series_color(i),
                    marker=marker,
                )
        for m, scen in enumerate(scens):
            ax.scatter([], [], color="0.4", marker=MARKERS[m % len(MARKERS)], s=18, label=scen)
        ax.legend(loc="best", fontsize=6.5)
        ax.set_title("tracking against failures")
        ax.set_xlabel("share of runs with any failure")
        ax.set_ylabel(f"mean {TRACE_LABEL}")
        ax.set_xlim(-0.03, 1.03)
        ax.grid(True, alpha=0.25)
        fig.suptitle(
            "Realised danger: how often robots lost a sensor or were jammed, and what it cost",
            fontsize=10,
        )
        return style.save(fig, out_dir, NAME)
