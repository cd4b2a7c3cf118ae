"""Figure ``tightness``: how conservative the tangent half-space is, from the ``tightness`` study.

Reads the study's ``results.parquet`` (the study's contract: one row per case with the columns
``kind, distance, angle, radius, cov_xx, cov_xy, cov_yy, eps, p_exact, p_halfspace,
p_mc1000, clearance_exact, clearance_halfspace``; the robot sits at
``mean + distance·(cos angle, sin angle)``, and the clearances are the distances along that
ray where the exact probability and the half-space bound equal ε). Uses the isotropic
sensing cases (``cov_xx == cov_yy``, ``cov_xy == 0``, σ = √cov_xx):

(a) the ratio bound / exact probability, median over ε and angle, by (σ, distance / r)
    (the distance in multiples of the radius, so that radii share columns), on a log colour
    scale (1 = tight);
(b) the extra clearance ``clearance_halfspace − clearance_exact`` the half-space demands
    beyond the exact boundary, median over radius, distance and angle, by (σ, ε), in metres
    with the percentage of the exact clearance written in each cell.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from scp_dzone.errors import SettingsError

from . import sources, style

__all__ = ["COLUMNS", "FIGSIZE", "NAME", "REQUIRED", "data", "make"]

NAME = "tightness"
#: Inches (PNG: 1034 × 440 pixels at :data:`~scp_dzone.paper_figures.style.DPI`).
FIGSIZE = (9.4, 4.0)
#: Columns the study results must have.
REQUIRED = (
    "kind",
    "distance",
    "angle",
    "radius",
    "cov_xx",
    "cov_xy",
    "cov_yy",
    "eps",
    "p_exact",
    "p_halfspace",
    "clearance_exact",
    "clearance_halfspace",
)
#: Columns of :func:`data`.
COLUMNS = ("panel", "sigma", "key", "value", "percent", "cases")
#: Exact probabilities below this are left out of the ratio (the ratio of two underflows).
P_FLOOR = 1e-12


def _isotropic_sensing(results: pd.DataFrame) -> pd.DataFrame:
    missing = [c for c in REQUIRED if c not in results.columns]
    if missing:
        raise SettingsError(
            "results",
            f"columns {sorted(results.columns)}",
            f"must include {missing} (the tightness study's contract)",
        )
    iso = (results["kind"] == "sensing") & (results["cov_xy"] == 0)
    iso &= np.isclose(results["cov_xx"], results["cov_yy"], rtol=1e-12, atol=0.0)
    f = results[iso]
    if f.empty:
        raise SettingsError("results", f"{len(results)} rows", "has no isotropic sensing case")
    return f.assign(sigma=np.sqrt(f["cov_xx"]))


def data(results: str | Path | pd.DataFrame | None = None, *, quick: bool = False) -> pd.DataFrame:
    """The cells of both heat maps.

    Parameters
    ----------
    results : DataFrame, folder or None
        The study's results, or a folder holding ``tightness/results.parquet`` (default
        ``out/studies``), as :func:`.sources.load_study` reads it.

    Returns
    -------
    DataFrame
        ``panel`` ("ratio" or "extra_clearance"), ``sigma``, ``key`` (distance / radius for
        "ratio", ε for "extra_clearance"), ``value`` (median bound / exact ratio, or median
        extra clearance in metres), ``percent`` (extra clearance in % of the exact clearance,
        NaN for "ratio"), ``cases`` (rows aggregated).
    """
    f = _isotropic_sensing(sources.load_study(NAME, results, quick=quick))
    ok = f[f["p_exact"] > P_FLOOR]
    ratio = (
        ok.assign(value=ok["p_halfspace"] / ok["p_exact"], key=ok["distance"] / ok["radius"])
        .groupby(["sigma", "key"])["value"]
        .agg(["median", "size"])
        .reset_index()
        .rename(columns={"median": "value", "size": "cases"})
        .assign(panel="ratio", percent=np.nan)
    )
    reach = f[f["clearance_exact"] > 0]
    extra = reach["clearance_halfspace"] - reach["clearance_exact"]
    pct = 100 * extra / reach["clearance_exact"]
    clr = (
        reach.assign(value=extra, percent=pct)
        .groupby(["sigma", "eps"])
        .agg(value=("value", "median"), percent=("percent", "median"), cases=("value", "size"))
        .reset_index()
        .rename(columns={"eps": "key"})
        .assign(panel="extra_clearance")
    )
    return pd.concat([ratio, clr], ignore_index=True)[list(COLUMNS)]


def _heat(ax, cells: pd.DataFrame, norm, cmap: str, xlabel: str, fmt, label: str, fig) -> None:
    grid = cells.pivot(index="sigma", columns="key", values="value")
    im = ax.imshow(grid.to_numpy(), origin="lower", aspect="auto", cmap=cmap, norm=norm)
    ax.set_xticks(range(grid.shape[1]), [f"{v:.3g}" for v in grid.columns])
    ax.set_yticks(range(grid.shape[0]), [f"{v:.3g}" for v in grid.index])
    ax.set_xlabel(xlabel)
    ax.set_ylabel(r"source std $\sigma$ ($\Sigma = \sigma^2 I$)")
    text = cells.set_index(["sigma", "key"])
    for (r, s), (c, k) in (
        (rs, ck) for rs in enumerate(grid.index) for ck in enumerate(grid.columns)
    ):
        if (s, k) in text.index and np.isfinite(text.loc[(s, k), "value"]):
            v = norm(text.loc[(s, k), "value"])
            ax.text(
                c,
                r,
                fmt(text.loc[(s, k)]),
                ha="center",
                va="center",
                fontsize=6.5,
                color="white" if v > 0.6 else "black",
            )
    from matplotlib.ticker import FormatStrFormatter

    bar = fig.colorbar(im, ax=ax, label=label, shrink=0.9)
    bar.ax.yaxis.set_major_formatter(FormatStrFormatter("%.3g"))
    bar.ax.yaxis.set_minor_formatter(FormatStrFormatter("%.3g"))


def make(
    out_dir: str | Path, results: str | Path | pd.DataFrame | None = None, *, quick: bool = False
) -> list[Path]:
    """Write ``tightness.png`` and ``.pdf`` into ``out_dir``."""
    from matplotlib.colors import LogNorm, Normalize

    cells = data(results, quick=quick)
    ratio, clr = cells[cells["panel"] == "ratio"], cells[cells["panel"] == "extra_clearance"]
    with style.figure(*FIGSIZE, 1, 2) as (fig, axes):
        hi = max(float(ratio["value"].max()), 1.0 + 1e-9) if len(ratio) else 2.0
        _heat(
            axes[0, 0],
            ratio,
            LogNorm(1.0, hi),
            "viridis",
            r"distance from the mean $\|x - \mu\| / r$",
            lambda row: f"{row['value']:.3g}",
            "bound / exact probability",
            fig,
        )
        _heat(
            axes[0, 1],
            clr,
            Normalize(0.0, max(float(clr["value"].max()), 1e-9)),
            "magma_r",
            r"risk level $\epsilon$",
            lambda row: f"{row['value']:.2f}\n{row['percent']:.0f}%",
            "extra clearance (m)",
            fig,
        )
        axes[0, 0].set_title(
            f"(a) tangent bound / exact probability\n(blank: exact below {P_FLOOR:g})"
        )
        axes[0, 1].set_title("(b) extra clearance of the half-space (m, % of exact)")
        return style.save(fig, out_dir, NAME)
