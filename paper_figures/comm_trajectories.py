"""Figure ``comm-trajectories``: the paper's Fig. bm_typeII_qualitative.

The three comm settings (rows: Σ = 0.01 I, ε₂ = 0.3; Σ = 0.05 I, ε₂ = 0.3;
Σ = 0.01 I, ε₂ = 0.02) at three moments of the run (columns), in the layout of
:mod:`.trajectories`: four robots, two targets circling counter-clockwise through one comm
zone, the jammer density in blue with its mean, the largest jamming radius δ₂·c_max
dotted.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from . import sources, trajectories

__all__ = ["FIGSIZE", "NAME", "SETTINGS", "data", "make"]

NAME = "comm-trajectories"
SETTINGS = sources.COMM_SETTINGS
#: Inches (PNG: 990 × 1089 pixels at :data:`~scp_dzone.paper_figures.style.DPI`).
FIGSIZE = (3 * trajectories.PANEL, 3 * trajectories.PANEL + 0.9)


def data(runs: sources.Runs = None, *, quick: bool = False) -> pd.DataFrame:
    """The trails drawn (columns in :func:`.trajectories.data`)."""
    return trajectories.data(SETTINGS, runs, quick=quick)


def make(out_dir: str | Path, runs: sources.Runs = None, *, quick: bool = False) -> list[Path]:
    """Write ``comm-trajectories.png`` and ``.pdf`` into ``out_dir``."""
    return trajectories.make_grid(NAME, SETTINGS, out_dir, runs, quick=quick)
