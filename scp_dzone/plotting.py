"""Figures of a closed-loop run: trajectories and danger zones, risk per step, trace.

Every function takes a :class:`~scp_dzone.simulate.SimulationResult` and an optional Axes,
and returns the Axes it drew on. ``matplotlib.pyplot`` is imported inside the functions and
the backend is never forced: an interactive session keeps its backend, and a headless one
(no display, e.g. the CLI) gets matplotlib's automatic non-interactive fallback. Use
:func:`save_figure` to write PNG or PDF.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import numpy as np

from .errors import SettingsError

if TYPE_CHECKING:
    import pandas as pd
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from .scenario import Scenario

__all__ = ["RunFrames", "plot_risk", "plot_trace", "plot_trajectories", "save_figure"]


class RunFrames(Protocol):
    """What the figures read: a :class:`~scp_dzone.simulate.SimulationResult`, or any object
    with its scenario and tidy frames (so this module does not import the simulator)."""

    scenario: Scenario
    robots: pd.DataFrame
    targets: pd.DataFrame
    steps: pd.DataFrame
    risk: pd.DataFrame


_SENSING, _COMM = "tab:red", "tab:blue"


def _axes(ax: Axes | None, figsize: tuple[float, float]) -> Axes:
    if ax is not None:
        return ax
    import matplotlib.pyplot as plt

    _, ax = plt.subplots(figsize=figsize, layout="constrained")
    return ax


def _step_axis(ax: Axes) -> None:
    from matplotlib.ticker import MaxNLocator

    ax.xaxis.set_major_locator(MaxNLocator(integer=True))  # steps are whole numbers
    ax.set_xlabel("step")


def _ellipse(ax: Axes, mu, Sigma, k: float, color: str, alpha: float, label=None) -> None:
    """Shade the k-σ ellipse {w : (w − μ)ᵀ Σ⁻¹ (w − μ) ≤ k²} of N(μ, Σ)."""
    from matplotlib.patches import Ellipse

    lam, vec = np.linalg.eigh(np.asarray(Sigma, dtype=float))
    # eigh sorts ascending: the last eigenvector is the major axis.
    angle = np.degrees(np.arctan2(vec[1, -1], vec[0, -1]))
    ax.add_patch(
        Ellipse(
            mu,
            2 * k * np.sqrt(lam[-1]),
            2 * k * np.sqrt(lam[0]),
            angle=angle,
            facecolor=color,
            edgecolor="none",
            alpha=alpha,
            label=label,
        )
    )


def _circle(ax: Axes, mu, radius: float, color: str, label=None) -> None:
    from matplotlib.patches import Circle

    ax.add_patch(
        Circle(mu, radius, fill=False, edgecolor=color, linestyle=":", linewidth=1.6, label=label)
    )


def plot_trajectories(result: RunFrames, ax: Axes | None = None) -> Axes:
    """Robot and target paths with the danger zones.

    Robots: shades of green, a dot at the start and a triangle at the end. Targets: true
    path black, EKF estimate dashed grey. Sensing zones (red): source mean, the 1σ and 2σ
    ellipses of its covariance, and a dotted circle of radius r around the mean. Comm zones
    (blue): jammer mean, its 1σ/2σ ellipses, and a dotted circle of radius δ·c_max, the
    largest jamming radius (eq. comm_constraint_chance with c* = c_max).

    Parameters
    ----------
    result : SimulationResult
    ax : matplotlib Axes, optional
        Drawn on if given, else a new figure is made.

    Returns
    -------
    matplotlib Axes
    """
    import matplotlib as mpl

    ax = _axes(ax, (9.5, 6.5))
    sc, rob, tgt = result.scenario, result.robots, result.targets
    greens = mpl.colormaps["Greens"](np.linspace(0.55, 0.95, max(sc.M, 1)))

    for i, zone in enumerate(sc.sensing_zones):
        first = i == 0
        _ellipse(
            ax, zone.mean, zone.cov, 2.0, _SENSING, 0.12, "sensing source 1σ/2σ" if first else None
        )
        _ellipse(ax, zone.mean, zone.cov, 1.0, _SENSING, 0.22)
        _circle(ax, zone.mean, zone.radius, _SENSING, "sensing zone radius r" if first else None)
        ax.plot(*zone.mean, "o", color=_SENSING, markersize=5)
    c_max = sc.robots.comm_range
    for k, zone in enumerate(sc.comm_zones):
        first = k == 0
        _ellipse(ax, zone.mean, zone.cov, 2.0, _COMM, 0.12, "jammer 1σ/2σ" if first else None)
        _ellipse(ax, zone.mean, zone.cov, 1.0, _COMM, 0.22)
        _circle(
            ax,
            zone.mean,
            zone.delta * c_max,
            _COMM,
            "max jamming radius δ·c_max" if first else None,
        )
        ax.plot(*zone.mean, "o", color=_COMM, markersize=5)

    for j in range(sc.N):
        t = tgt[tgt["target"] == j]
        ax.plot(
            t["x"],
            t["y"],
            "-",
            color="black",
            linewidth=1.4,
            label="target (true)" if j == 0 else None,
        )
        ax.plot(
            t["x_hat"],
            t["y_hat"],
            "--",
            color="0.55",
            linewidth=1.2,
            label="target (estimate)" if j == 0 else None,
        )
        ax.plot(t["x"].iloc[-1], t["y"].iloc[-1], "x", color="black", markersize=7)
    for i in range(sc.M):
        r = rob[rob["robot"] == i]
        ax.plot(r["x"], r["y"], "-", color=greens[i], linewidth=2.0, label=f"robot {i}")
        ax.plot(r["x"].iloc[0], r["y"].iloc[0], "o", color=greens[i], markersize=7)
        ax.plot(r["x"].iloc[-1], r["y"].iloc[-1], "^", color=greens[i], markersize=7)

    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.grid(True, alpha=0.3)
    ax.set_title(f"{sc.name} — {result.formulation} ({result.n_steps} steps, seed {result.seed})")
    # Outside the axes: a legend inside would hide paths in some scenario or other.
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize="small")
    return ax


def plot_risk(result: RunFrames, ax: Axes | None = None) -> Axes:
    """Exact risk per step, the maximum over robots, one line per zone, with dashed ε.

    Parameters
    ----------
    result : SimulationResult
    ax : matplotlib Axes, optional

    Returns
    -------
    matplotlib Axes
    """
    import matplotlib as mpl

    ax = _axes(ax, (7.5, 3.8))
    r = result.risk
    zones = list(dict.fromkeys(r["zone"]))
    n_s = sum(z.startswith("sensing") for z in zones)
    reds = mpl.colormaps["Reds"](np.linspace(0.5, 0.9, max(n_s, 1)))
    blues = mpl.colormaps["Blues"](np.linspace(0.5, 0.9, max(len(zones) - n_s, 1)))
    i_s = i_c = 0
    for zone in zones:
        z = r[r["zone"] == zone]
        worst = z.groupby("step")["probability"].max()
        if z["kind"].iloc[0] == "sensing":
            color, i_s = reds[i_s], i_s + 1
        else:
            color, i_c = blues[i_c], i_c + 1
        ax.plot(worst.index, worst.to_numpy(), "-", color=color, label=zone)
        ax.axhline(z["eps"].iloc[0], color=color, linestyle="--", linewidth=1.0)
    _step_axis(ax)
    ax.set_ylabel("P(robot in zone), max over robots")
    ax.set_ylim(bottom=0.0)
    ax.grid(True, alpha=0.3)
    ax.set_title(f"{result.scenario.name} — {result.formulation}: risk (dashed: ε)")
    if zones:
        ax.legend(loc="best", fontsize="small")
    return ax


def plot_trace(result: RunFrames, ax: Axes | None = None) -> Axes:
    """Tracking uncertainty Σ_j Tr P_j per step (step 0 is the prior P0).

    Parameters
    ----------
    result : SimulationResult
    ax : matplotlib Axes, optional

    Returns
    -------
    matplotlib Axes
    """
    ax = _axes(ax, (7.5, 3.8))
    s = result.steps
    ax.plot(s["step"], s["trace"], "-", color="tab:green")
    # The trace falls by orders of magnitude after the first update; a log axis shows both.
    ax.set_yscale("log")
    _step_axis(ax)
    ax.set_ylabel("Σ_j Tr P_j")
    ax.grid(True, which="both", alpha=0.3)
    ax.set_title(f"{result.scenario.name} — {result.formulation}: trace of the covariance")
    return ax


def save_figure(fig: Figure | Axes, path: str | Path, *, dpi: int = 150) -> Path:
    """Write a figure (or the figure of an Axes) as PNG, or PDF when ``path`` ends in .pdf.

    A path without a suffix gets ``.png``; the parent directory is created.

    Raises
    ------
    SettingsError
        For a suffix other than .png or .pdf.
    """
    fig = getattr(fig, "figure", fig)  # an Axes knows its figure; a Figure is its own
    path = Path(path)
    if path.suffix == "":
        path = path.with_suffix(".png")
    fmt = path.suffix.lower().lstrip(".")
    if fmt not in ("png", "pdf"):
        raise SettingsError("path", str(path), "figure suffix must be .png or .pdf")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format=fmt, dpi=dpi)
    return path
