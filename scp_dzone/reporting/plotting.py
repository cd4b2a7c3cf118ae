"""Figures of a closed-loop run: trajectories and danger zones, risk per step, trace.

The shared look of every figure of the toolkit lives here, so that the core's run figures
and the paper figures (``scp_dzone.paper_figures``, which builds on these constants) agree:
one colour-blind-safe colour per robot (Okabe–Ito, without its red and blue, which mark the
zones) and per target (Paul Tol's dark tones, black first as in the paper), sensing zones
in vermillion, comm zones in blue, mathtext labels, ε and Σ written on every zone, and time
shown by trails that fade into the past.

Every plotting function takes a run (:class:`RunFrames`: a
:class:`~scp_dzone.reporting.result.SimulationResult` or anything with its frames) and an
optional Axes, and returns the Axes it drew on. ``matplotlib.pyplot`` is imported inside
the functions and the backend is never forced: an interactive session keeps its backend,
and a headless one (no display, e.g. the CLI) gets matplotlib's automatic non-interactive
fallback. Use :func:`save_figure` to write PNG or PDF.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import numpy as np
import pandas as pd

from scp_dzone.errors import SettingsError
from scp_dzone.maths.kernels import neighbour_radius

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from scp_dzone.scenario import Scenario

__all__ = [
    "COMM_COLOR",
    "DENSITY_CMAPS",
    "ROBOT_COLORS",
    "SENSING_COLOR",
    "TARGET_COLORS",
    "TRACE_LABEL",
    "RunFrames",
    "draw_density",
    "draw_path",
    "draw_zones",
    "eps_text",
    "legend_handles",
    "paper_risk_metric",
    "plot_risk",
    "plot_trace",
    "plot_trajectories",
    "robot_color",
    "save_figure",
    "target_color",
]


class RunFrames(Protocol):
    """What the figures read: a :class:`~scp_dzone.reporting.result.SimulationResult`, or any object
    with its scenario and tidy frames (so this module does not import the simulator)."""

    scenario: Scenario
    formulation: str
    seed: int
    robots: pd.DataFrame
    targets: pd.DataFrame
    steps: pd.DataFrame
    risk: pd.DataFrame


#: Robots: Okabe–Ito orange, bluish green, reddish purple, sky blue, yellow, grey.
ROBOT_COLORS = ("#E69F00", "#009E73", "#CC79A7", "#56B4E9", "#F0E442", "#7F7F7F")
#: Targets: black, then Paul Tol's wine, indigo, olive, teal, purple.
TARGET_COLORS = ("#000000", "#882255", "#332288", "#999933", "#44AA99", "#AA4499")
SENSING_COLOR, COMM_COLOR = "#D55E00", "#0072B2"  # Okabe–Ito vermillion and blue
#: Matplotlib colormaps of the source densities, one hue per zone kind.
DENSITY_CMAPS = {"sensing": "Reds", "comm": "Blues"}
TRACE_LABEL = r"$\sum_j \mathrm{Tr}\,P_j$"
#: Markers of the start and of the end (the current position) of a path.
START, END = "o", "^"
#: Samples of the paper's risk metric (Sec. Simulations: 1000 draws of the source).
PAPER_SAMPLES = 1000


def robot_color(i: int) -> str:
    """Colour of robot ``i`` (the palette repeats after six robots)."""
    return ROBOT_COLORS[i % len(ROBOT_COLORS)]


def target_color(j: int) -> str:
    """Colour of target ``j`` (the palette repeats after six targets)."""
    return TARGET_COLORS[j % len(TARGET_COLORS)]


def eps_text(eps) -> str:
    """A zone's ε as text: one number when every robot shares it, else the per-robot list."""
    e = np.atleast_1d(np.asarray(eps, dtype=float))
    return f"{e[0]:g}" if np.all(e == e[0]) else "(" + ", ".join(f"{v:g}" for v in e) + ")"


def _axes(ax: Axes | None, figsize: tuple[float, float]) -> Axes:
    if ax is not None:
        return ax
    import matplotlib.pyplot as plt

    _, ax = plt.subplots(figsize=figsize, layout="constrained")
    return ax


def _step_axis(ax: Axes) -> None:
    from matplotlib.ticker import MaxNLocator

    ax.xaxis.set_major_locator(MaxNLocator(integer=True))  # steps are whole numbers
    ax.set_xlabel("step $t$")


# ------------------------------------------------------------------------------- zones
def _sigma_text(Sigma) -> str:
    S = np.asarray(Sigma, dtype=float)
    if S[0, 1] == 0 and S[0, 0] == S[1, 1]:
        return rf"\Sigma = {S[0, 0]:g}\,I"
    if S[0, 1] == 0:
        return rf"\Sigma = \mathrm{{diag}}({S[0, 0]:g}, {S[1, 1]:g})"
    return rf"\Sigma = ({S[0, 0]:g}, {S[0, 1]:g}; {S[0, 1]:g}, {S[1, 1]:g})"


def draw_density(ax: Axes, mu, Sigma, kind: str, reach: float = 0.0) -> None:
    """Shade the density of N(μ, Σ) in the hue of ``kind`` ("sensing" or "comm").

    Opacity follows the density relative to its peak (transparent where negligible); the
    shaded square spans 3.5 standard deviations of the major axis, at least ``0.05·reach``.
    """
    from matplotlib import colormaps
    from matplotlib.colors import ListedColormap

    mu, S = np.asarray(mu, dtype=float), np.asarray(Sigma, dtype=float)
    half = max(3.5 * np.sqrt(np.linalg.eigvalsh(S)[-1]), 0.05 * reach)
    g = np.linspace(-half, half, 121)
    X, Y = np.meshgrid(mu[0] + g, mu[1] + g)
    W = np.stack([X - mu[0], Y - mu[1]], axis=-1)
    Q = np.linalg.inv(S)
    f = np.exp(-0.5 * np.einsum("...i,ij,...j->...", W, Q, W))  # relative to the peak
    base = colormaps[DENSITY_CMAPS[kind]](np.linspace(0.35, 1.0, 256))
    base[:, 3] = np.linspace(0.0, 0.85, 256)  # alpha follows the density
    ax.imshow(
        f,
        extent=(X[0, 0], X[0, -1], Y[0, 0], Y[-1, 0]),
        origin="lower",
        cmap=ListedColormap(base),
        vmin=0.0,
        vmax=1.0,
        interpolation="bilinear",
        zorder=1,
    )


def draw_zones(
    ax: Axes,
    scenario,
    *,
    annotate: bool = True,
    density: bool = True,
) -> None:
    """Draw every danger zone of ``scenario``: source density, mean, dotted radius, label.

    Sensing zone l: the density of its source N(μ_l, Σ_l) in red with the mean as a dot,
    and the clearance r_l as a dotted circle around the mean. Comm zone k: the jammer
    density in blue, and the largest jamming radius δ₂·c_max (eq. comm_constraint_chance
    with c* = c_max) dotted. ``annotate`` writes ε and Σ next to each zone.
    """
    from matplotlib.patches import Circle

    c_max = scenario.robots.comm_range
    zones = [("sensing", n, z, z.radius) for n, z in enumerate(scenario.sensing_zones)]
    zones += [("comm", k, z, z.delta * c_max) for k, z in enumerate(scenario.comm_zones)]
    for kind, idx, z, radius in zones:
        color = SENSING_COLOR if kind == "sensing" else COMM_COLOR
        if density:
            draw_density(ax, z.mean, z.cov, kind, radius)
        ax.add_patch(Circle(z.mean, radius, fill=False, ec=color, ls=":", lw=1.5, zorder=2))
        ax.plot(*z.mean, "o", color=color, markersize=4, zorder=3)
        if annotate:
            sym, sub = (r"\mathcal{S}", 1) if kind == "sensing" else (r"\mathcal{C}", 2)
            eps, sigma = eps_text(z.eps), _sigma_text(z.cov)
            box = {"boxstyle": "round,pad=0.15", "facecolor": "white", "alpha": 0.75, "lw": 0}
            where = {
                "xytext": (0, 3),
                "textcoords": "offset points",
                "ha": "center",
                "va": "bottom",
            }
            ax.annotate(
                rf"${sym}_{idx + 1}$: $\epsilon_{sub} = {eps}$, ${sigma}$",
                xy=(z.mean[0], z.mean[1] + radius),
                color=color,
                fontsize="small",
                zorder=8,
                bbox=box,
                **where,
            )


# ------------------------------------------------------------------------------- paths
def draw_path(ax: Axes, xy, color, *, linewidth: float = 1.8, linestyle="-", fade=True, label=None):
    """A path that fades into the past: opacity grows from 0.15 (oldest) to 1 (newest).

    ``xy`` has shape (T, 2), oldest first. Returns the LineCollection.
    """
    from matplotlib.collections import LineCollection
    from matplotlib.colors import to_rgba

    xy = np.asarray(xy, dtype=float)
    seg = np.stack([xy[:-1], xy[1:]], axis=1)
    rgba = np.tile(to_rgba(color), (max(len(seg), 1), 1))
    if fade and len(seg) > 1:
        rgba[:, 3] = np.linspace(0.15, 1.0, len(seg))
    style = {"linewidths": linewidth, "linestyles": linestyle, "capstyle": "round"}
    lc = LineCollection(seg, colors=rgba[: len(seg)], label=label, zorder=5, **style)
    ax.add_collection(lc)
    return lc


def legend_handles(scenario) -> list:
    """Legend proxies of everything :func:`plot_trajectories` draws, at full colour.

    Zones present (density, mean, dotted radius per kind), one line per target and per
    robot, the start / now markers and the estimate style. Proxies rather than the drawn
    artists: a fading path would show its faint oldest segment.
    """
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    out, kinds = [], []
    if scenario.sensing_zones:
        kinds.append((SENSING_COLOR, "sensing source", "clearance $r$"))
    if scenario.comm_zones:
        kinds.append((COMM_COLOR, "jammer", r"jamming radius $\delta_2 c_{\max}$"))
    for color, src, ring in kinds:
        out += [
            Patch(facecolor=color, alpha=0.45, label=rf"{src} density $N(\mu, \Sigma)$"),
            Line2D([], [], marker="o", ms=4, color=color, ls="none", label=rf"{src} mean $\mu$"),
            Line2D([], [], color=color, ls=":", lw=1.5, label=ring),
        ]
    out += [
        Line2D([], [], color=target_color(j), lw=1.4, label=f"target {j + 1}")
        for j in range(scenario.N)
    ]
    out += [
        Line2D([], [], color=robot_color(i), lw=2.2, label=f"robot {i + 1}")
        for i in range(scenario.M)
    ]
    kw = {"color": "0.35", "linestyle": "none"}
    return [
        *out,
        Line2D([], [], marker=START, markersize=6, label="start", **kw),
        Line2D([], [], marker=END, markersize=7, label="robot now / end", **kw),
        Line2D([], [], marker="s", markersize=5, label="target now / end", **kw),
        Line2D([], [], color="0.35", linestyle="--", label="target estimate"),
    ]


def plot_trajectories(
    result: RunFrames,
    ax: Axes | None = None,
    *,
    step: int | None = None,
    trail: int | None = None,
    legend: bool = True,
    annotate: bool = True,
    title: str | None = None,
) -> Axes:
    """Robot and target paths with the danger zones (:func:`draw_zones`).

    One colour per robot and per target; trails fade into the past. Robots: a dot at the
    start and a triangle at ``step``; targets: the true path solid with a square at
    ``step``, the EKF estimate dashed in the target's colour.

    Parameters
    ----------
    result : RunFrames
    ax : matplotlib Axes, optional
        Drawn on if given, else a new figure is made.
    step : int, optional
        Draw the run up to this step (default: the last).
    trail : int, optional
        Draw only the last ``trail`` steps of each path (default: the whole path).
    legend, annotate : bool
        Draw the legend (outside the axes, on the right); write ε and Σ on the zones.
    title : str, optional
        Default: scenario, formulation, steps and seed.

    Returns
    -------
    matplotlib Axes
    """
    ax = _axes(ax, (9.0, 6.0))
    sc, rob, tgt = result.scenario, result.robots, result.targets
    last = int(rob["step"].max()) if step is None else int(step)
    first = 0 if trail is None else max(0, last - int(trail))
    draw_zones(ax, sc, annotate=annotate)

    def window(frame, col, idx):
        f = frame[(frame[col] == idx) & (frame["step"] <= last)]
        return f, f[f["step"] >= first]

    for j in range(sc.N):
        full, t = window(tgt, "target", j)
        c = target_color(j)
        # Labels name the artists for code that inspects the plot; the legend uses proxies.
        draw_path(ax, t[["x", "y"]], c, linewidth=1.4, label=f"target {j + 1}")
        est = f"target {j + 1} estimate"
        draw_path(ax, t[["x_hat", "y_hat"]], c, linewidth=0.8, linestyle="--", label=est)
        ax.plot(*full[["x", "y"]].iloc[0], START, color=c, markersize=5, zorder=6)
        ax.plot(*t[["x", "y"]].iloc[-1], "s", color=c, markersize=5, zorder=6)
    for i in range(sc.M):
        full, r = window(rob, "robot", i)
        c = robot_color(i)
        draw_path(ax, r[["x", "y"]], c, linewidth=2.2, label=f"robot {i + 1}")
        ax.plot(*full[["x", "y"]].iloc[0], START, color=c, markersize=6, mec="white", zorder=7)
        ax.plot(*r[["x", "y"]].iloc[-1], END, color=c, markersize=8, mec="black", mew=0.6, zorder=7)

    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    ax.set_xlabel("$x$")
    ax.set_ylabel("$y$")
    ax.grid(True, alpha=0.25)
    if title is None:
        title = f"{sc.name} — {result.formulation} (step {last}, seed {result.seed})"
    ax.set_title(title, fontsize="medium")
    if legend:
        # Outside the axes: a legend inside would hide paths in some scenario or other.
        ax.legend(
            handles=legend_handles(sc),
            loc="upper left",
            bbox_to_anchor=(1.02, 1.0),
            fontsize="small",
        )
    return ax


# -------------------------------------------------------------------------------- risk
def paper_risk_metric(
    result: RunFrames, *, samples: int = PAPER_SAMPLES, seed: int = 0
) -> pd.DataFrame:
    """The paper's risk metric per step and zone: 1000 source draws, averaged over robots.

    Sensing zone (Sec. Simulations, Fig. typeI_risk): a robot fails for a draw x_S when
    ‖x_S − x_i‖ < r. Comm zone (Fig. typeII_risk): robot i is jammed when
    ‖x_C − x_i‖ < δ₂·c*_i, with c*_i its distance to the furthest teammate *within* the
    communication range (no teammate in range: not jammed). Each step draws its own
    samples (seeded by ``(seed, step, zone)``) and every robot is tested on the same ones.

    Returns
    -------
    DataFrame
        ``step, zone, kind, eps`` (the zone's ε, the smallest one when robots have their
        own), ``p_paper`` (the fraction of draws, averaged over robots).
    """
    sc, rob = result.scenario, result.robots.sort_values(["step", "robot"])
    steps = np.unique(rob["step"].to_numpy())
    X = rob[["x", "y"]].to_numpy().reshape(len(steps), sc.M, 2)
    c_max = sc.robots.comm_range
    if sc.comm_zones:
        c_star = neighbour_radius(X, c_max)  # neighbours only, no cap
    zones = [
        ("sensing", n, z, np.full((len(steps), sc.M), z.radius))
        for n, z in enumerate(sc.sensing_zones)
    ]
    zones += [("comm", k, z, z.delta * c_star) for k, z in enumerate(sc.comm_zones)]
    rows = []
    for n, (kind, idx, z, radius) in enumerate(zones):
        L = np.linalg.cholesky(np.asarray(z.cov, dtype=float))
        for t, k in enumerate(steps):
            rng = np.random.default_rng([seed, int(k), n])
            draws = z.mean + rng.standard_normal((samples, 2)) @ L.T
            d = np.linalg.norm(draws[:, None, :] - X[t][None], axis=-1)
            p = float(np.mean(d < radius[t]))
            rows.append((int(k), f"{kind}_{idx}", kind, float(np.min(z.eps)), p))
    return pd.DataFrame(rows, columns=["step", "zone", "kind", "eps", "p_paper"])


def plot_risk(result: RunFrames, ax: Axes | None = None, *, metric: bool = True) -> Axes:
    """Exact probability per robot and zone over time, ε dotted, and the paper's metric.

    One colour per robot, one line style per zone (solid, dashed, dash-dot, …); each
    zone's ε is a dotted line in the zone's colour. With ``metric`` the paper's 1000-sample
    estimate averaged over robots (:func:`paper_risk_metric`) is drawn as grey markers.

    Parameters
    ----------
    result : RunFrames
    ax : matplotlib Axes, optional
    metric : bool
        Also draw the paper's 1000-sample metric.

    Returns
    -------
    matplotlib Axes
    """
    ax = _axes(ax, (8.0, 4.0))
    r = result.risk
    zones = list(dict.fromkeys(r["zone"]))
    styles = ["-", "--", "-.", (0, (5, 1, 1, 1, 1, 1))]
    paper = paper_risk_metric(result) if metric and zones else None
    for n, zone in enumerate(zones):
        z = r[r["zone"] == zone]
        ls = styles[n % len(styles)]
        kind, eps = z["kind"].iloc[0], np.unique(z["eps"].to_numpy())  # ε per robot
        for i, g in z.groupby("robot"):
            lab = f"robot {i + 1}" if n == 0 else None
            ax.plot(
                g["step"], g["probability"], ls=ls, color=robot_color(int(i)), lw=1.5, label=lab
            )
        zc = SENSING_COLOR if kind == "sensing" else COMM_COLOR
        for e in eps:
            ax.axhline(e, color=zc, linestyle=":", linewidth=1.4)
        ax.plot([], [], color="0.3", linestyle=ls, label=f"{zone} (ε = {eps_text(eps)}, dotted)")
        if paper is not None:
            p = paper[paper["zone"] == zone]
            lab = "paper metric (1000 samples, robot mean)" if n == 0 else None
            ax.plot(p["step"], p["p_paper"], ls="none", marker=".", ms=4, color="0.35", label=lab)
    _step_axis(ax)
    ax.set_ylabel(r"$P(\mathrm{robot\ in\ zone})$")
    ax.set_ylim(bottom=0.0)
    ax.grid(True, alpha=0.3)
    ax.set_title(f"{result.scenario.name} — {result.formulation}: exact risk", fontsize="medium")
    if zones:
        ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize="small")
    return ax


def plot_trace(result: RunFrames, ax: Axes | None = None) -> Axes:
    """Tracking uncertainty Σ_j Tr P_j per step (step 0 is the prior P0), log axis.

    Parameters
    ----------
    result : RunFrames
    ax : matplotlib Axes, optional

    Returns
    -------
    matplotlib Axes
    """
    ax = _axes(ax, (7.0, 3.6))
    s = result.steps
    ax.plot(s["step"], s["trace"], "-", color="0.15", linewidth=1.6)
    # The trace falls by orders of magnitude after the first update; a log axis shows both.
    ax.set_yscale("log")
    _step_axis(ax)
    ax.set_ylabel(TRACE_LABEL)
    ax.grid(True, which="both", alpha=0.3)
    ax.set_title(
        f"{result.scenario.name} — {result.formulation}: tracking uncertainty", fontsize="medium"
    )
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
