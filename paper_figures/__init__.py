"""The paper's figures, and new ones, in one shared style (``scp-dzone figures``).

One module per figure, each exposing ``data(...) -> DataFrame`` (the data it plots, with
documented columns) and ``make(out_dir, ...) -> list[Path]`` (PNG and PDF):

========================  ==========  =======================================================
name                      reads       what
========================  ==========  =======================================================
``approximation``         nothing     the tangent half-space bound against the exact boundary
``sensing-trajectories``  runs        Fig. bm_typeI_qualitative: 3 settings × 3 moments
``comm-trajectories``     runs        Fig. bm_typeII_qualitative
``quantitative``          runs        Fig. quant: trace and risk over time, both families
``mixed``                 runs        ``paper-mixed``: 2 sensing zones and 1 comm zone
``tightness``             study       bound / exact ratio and extra clearance heat maps
``tradeoff``              study       mean trace against realised risk across ε
``formulations``          study       per-formulation trace, risk / ε and ms per step
``resilience``            study       realised failure frequency against ε; trace vs failures
``risk-models``           study       risk / enforced ε per risk model under each true source
========================  ==========  =======================================================

Figures reading runs take run folders or results (:func:`.sources.load_runs`), and
simulate when given none; figures reading a study take its ``results.parquet``
(:func:`.sources.load_study`). :func:`make_figure` calls any of them by name.
"""

from __future__ import annotations

from importlib import import_module
from pathlib import Path
from types import ModuleType

from scp_dzone.errors import UnknownNameError

__all__ = [
    "FIGURES",
    "RUN_FIGURES",
    "STATIC_FIGURES",
    "STUDY_FIGURES",
    "figure_module",
    "make_figure",
]

STATIC_FIGURES = ("approximation",)
RUN_FIGURES = ("sensing-trajectories", "comm-trajectories", "quantitative", "mixed")
STUDY_FIGURES = ("tightness", "tradeoff", "formulations", "resilience", "risk-models")
#: Every figure name, in the order ``scp-dzone figures`` makes them.
FIGURES = (*STATIC_FIGURES, *RUN_FIGURES, *STUDY_FIGURES)


def figure_module(name: str) -> ModuleType:
    """The module of figure ``name``.

    Raises
    ------
    UnknownNameError
        For a name not in :data:`FIGURES`.
    """
    if name not in FIGURES:
        raise UnknownNameError("figure", name, list(FIGURES))
    return import_module(f".{name.replace('-', '_')}", __name__)


def make_figure(name: str, out_dir: str | Path, *, results=None, quick: bool = False) -> list:
    """Draw figure ``name`` into ``out_dir``; ``results`` are runs or study results as the
    figure reads them (ignored by the static figure). Returns the files written."""
    mod = figure_module(name)
    if name in STATIC_FIGURES:
        return mod.make(out_dir, quick=quick)
    return mod.make(out_dir, results, quick=quick)
