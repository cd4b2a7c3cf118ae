"""The shared look of the paper figures, built on :mod:`scp_dzone.reporting.plotting`.

The robot, target and zone colours, the density hues and the trace label come from the
core (:mod:`scp_dzone.reporting.plotting`), so a run's own figures and the paper's agree. This
module adds what only the multi-panel figures need: one colour per compared setting or
formulation (Paul Tol's *bright* scheme, colour-blind safe), the rc settings of a
publication figure (mathtext, font sizes, no top/right spines), the figure sizes, and
:func:`save`, which writes PNG and PDF side by side.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from scp_dzone.reporting.plotting import (
    COMM_COLOR,
    DENSITY_CMAPS,
    ROBOT_COLORS,
    SENSING_COLOR,
    TARGET_COLORS,
    TRACE_LABEL,
    robot_color,
    target_color,
)

__all__ = [
    "COMM_COLOR",
    "DENSITY_CMAPS",
    "DPI",
    "ROBOT_COLORS",
    "SENSING_COLOR",
    "SERIES_COLORS",
    "TARGET_COLORS",
    "TRACE_LABEL",
    "figure",
    "robot_color",
    "save",
    "series_color",
    "target_color",
]

#: Resolution of the PNGs: a 9-inch figure is about 1000 pixels wide.
DPI = 110
#: Compared settings / formulations: Tol bright blue, red, green, yellow, cyan, purple, grey,
#: then Tol muted indigo and olive for up to nine series.
SERIES_COLORS = (
    "#4477AA",
    "#EE6677",
    "#228833",
    "#CCBB44",
    "#66CCEE",
    "#AA3377",
    "#BBBBBB",
    "#332288",
    "#999933",
)
#: Line styles that go with the series colours, so that the series survive grey printing.
SERIES_STYLES = ("-", "--", "-.", ":", (0, (5, 1)), (0, (3, 1, 1, 1, 1, 1)))

_RC = {
    "font.size": 9.0,
    "axes.titlesize": 9.5,
    "axes.labelsize": 9.0,
    "legend.fontsize": 7.5,
    "xtick.labelsize": 8.0,
    "ytick.labelsize": 8.0,
    "mathtext.fontset": "dejavusans",
    "axes.spines.top": False,
    "axes.spines.right": False,
    "savefig.dpi": DPI,
    "figure.dpi": DPI,
    "pdf.fonttype": 42,  # TrueType in the PDF: editable text, accepted by publishers
}


def series_color(n: int) -> str:
    """Colour of the ``n``-th compared series (setting, formulation)."""
    return SERIES_COLORS[n % len(SERIES_COLORS)]


def series_style(n: int):
    """Line style of the ``n``-th compared series."""
    return SERIES_STYLES[n % len(SERIES_STYLES)]


@contextmanager
def figure(
    width: float, height: float, nrows: int = 1, ncols: int = 1, *, layout="constrained", **kw
) -> Iterator:
    """``(fig, axes)`` of the given size in inches, in the paper style, constrained layout.

    The figure is closed when the block ends, so that a batch of figures does not pile up
    in pyplot's registry. ``kw`` goes to :func:`matplotlib.pyplot.subplots`.
    """
    import matplotlib as mpl
    import matplotlib.pyplot as plt

    with mpl.rc_context(_RC):
        fig, axes = plt.subplots(
            nrows, ncols, figsize=(width, height), layout=layout, squeeze=False, **kw
        )
        try:
            yield fig, axes
        finally:
            plt.close(fig)


def save(fig, out_dir: str | Path, name: str) -> list[Path]:
    """Write ``name.png`` (at :data:`DPI`) and ``name.pdf`` into ``out_dir``; return both.

    The pixel size of the PNG is the figure size times :data:`DPI` (no tight bounding box:
    the documented size is the size written).
    """
    import matplotlib as mpl

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / f"{name}.png", out / f"{name}.pdf"]
    with mpl.rc_context(_RC):
        for p in paths:
            fig.savefig(p, dpi=DPI, format=p.suffix[1:])
    return paths
