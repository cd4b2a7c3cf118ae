"""Figure ``mixed``: three robots, three targets, two sensing zones and one comm zone.

The scenario of the paper's hardware run (Fig. hardware_scene c, ``paper-mixed``): one
target circles at the top, two cross from left to right at the bottom. Left: the whole run
with trails fading into the past, every zone's density, radius, ε and Σ. Right: Σ_j Tr P_j
over time, and for each zone the exact probability (maximum over robots) with its ε dotted
and the paper's 1000-sample metric.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from scp_dzone.reporting.plotting import (
    COMM_COLOR,
    SENSING_COLOR,
    TRACE_LABEL,
    legend_handles,
    paper_risk_metric,
    plot_trajectories,
)

from . import sources, style
from .quantitative import SETTLED

__all__ = ["COLUMNS", "FIGSIZE", "NAME", "data", "make"]

NAME = "mixed"
#: Inches (PNG: 1100 × 594 pixels at :data:`~scp_dzone.paper_figures.style.DPI`).
FIGSIZE = (10.0, 5.4)
#: Columns of :func:`data`.
COLUMNS = ("scenario", "step", "trace", "zone", "kind", "eps", "p_exact_max", "excess", "p_paper")


def data(runs: sources.Runs = None, *, quick: bool = False) -> pd.DataFrame:
    """One row per step × zone of the ``paper-mixed`` run.

    Returns
    -------
    DataFrame
        ``scenario, step, trace`` (Σ_j Tr P_j), ``zone, kind, eps``, ``p_exact_max``
        (exact probability, max over robots), ``excess`` (max over robots of P_i − ε_i:
        ≤ 0 when every robot keeps its own ε) and ``p_paper`` (the paper's 1000-sample
        metric, mean over robots); ``eps`` is the smallest over robots.
    """
    res = sources.load_runs([sources.MIXED], runs, quick=quick)[sources.MIXED]
    r = res.risk.assign(excess=res.risk["probability"] - res.risk["eps"])
    f = (
        r.groupby(["step", "zone", "kind"], sort=False)
        .agg(eps=("eps", "min"), p_exact_max=("probability", "max"), excess=("excess", "max"))
        .reset_index()
    )
    f = f.merge(paper_risk_metric(res)[["step", "zone", "p_paper"]], on=["step", "zone"])
    f = f.merge(res.steps[["step", "trace"]], on="step")
    return f.assign(scenario=sources.MIXED)[list(COLUMNS)]


def make(out_dir: str | Path, runs: sources.Runs = None, *, quick: bool = False) -> list[Path]:
    """Write ``mixed.png`` and ``.pdf`` into ``out_dir``."""
    res = sources.load_runs([sources.MIXED], runs, quick=quick)[sources.MIXED]
    frame = data({sources.MIXED: res})
    with style.figure(*FIGSIZE, 2, 2, gridspec_kw={"width_ratios": [1.25, 1]}) as (fig, axes):
        gs = axes[0, 0].get_gridspec()
        for ax in axes[:, 0]:
            ax.remove()
        big = fig.add_subplot(gs[:, 0])
        plot_trajectories(
            res,
            big,
            legend=False,
            title=f"(a) {sources.MIXED}, {res.formulation}, {res.n_steps} steps",
        )
        big.legend(
            handles=legend_handles(res.scenario),
            loc="upper center",
            bbox_to_anchor=(0.5, -0.1),
            ncol=4,
            fontsize=6.5,
        )

        tax, pax = axes[0, 1], axes[1, 1]
        tr = frame.drop_duplicates("step")
        tax.plot(tr["step"], tr["trace"], color="0.15", lw=1.5)
        settled = tr.loc[tr["step"] >= SETTLED, "trace"]
        if len(settled):  # as in `quantitative`: the prior would flatten the curve
            tax.set_ylim(0.9 * settled.min(), 1.15 * settled.max())
        tax.set_ylabel(TRACE_LABEL)
        tax.set_title("(b) tracking uncertainty, the prior off scale")
        styles = {"sensing_0": "-", "sensing_1": "--", "comm_0": "-"}
        for n, (zone, g) in enumerate(frame.groupby("zone", sort=False)):
            c = SENSING_COLOR if g["kind"].iloc[0] == "sensing" else COMM_COLOR
            ls = styles.get(zone, style.series_style(n))
            pax.plot(
                g["step"],
                g["p_exact_max"],
                color=c,
                ls=ls,
                lw=1.5,
                label=f"{zone}, ε = {g['eps'].iloc[0]:g}",
            )
            pax.plot(g["step"], g["p_paper"], color=c, ls="none", marker=".", ms=3, alpha=0.7)
            pax.axhline(g["eps"].iloc[0], color=c, ls=":", lw=1.2)
        pax.plot([], [], color="0.4", ls="none", marker=".", label="paper metric (1000 samples)")
        pax.plot([], [], color="0.4", ls=":", label=r"$\epsilon$")
        pax.set_ylim(0.0, 1.45 * frame["eps"].max())
        pax.set_ylabel(r"$P$(robot in zone), max over robots")
        pax.set_title("(c) exact risk per zone")
        pax.legend(loc="upper left", ncol=2, fontsize=6.5)
        for ax in (tax, pax):
            ax.set_xlabel("step $t$")
            ax.grid(True, alpha=0.25)
        return style.save(fig, out_dir, NAME)
