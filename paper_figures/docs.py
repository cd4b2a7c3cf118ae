"""Regenerate the README's figures: ``python -m scp_dzone.paper_figures.docs`` (``make figures``).

Draws every figure that has its data (the run figures simulate; the study figures need
their study results under ``out/studies``) into ``out/figures`` as PNG and PDF, then writes
compact copies of the main PNGs into ``docs/figures`` (a 256-colour palette: about a third
of the size, at most ~150 kB each). These copies are the only generated files the
repository tracks.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from . import STUDY_FIGURES, make_figure, sources

__all__ = ["DOC_FIGURES", "compact_png", "main"]

#: Figures the README shows.
DOC_FIGURES = (
    "approximation",
    "sensing-trajectories",
    "comm-trajectories",
    "quantitative",
    "mixed",
)


def compact_png(src: str | Path, dst: str | Path) -> Path:
    """Copy a PNG as a 256-colour palette image (no dithering: flat colours stay flat)."""
    from PIL import Image

    dst = Path(dst)
    dst.parent.mkdir(parents=True, exist_ok=True)
    with Image.open(src) as im:
        q = im.convert("RGB").quantize(
            256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE
        )
        q.save(dst, optimize=True)
    return dst


def main(argv: list[str] | None = None) -> int:
    """Draw all figures into ``--out`` and the compact README copies into ``--docs``."""
    p = argparse.ArgumentParser(prog="python -m scp_dzone.paper_figures.docs")
    p.add_argument("--out", default="out/figures")
    p.add_argument("--docs", default="docs/figures")
    p.add_argument("--quick", action="store_true")
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    for name in (*DOC_FIGURES, *STUDY_FIGURES):
        if name in STUDY_FIGURES:
            sources.ensure_study(name, quick=args.quick)
        paths = make_figure(name, args.out, quick=args.quick)
        line = ", ".join(map(str, paths))
        if name in DOC_FIGURES:
            line += f", {compact_png(paths[0], Path(args.docs) / paths[0].name)}"
        print(f"{name}: {line}")
    print(f"done in {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
