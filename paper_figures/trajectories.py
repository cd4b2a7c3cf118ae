"""The layout of the paper's qualitative figures (bm_typeI_qualitative, bm_typeII_qualitative).

One row per setting (scenario), one column per moment of the run: robots and targets with
their recent trails (fading into the past), the source density with its mean, and the
clearance as a dotted circle (:func:`scp_dzone.reporting.plotting.plot_trajectories`). All panels
of a row share their limits, so the moments compare. The figures ``sensing-trajectories``
and ``comm-trajectories`` are this layout on the sensing and the comm settings.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from scp_dzone.reporting.plotting import eps_text, legend_handles, plot_trajectories

from . import sources, style

__all__ = ["COLUMNS", "data", "make_grid", "moments", "setting_label", "view_limits"]

#: Columns of :func:`data`.
COLUMNS = ("scenario", "row", "moment", "entity", "index", "step", "x", "y")
#: Inches per panel; the figure adds a legend band below.
PANEL = 3.0


def moments(n_steps: int, count: int = 3) -> list[int]:
    """``count`` evenly spaced moments of a run of ``n_steps`` steps, the last one included."""
    return [round(n_steps * (c + 1) / count) for c in range(count)]


def _trail(n_steps: int, count: int) -> int:
    return max(1, int(np.ceil(n_steps / count)))


def setting_label(result) -> str:
    """Mathtext label of a setting: each zone's Σ and ε (e.g. ``Σ = 0.05 I, ε₁ = 0.2``)."""
    sc = result.scenario
    parts = []
    for zones, sub in ((sc.sensing_zones, 1), (sc.comm_zones, 2)):
        for z in zones:
            S = np.asarray(z.cov)
            sig = rf"{S[0, 0]:g}\,I" if S[0, 1] == 0 and S[0, 0] == S[1, 1] else "Σ"
            parts.append(rf"$\Sigma = {sig}$, $\epsilon_{sub} = {eps_text(z.eps)}$")
    return "; ".join(parts) or sc.name


def data(
    names: Sequence[str], runs: sources.Runs = None, *, quick: bool = False, count: int = 3
) -> pd.DataFrame:
    """The points each panel draws: the recent trails of robots, targets and estimates.

    Returns
    -------
    DataFrame
        ``scenario, row`` (setting index), ``moment`` (the step the panel shows),
        ``entity`` ("robot", "target" or "estimate"), ``index`` (robot or target number,
        from 0), ``step, x, y`` for every step of the trail drawn (the last ``⌈T/count⌉``
        steps up to the moment).
    """
    frames = []
    for row, (name, res) in enumerate(sources.load_runs(names, runs, quick=quick).items()):
        T, trail = res.n_steps, _trail(res.n_steps, count)
        rob = res.robots.rename(columns={"robot": "index"}).assign(entity="robot")
        tgt = res.targets.rename(columns={"target": "index"})
        est = tgt.drop(columns=["x", "y"]).rename(columns={"x_hat": "x", "y_hat": "y"})
        parts = [rob, tgt.assign(entity="target"), est.assign(entity="estimate")]
        every = pd.concat([p[["entity", "index", "step", "x", "y"]] for p in parts])
        for k in moments(T, count):
            win = every[(every["step"] <= k) & (every["step"] >= k - trail)]
            frames.append(win.assign(scenario=name, row=row, moment=k))
    return pd.concat(frames, ignore_index=True)[list(COLUMNS)]


def view_limits(res) -> tuple[tuple[float, float], tuple[float, float]]:
    """Square view over the whole run and its zones (radius circles included)."""
    sc = res.scenario
    pts = [res.robots[["x", "y"]].to_numpy(), res.targets[["x", "y"]].to_numpy()]
    c_max = sc.robots.comm_range
    for z, rad in [(z, z.radius) for z in sc.sensing_zones] + [
        (z, z.delta * c_max) for z in sc.comm_zones
    ]:
        pts.append(np.asarray(z.mean) + rad * np.array([[1, 1], [-1, -1]]))
    P = np.concatenate(pts)
    lo, hi = P.min(axis=0), P.max(axis=0)
    mid, half = (lo + hi) / 2, 0.54 * float((hi - lo).max())
    return (mid[0] - half, mid[0] + half), (mid[1] - half, mid[1] + half)


def make_grid(
    name: str,
    names: Sequence[str],
    out_dir: str | Path,
    runs: sources.Runs = None,
    *,
    quick: bool = False,
    count: int = 3,
    title: str = "",
) -> list[Path]:
    """Draw the settings × moments grid of ``names``; write ``name.png`` and ``name.pdf``."""
    results = sources.load_runs(names, runs, quick=quick)
    n = len(results)
    size = (PANEL * count, PANEL * n + 0.9)  # a band below the panels for the legend
    with style.figure(*size, n, count, layout="compressed") as (fig, axes):
        for row, res in enumerate(results.values()):
            T = res.n_steps
            xlim, ylim = view_limits(res)
            for col, k in enumerate(moments(T, count)):
                ax = axes[row, col]
                plot_trajectories(
                    res,
                    ax,
                    step=k,
                    trail=_trail(T, count),
                    legend=False,
                    annotate=col == 0,
                    title=f"$t = {k}$",
                )
                ax.set_xlim(*xlim)
                ax.set_ylim(*ylim)
                ax.set_aspect("equal", adjustable="box")
                if col:
                    ax.set_ylabel("")
                if row < n - 1:
                    ax.set_xlabel("")
            axes[row, 0].set_ylabel(f"{setting_label(res)}\n$y$")
        last = next(iter(results.values()))
        fig.legend(
            handles=legend_handles(last.scenario),
            loc="outside lower center",
            ncol=6,
            fontsize=7,
            frameon=False,
        )
        if title:
            fig.suptitle(title, fontsize=10)
        return style.save(fig, out_dir, name)
