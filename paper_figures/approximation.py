"""Figure ``approximation``: the tangent half-space bound and its price (paper Fig. approximation).

Panel (a), in the plane of the source position: the density of an anisotropic source
x_S ~ N(μ, Σ), the disk ‖x_S − x‖ ≤ r of source positions that make a robot at x fail
(eq. integral_prob_typeI), and the tangent half-space aᵀ(x_S − x) ≤ r with
a = (μ − x)/‖μ − x‖ that contains it (eq. prob_ub_typeI): its Gaussian mass is the bound.
The robot sits on the half-space boundary, where the bound equals ε.

Panel (b), in the plane of the robot position: the exact boundary P(x ∈ S) = ε against the
boundary the half-space constraint imposes (eq. type_I_determin, a at x), found along rays
from μ. The exact boundary lies inside the half-space one: the ring between them is the
extra clearance the approximation demands.

:func:`data` returns the boundaries, one row per ray.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.optimize import brentq

from scp_dzone import risk
from scp_dzone.reporting.plotting import SENSING_COLOR, draw_density

from . import style

__all__ = ["FIGSIZE", "NAME", "Geometry", "data", "make"]

NAME = "approximation"
#: Figure size in inches (PNG: 1034 × 572 pixels at :data:`~scp_dzone.paper_figures.style.DPI`).
FIGSIZE = (9.4, 5.2)


@dataclass(frozen=True, kw_only=True)
class Geometry:
    """The zone drawn: source N(μ, Σ), clearance r, risk ε, and the ray of the robot of (a).

    Attributes
    ----------
    mu : tuple of float
    Sigma : tuple of tuple of float
        Anisotropic on purpose: the exact boundary is then not a circle.
    radius, eps : float
    robot_angle : float
        Direction (radians) from μ of the robot of panel (a), placed where the bound is ε;
        the default is a direction where the bound is loose (a far from the major axis).
    """

    mu: tuple[float, float] = (0.0, 0.0)
    Sigma: tuple[tuple[float, float], tuple[float, float]] = field(
        default=((0.6, 0.25), (0.25, 0.2))
    )
    radius: float = 1.0
    eps: float = 0.1
    robot_angle: float = np.deg2rad(255.0)


def _clearances(g: Geometry, angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distances from μ along each ray where the exact P, and the half-space bound, equal ε."""
    mu, S = np.asarray(g.mu), np.asarray(g.Sigma)
    u = np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    # On the ray x = μ + d·u the paper's a is −u, so aᵀ(μ − x) = d and the half-space
    # constraint d ≥ r + Φ⁻¹(1 − ε)·√(uᵀΣu) has a closed-form boundary.
    c_half = g.radius + risk.risk_quantile(g.eps) * np.sqrt(np.einsum("ki,ij,kj->k", u, S, u))
    c_exact = np.empty(len(angles))
    for k, uk in enumerate(u):

        def excess(d, uk=uk):
            return risk.sensing_probability(mu + d * uk, mu, S, g.radius) - g.eps

        # P along the ray falls with d (Anderson's theorem: Gaussian, centred convex set),
        # and the bound is ε at c_half, so the exact root lies in [0, c_half].
        c_exact[k] = 0.0 if excess(0.0) <= 0 else brentq(excess, 0.0, c_half[k], xtol=1e-10)
    return c_exact, c_half


def data(geometry: Geometry | None = None, *, n_angles: int = 181) -> pd.DataFrame:
    """The exact and the half-space boundary P = ε, along ``n_angles`` rays from μ.

    Returns
    -------
    DataFrame
        One row per ray: ``angle`` (radians), ``clearance_exact``, ``clearance_halfspace``
        (distance from μ where the exact probability, and the half-space bound, equal ε),
        ``x_exact, y_exact, x_halfspace, y_halfspace`` (those boundary points), ``eps``.
    """
    g = Geometry() if geometry is None else geometry
    angles = np.linspace(0.0, 2 * np.pi, n_angles)
    c_exact, c_half = _clearances(g, angles)
    u = np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    pe, ph = np.asarray(g.mu) + c_exact[:, None] * u, np.asarray(g.mu) + c_half[:, None] * u
    return pd.DataFrame(
        {
            "angle": angles,
            "clearance_exact": c_exact,
            "clearance_halfspace": c_half,
            "x_exact": pe[:, 0],
            "y_exact": pe[:, 1],
            "x_halfspace": ph[:, 0],
            "y_halfspace": ph[:, 1],
            "eps": g.eps,
        }
    )


def _robot(g: Geometry) -> np.ndarray:
    _, c_half = _clearances(g, np.array([g.robot_angle]))
    return np.asarray(g.mu) + c_half[0] * np.array([np.cos(g.robot_angle), np.sin(g.robot_angle)])


def make(out_dir: str | Path, *, geometry: Geometry | None = None, quick: bool = False) -> list:
    """Draw both panels; write ``approximation.png`` and ``.pdf`` into ``out_dir``."""
    from matplotlib.patches import Circle, Polygon

    g = Geometry() if geometry is None else geometry
    frame = data(g, n_angles=91 if quick else 181)
    mu, S, r = np.asarray(g.mu), np.asarray(g.Sigma), g.radius
    x0 = _robot(g)
    a = (mu - x0) / np.linalg.norm(mu - x0)
    p_exact = risk.sensing_probability(x0, mu, S, r)
    p_bound = risk.halfspace_probability(mu - x0, S, r)
    lim = 1.08 * max(float(frame["clearance_halfspace"].max()), np.linalg.norm(x0 - mu) + r)
    with style.figure(*FIGSIZE, 1, 2, layout="compressed") as (fig, axes):
        ax = axes[0, 0]
        draw_density(ax, mu, S, "sensing")
        t = np.array([-a[1], a[0]])  # along the tangent line
        foot = x0 + r * a
        far = 4 * lim
        half = [foot + far * t, foot - far * t, foot - far * t - far * a, foot + far * t - far * a]
        ax.add_patch(
            Polygon(
                half,
                closed=True,
                facecolor="0.6",
                alpha=0.18,
                edgecolor="none",
                label=r"half-space $a^\top(x_S - x) \leq r$",
            )
        )
        ax.plot(
            *np.transpose([foot - far * t, foot + far * t]),
            "-",
            color="0.25",
            lw=1.3,
            label=r"tangent line $a^\top(x_S - x) = r$",
        )
        ax.add_patch(
            Circle(
                x0,
                r,
                facecolor=SENSING_COLOR,
                alpha=0.25,
                edgecolor=SENSING_COLOR,
                lw=1.3,
                label=r"failure disk $\|x_S - x\| \leq r$",
            )
        )
        ax.plot(*mu, "o", color=SENSING_COLOR, ms=4, label=r"source mean $\mu$")
        ax.plot(*x0, "^", color=style.robot_color(0), ms=8, mec="black", mew=0.6, label="robot $x$")
        ax.annotate(
            "",
            xy=x0 + 0.6 * a,
            xytext=x0,
            arrowprops={"arrowstyle": "->", "color": "0.2", "lw": 1.2},
        )
        ax.text(*(x0 + 0.35 * a - 0.25 * t), "$a$", fontsize=10)
        sig = rf"$\Sigma = ({S[0, 0]:g}, {S[0, 1]:g}; {S[1, 0]:g}, {S[1, 1]:g})$, $r = {r:g}$"
        ax.set_title(
            f"(a) source density, {sig}\n"
            rf"exact $P = {p_exact:.3f}$, tangent bound $= {p_bound:.3f} = \epsilon$"
        )
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=3, fontsize=7)

        ax = axes[0, 1]
        draw_density(ax, mu, S, "sensing")
        ring = np.concatenate(
            [
                frame[["x_halfspace", "y_halfspace"]].to_numpy(),
                frame[["x_exact", "y_exact"]].to_numpy()[::-1],
            ]
        )
        ax.add_patch(
            Polygon(
                ring,
                closed=True,
                facecolor="0.6",
                alpha=0.3,
                edgecolor="none",
                label="extra clearance of the bound",
            )
        )
        ax.plot(
            frame["x_exact"],
            frame["y_exact"],
            "-",
            color=SENSING_COLOR,
            lw=1.6,
            label=r"exact boundary $P(x \in \mathcal{S}) = \epsilon$",
        )
        ax.plot(
            frame["x_halfspace"],
            frame["y_halfspace"],
            "--",
            color="0.15",
            lw=1.4,
            label=r"half-space boundary (bound $= \epsilon$)",
        )
        ax.add_patch(
            Circle(
                mu,
                r,
                fill=False,
                ls=":",
                lw=1.3,
                edgecolor=SENSING_COLOR,
                label="clearance $r$ around $\\mu$",
            )
        )
        ax.plot(*mu, "o", color=SENSING_COLOR, ms=4)
        ax.plot(*x0, "^", color=style.robot_color(0), ms=8, mec="black", mew=0.6)
        extra = frame["clearance_halfspace"] - frame["clearance_exact"]
        ax.set_title(
            rf"(b) boundaries of the safe set, $\epsilon = {g.eps:g}$"
            "\n"
            f"extra clearance {extra.min():.2f} to {extra.max():.2f}"
        )
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=2, fontsize=7)
        for ax in axes[0]:
            ax.set_xlim(mu[0] - lim, mu[0] + lim)
            ax.set_ylim(mu[1] - lim, mu[1] + lim)
            ax.set_aspect("equal")
            ax.set_xlabel("$x$")
            ax.set_ylabel("$y$")
            ax.grid(True, alpha=0.2)
        return style.save(fig, out_dir, NAME)
