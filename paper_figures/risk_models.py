"""Figure ``risk-models``: which risk models keep their promise under which truth, and the cost.

Reads the ``risk-models`` study's ``results.parquet`` (one row per cell; columns named by the
constants below): ``scenario``, ``formulation`` (a variant text), ``truth``, ``eps``,
``max_p_over_eps`` (the largest exact risk over the ε the variant enforces, over executed steps),
``mean_trace``. Draws are pooled per (variant, truth, ε) over the scenarios: the worst ratio and the
mean trace relative to ``paper-baseline``'s.

Left: the worst exact risk over the enforced ε per variant (bars) and truth (groups), on a
log scale, with the promise at 1 (above it the promise is broken). Right: the mean trace
over ``paper-baseline``'s under the Gaussian truth (points), the price of each risk model.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from scp_dzone.errors import SettingsError
from scp_dzone.studies.risk_models import FORMULATIONS, TRUTHS

from . import sources, style

__all__ = ["COLUMNS", "NAME", "REQUIRED", "data", "make"]

NAME = "risk-models"
REQUIRED = ("scenario", "formulation", "truth", "eps", "max_p_over_eps", "mean_trace")
#: Columns of :func:`data`.
COLUMNS = ("formulation", "truth", "eps", "worst_ratio", "trace_vs_paper", "cells")


def data(results: str | Path | pd.DataFrame | None = None, *, quick: bool = False) -> pd.DataFrame:
    """One row per (variant, truth, ε), scenarios and draws pooled.

    Returns
    -------
    DataFrame
        ``formulation, truth, eps``, ``worst_ratio`` (largest exact risk over the enforced ε),
        ``trace_vs_paper`` (mean trace over ``paper-baseline``'s at the same truth and ε),
        ``cells``.
    """
    f = sources.load_study(NAME, results, quick=quick)
    missing = [c for c in REQUIRED if c not in f.columns]
    if missing:
        raise SettingsError("results", f"columns {sorted(f.columns)}", f"must include {missing}")
    g = f.groupby(["formulation", "truth", "eps"], sort=False)
    out = g.agg(
        worst_ratio=("max_p_over_eps", "max"),
        mean_trace=("mean_trace", "mean"),
        cells=("mean_trace", "size"),
    ).reset_index()
    paper = out[out["formulation"] == "paper-baseline"].set_index(["truth", "eps"])["mean_trace"]
    base = paper.reindex(pd.MultiIndex.from_frame(out[["truth", "eps"]])).to_numpy()
    out["trace_vs_paper"] = out["mean_trace"] / base
    return out[list(COLUMNS)]


def make(
    out_dir: str | Path, results: str | Path | pd.DataFrame | None = None, *, quick: bool = False
) -> list[Path]:
    """Write ``risk-models.png`` and ``.pdf`` into ``out_dir``."""
    frame = data(results, quick=quick)
    variants = list(dict.fromkeys([*FORMULATIONS, *frame["formulation"]]))
    variants = [v for v in variants if v in set(frame["formulation"])]
    truths = [t for t in TRUTHS if t in set(frame["truth"])]
    worst = frame.groupby(["formulation", "truth"])["worst_ratio"].max()
    width = 0.8 / max(len(truths), 1)
    with style.figure(10.0, 4.3, 1, 2) as (fig, axes):
        ax, cost = axes[0]
        x = np.arange(len(variants))
        for n, truth in enumerate(truths):
            heights = [worst.get((v, truth), np.nan) for v in variants]
            offset = (n - (len(truths) - 1) / 2) * width
            ax.bar(x + offset, heights, width, color=style.series_color(n), label=truth)
        ax.axhline(1.0, color="0.2", lw=1.0, ls="--", label="promise (risk = enforced ε)")
        ax.set_yscale("log")
        ax.set_xticks(x, variants, rotation=25, ha="right")
        ax.set_ylabel("worst exact risk / enforced ε")
        ax.set_title("Promise under the true source")
        handles, labels = ax.get_legend_handles_labels()
        fig.legend(handles, labels, loc="outside lower center", ncol=4, fontsize=7, title="truth")
        ax.grid(True, axis="y", alpha=0.25)
        gauss = frame[frame["truth"] == truths[0]].groupby("formulation")["trace_vs_paper"].mean()
        # Points, not bars: the differences are a few per cent around 1.
        cost.plot(x, [gauss.get(v, np.nan) for v in variants], "o", color="0.3", ms=6)
        cost.axhline(1.0, color="0.2", lw=1.0, ls="--")
        cost.set_xticks(x, variants, rotation=25, ha="right")
        cost.set_ylabel("mean trace / paper-baseline's")
        cost.set_title(f"Cost in tracking ({truths[0]} truth)")
        cost.grid(True, axis="y", alpha=0.25)
        fig.suptitle("Risk models: promise against truth, and their price", fontsize=10)
        return style.save(fig, out_dir, NAME)
