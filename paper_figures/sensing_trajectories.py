"""Figure ``sensing-trajectories``: the paper's Fig. bm_typeI_qualitative.

The three sensing settings (rows: Σ = 0.05 I, ε₁ = 0.2; Σ = 0.5 I, ε₁ = 0.2;
Σ = 0.05 I, ε₁ = 0.05) at three moments of the run (columns), in the layout of
:mod:`.trajectories`: two robots, two targets crossing one sensing zone, the source
density in red with its mean, the clearance r = 2 dotted.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from . import sources, trajectories

__all__ = ["FIGSIZE", "NAME", "SETTINGS", "data", "make"]

NAME = "sensing-trajectories"
SETTINGS = sources.SENSING_SETTINGS
#: Inches (PNG: 990 × 1089 pixels at :data:`~scp_dzone.paper_figures.style.DPI`).
FIGSIZE = (3 * trajectories.PANEL, 3 * trajectories.PANEL + 0.9)


def data(runs: sources.Runs = None, *, quick: bool = False) -> pd.DataFrame:
    """The trails drawn (columns in :func:`.trajectories.data`)."""
    return trajectories.data(SETTINGS, runs, quick=quick)


def make(out_dir: str | Path, runs: sources.Runs = None, *, quick: bool = False) -> list[Path]:
    """Write ``sensing-trajectories.png`` and ``.pdf`` into ``out_dir``."""
    return trajectories.make_grid(NAME, SETTINGS, out_dir, runs, quick=quick)
