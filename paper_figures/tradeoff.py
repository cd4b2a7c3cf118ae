"""Figure ``tradeoff``: the price of safety, from the ``tradeoff`` study.

Columns read from the study's ``results.parquet`` (one row per cell; names in the
constants below): ``scenario``, ``formulation``, ``eps`` (the swept risk level of every
zone), ``sigma2`` (the swept source variance, Σ = σ² I), ``mean_trace`` (mean
Σ_j Tr P_j over the executed steps) and, per kind of zone the scenario has,
``max_p_sensing`` / ``max_p_comm`` (the realised maximum exact probability over steps and
robots); the realised risk of a cell is the larger of the two. Seeds are aggregated per
(scenario, formulation, σ², ε): the mean of ``mean_trace`` and the maximum of the risk
(the worst realised risk).

One panel per scenario: mean trace against realised max risk, one colour and marker per
formulation, one line style per σ² through the ε values (in increasing ε, labelled on the
first formulation's line). Lower is better tracking, further left is safer.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from scp_dzone.errors import SettingsError
from scp_dzone.reporting.plotting import TRACE_LABEL

from . import sources, style

__all__ = ["COLUMNS", "NAME", "PANEL", "REQUIRED", "data", "make"]

NAME = "tradeoff"
SCENARIO, FORMULATION, EPS, SIGMA2 = "scenario", "formulation", "eps", "sigma2"
TRACE, RISK = "mean_trace", "max_risk"
#: Per-kind realised maximum exact probability; a cell has those of its scenario's zones.
RISK_BY_KIND = ("max_p_sensing", "max_p_comm")
REQUIRED = (SCENARIO, FORMULATION, EPS, SIGMA2, TRACE)
#: Columns of :func:`data`.
COLUMNS = (SCENARIO, FORMULATION, SIGMA2, EPS, TRACE, RISK, "seeds")
#: Inches per panel (two scenarios: PNG 1034 × 462 pixels at
#: :data:`~scp_dzone.paper_figures.style.DPI`).
PANEL = (4.7, 4.2)
MARKERS = ("o", "s", "^", "D", "v", "P", "X")


def _check(results: pd.DataFrame, required) -> None:
    missing = [c for c in required if c not in results.columns]
    if missing:
        raise SettingsError(
            "results", f"columns {sorted(results.columns)}", f"must include {missing}"
        )


def data(results: str | Path | pd.DataFrame | None = None, *, quick: bool = False) -> pd.DataFrame:
    """One row per (scenario, formulation, σ², ε), seeds aggregated.

    Returns
    -------
    DataFrame
        ``scenario, formulation, sigma2, eps``, ``mean_trace`` (mean over seeds),
        ``max_risk`` (realised max exact probability over zone kinds, max over seeds),
        ``seeds`` (cells aggregated).
    """
    f = sources.load_study(NAME, results, quick=quick)
    _check(f, REQUIRED)
    kinds = [c for c in RISK_BY_KIND if c in f.columns]
    if not kinds:
        raise SettingsError(
            "results", f"columns {sorted(f.columns)}", f"must include one of {list(RISK_BY_KIND)}"
        )
    f = f.assign(**{RISK: f[kinds].max(axis=1)})
    g = f.groupby([SCENARIO, FORMULATION, SIGMA2, EPS], sort=False)
    out = g.agg(**{TRACE: (TRACE, "mean"), RISK: (RISK, "max"), "seeds": (TRACE, "size")})
    return out.reset_index()[list(COLUMNS)]


def make(
    out_dir: str | Path, results: str | Path | pd.DataFrame | None = None, *, quick: bool = False
) -> list[Path]:
    """Write ``tradeoff.png`` and ``.pdf`` into ``out_dir``."""
    frame = data(results, quick=quick)
    scenarios = list(dict.fromkeys(frame[SCENARIO]))
    forms = list(dict.fromkeys(frame[FORMULATION]))
    sigmas = sorted(frame[SIGMA2].unique())
    with style.figure(PANEL[0] * len(scenarios), PANEL[1], 1, len(scenarios)) as (fig, axes):
        for ax, scen in zip(axes[0], scenarios, strict=True):
            for n, form in enumerate(forms):
                for m, sigma in enumerate(sigmas):
                    g = frame[
                        (frame[SCENARIO] == scen)
                        & (frame[FORMULATION] == form)
                        & (frame[SIGMA2] == sigma)
                    ].sort_values(EPS)
                    if g.empty:
                        continue
                    label = f"{form}" if m == 0 else None
                    ax.plot(
                        g[RISK],
                        g[TRACE],
                        color=style.series_color(n),
                        marker=MARKERS[n % len(MARKERS)],
                        ms=5,
                        lw=1.2,
                        ls=style.series_style(m),
                        label=label,
                    )
                    if n == 0:
                        for e, x, y in zip(g[EPS], g[RISK], g[TRACE], strict=True):
                            ax.annotate(
                                rf"$\epsilon={e:g}$",
                                (x, y),
                                xytext=(4, 3),
                                textcoords="offset points",
                                fontsize=6.5,
                                color="0.3",
                            )
            for m, sigma in enumerate(sigmas):
                ax.plot(
                    [], [], color="0.4", ls=style.series_style(m), label=rf"$\Sigma = {sigma:g}\,I$"
                )
            ax.set_title(scen)
            ax.set_xlabel("realised max exact risk")
            ax.set_ylabel(f"mean {TRACE_LABEL}")
            ax.set_xlim(left=0.0)
            ax.grid(True, alpha=0.25)
            ax.legend(loc="best", fontsize=6.5)
            ax.margins(x=0.12, y=0.08)
        fig.suptitle("Price of safety: tracking uncertainty against realised risk", fontsize=10)
        return style.save(fig, out_dir, NAME)
