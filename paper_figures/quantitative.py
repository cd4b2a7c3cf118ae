"""Figure ``quantitative``: trace and risk over time, the paper's Fig. quant.

Four panels: (a) Σ_j Tr P_j over time for the three sensing settings (scaled to the steps
after the filter's first updates; the prior is off scale), (b) their
probability of sensor failure, (c) the trace for the three comm settings, (d) their
probability of jamming. Each risk panel draws the exact probability, maximum over robots
(the quantity the chance constraint bounds for every robot), and the paper's metric
(1000 source draws, averaged over robots: :func:`scp_dzone.reporting.plotting.paper_risk_metric`);
ε of each setting is dotted in the setting's colour.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from scp_dzone.reporting.plotting import TRACE_LABEL, paper_risk_metric

from . import sources, style
from .trajectories import setting_label

__all__ = ["COLUMNS", "FIGSIZE", "NAME", "data", "make"]

NAME = "quantitative"
#: Inches (PNG: 1034 × 704 pixels at :data:`~scp_dzone.paper_figures.style.DPI`).
FIGSIZE = (9.4, 6.4)
#: First step drawn to scale in the trace panels (the filter's first updates come before).
SETTLED = 3
#: Columns of :func:`data`.
COLUMNS = (
    "family",
    "scenario",
    "label",
    "step",
    "trace",
    "zone",
    "eps",
    "p_exact_max",
    "p_exact_mean",
    "p_paper",
    "excess",
)


def data(runs: sources.Runs = None, *, quick: bool = False) -> pd.DataFrame:
    """One row per setting × step.

    Returns
    -------
    DataFrame
        ``family`` ("sensing" or "comm"), ``scenario``, ``label`` (Σ and ε, mathtext),
        ``step``, ``trace`` (Σ_j Tr P_j), ``zone`` (the setting's one zone), ``eps``,
        ``p_exact_max`` / ``p_exact_mean`` (exact probability, max / mean over robots),
        ``p_paper`` (the paper's 1000-sample metric, mean over robots), ``excess``
        (max over robots of P_i − ε_i: ≤ 0 when every robot keeps its own ε). ``eps`` is
        the zone's ε (the smallest one when robots have their own).
    """
    names = (*sources.SENSING_SETTINGS, *sources.COMM_SETTINGS)
    frames = []
    for name, res in sources.load_runs(names, runs, quick=quick).items():
        family = "sensing" if res.scenario.sensing_zones else "comm"
        zone = f"{family}_0"
        r = res.risk[res.risk["zone"] == zone]
        exact = (
            r.assign(excess=r["probability"] - r["eps"])
            .groupby("step")
            .agg(
                p_exact_max=("probability", "max"),
                p_exact_mean=("probability", "mean"),
                excess=("excess", "max"),
            )
        )
        paper = paper_risk_metric(res)
        paper = paper[paper["zone"] == zone].set_index("step")["p_paper"]
        f = res.steps[["step", "trace"]].set_index("step").join(exact).join(paper)
        eps = float(r["eps"].min())
        frames.append(
            f.reset_index().assign(
                family=family, scenario=name, zone=zone, eps=eps, label=setting_label(res)
            )
        )
    return pd.concat(frames, ignore_index=True)[list(COLUMNS)]


def make(out_dir: str | Path, runs: sources.Runs = None, *, quick: bool = False) -> list[Path]:
    """Write ``quantitative.png`` and ``.pdf`` into ``out_dir``."""
    from matplotlib.lines import Line2D
    from matplotlib.ticker import MaxNLocator

    frame = data(runs, quick=quick)
    with style.figure(*FIGSIZE, 2, 2) as (fig, axes):
        for col, (family, what) in enumerate((("sensing", "sensor failure"), ("comm", "jamming"))):
            f = frame[frame["family"] == family]
            tax, pax = axes[0, col], axes[1, col]
            for n, (_name, g) in enumerate(f.groupby("scenario", sort=True)):
                c = style.series_color(n)
                label = g["label"].iloc[0]
                tax.plot(
                    g["step"], g["trace"], color=c, lw=1.5, ls=style.series_style(n), label=label
                )
                pax.plot(g["step"], g["p_exact_max"], color=c, lw=1.5, label=label)
                pax.plot(
                    g["step"], g["p_paper"], color=c, lw=0.8, ls="--", marker=".", ms=3, alpha=0.75
                )
                pax.axhline(g["eps"].iloc[0], color=c, ls=":", lw=1.3)
            letter = "ab" if col == 0 else "cd"
            short = "S" if family == "sensing" else "C"
            tax.set_title(rf"({letter[0]}) trace ($\mathbf{{{short}}}$), the prior off scale")
            pax.set_title(rf"({letter[1]}) probability of {what} ($\mathbf{{{short}}}$)")
            # The prior (step 0, Σ_j Tr P0) is an order of magnitude above the tracking
            # regime; scale to the steps after the first updates so the settings separate.
            settled = f.loc[f["step"] >= SETTLED, "trace"]
            if len(settled):
                tax.set_ylim(0.9 * settled.min(), 1.15 * settled.max())
            tax.set_ylabel(TRACE_LABEL)
            pax.set_ylabel(f"$P$({what})")
            # Head room above the largest ε for the legend of the line styles.
            pax.set_ylim(0.0, 1.5 * max(f["eps"].max(), f["p_exact_max"].max()))
            tax.legend(loc="upper right")
            keys = [
                Line2D([], [], color="0.3", lw=1.5, label="exact, max over robots"),
                Line2D(
                    [],
                    [],
                    color="0.3",
                    lw=0.8,
                    ls="--",
                    marker=".",
                    ms=3,
                    label="paper metric (1000 samples, robot mean)",
                ),
                Line2D([], [], color="0.3", ls=":", lw=1.3, label=r"$\epsilon$"),
            ]
            pax.legend(handles=keys, loc="upper left")
            for ax in (tax, pax):
                ax.xaxis.set_major_locator(MaxNLocator(integer=True))
                ax.set_xlabel("step $t$")
                ax.grid(True, which="major", alpha=0.25)
        return style.save(fig, out_dir, NAME)
