"""Figure ``formulations``: the price and the value of risk-awareness (``formulations`` study).

Columns read from the study's ``results.parquet`` (one row per cell; names in the
constants below): ``scenario``, ``variant`` (a formulation with its settings, e.g.
``multi-step-H3``; ``formulation`` is used when there is no ``variant``), ``mean_trace`` (mean
Σ_j Tr P_j over the executed steps), ``max_risk_ratio`` (the realised maximum exact
probability over steps, robots and zones divided by the zone's ε) and ``median_ms``
(median planner time per step).

Three panels of grouped bars (one group per scenario, one bar per formulation, the bar at
the mean over seeds, the whisker from the lowest to the highest seed): mean trace,
max risk / ε with the line 1 (above it the chance constraint was broken), and ms per step
on a log axis.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from scp_dzone.errors import SettingsError
from scp_dzone.reporting.plotting import TRACE_LABEL

from . import sources, style

__all__ = ["COLUMNS", "FIGSIZE", "METRICS", "NAME", "data", "make"]

NAME = "formulations"
SCENARIO, FORMULATION, VARIANT = "scenario", "formulation", "variant"
#: The metrics drawn, one panel each: column -> axis label.
METRICS = {
    "mean_trace": f"mean {TRACE_LABEL}",
    "max_risk_ratio": r"max risk / $\epsilon$",
    "median_ms": "median ms per step",
}
#: Columns of :func:`data`.
COLUMNS = (SCENARIO, FORMULATION, "metric", "mean", "low", "high", "seeds")
#: Inches (PNG: 1100 × 418 pixels at :data:`~scp_dzone.paper_figures.style.DPI`).
FIGSIZE = (10.0, 3.8)


def data(results: str | Path | pd.DataFrame | None = None, *, quick: bool = False) -> pd.DataFrame:
    """One row per (scenario, formulation, metric), seeds aggregated.

    Returns
    -------
    DataFrame
        ``scenario, formulation`` (the variant), ``metric`` (a key of :data:`METRICS`),
        ``mean, low, high``
        (mean, minimum and maximum over seeds), ``seeds`` (cells aggregated).
    """
    f = sources.load_study(NAME, results, quick=quick)
    if VARIANT in f.columns:  # the bars are the variants; the column keeps the plain name
        f = f.drop(columns=[FORMULATION], errors="ignore").rename(columns={VARIANT: FORMULATION})
    missing = [c for c in (SCENARIO, FORMULATION, *METRICS) if c not in f.columns]
    if missing:
        raise SettingsError("results", f"columns {sorted(f.columns)}", f"must include {missing}")
    long = f.melt(id_vars=[SCENARIO, FORMULATION], value_vars=list(METRICS), var_name="metric")
    g = long.groupby([SCENARIO, FORMULATION, "metric"], sort=False)["value"]
    out = g.agg(mean="mean", low="min", high="max", seeds="size").reset_index()
    return out[list(COLUMNS)]


def make(
    out_dir: str | Path, results: str | Path | pd.DataFrame | None = None, *, quick: bool = False
) -> list[Path]:
    """Write ``formulations.png`` and ``.pdf`` into ``out_dir``."""
    frame = data(results, quick=quick)
    scenarios = list(dict.fromkeys(frame[SCENARIO]))
    forms = list(dict.fromkeys(frame[FORMULATION]))
    width = 0.8 / len(forms)
    with style.figure(*FIGSIZE, 1, len(METRICS)) as (fig, axes):
        for ax, (metric, label) in zip(axes[0], METRICS.items(), strict=True):
            f = frame[frame["metric"] == metric].set_index([SCENARIO, FORMULATION])
            for n, form in enumerate(forms):
                rows = f.reindex([(s, form) for s in scenarios])
                x = np.arange(len(scenarios)) + (n - (len(forms) - 1) / 2) * width
                # Clipped at 0: the mean of equal values can round one ulp past them.
                err = np.vstack([rows["mean"] - rows["low"], rows["high"] - rows["mean"]])
                err = np.clip(err, 0.0, None)
                ax.bar(
                    x,
                    rows["mean"],
                    width,
                    yerr=err,
                    color=style.series_color(n),
                    label=form,
                    capsize=2,
                    error_kw={"lw": 0.8},
                )
            if metric == "max_risk_ratio":
                ax.axhline(1.0, color="0.2", ls=":", lw=1.2)
            if metric == "median_ms":
                ax.set_yscale("log")
            ax.set_xticks(range(len(scenarios)), scenarios, rotation=15, fontsize=7)
            ax.set_ylabel(label)
            ax.grid(True, axis="y", alpha=0.25)
        # One legend for the three panels, below them: inside it would hide bars.
        handles, labels = axes[0, 0].get_legend_handles_labels()
        fig.legend(
            handles,
            labels,
            loc="outside lower center",
            ncol=min(len(forms), 8),
            fontsize=7,
            frameon=False,
        )
        fig.suptitle("Formulations compared (bars: mean over seeds, whiskers: range)", fontsize=10)
        return style.save(fig, out_dir, NAME)
