"""The ``scp-dzone figures`` and ``scp-dzone animate`` subcommands.

Registered with the core's command line through the entry-point group
``scp_dzone.commands`` (the core never imports this layer). Every argument is checked
before any figure is drawn; a bad one is one line and exit code 2.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from scp_dzone.cli import add_plugin_option, int_option
from scp_dzone.errors import SettingsError, UnknownNameError
from scp_dzone.reporting.runs import RUN_FILE

from . import FIGURES, RUN_FIGURES, STUDY_FIGURES, figure_module, make_figure, sources

__all__ = ["add_animate_parser", "add_figures_parser", "cmd_animate", "cmd_figures"]

DEFAULT_OUT = Path("out") / "figures"
#: The scenarios each run figure reads.
_RUNS = {
    "sensing-trajectories": sources.SENSING_SETTINGS,
    "comm-trajectories": sources.COMM_SETTINGS,
    "quantitative": (*sources.SENSING_SETTINGS, *sources.COMM_SETTINGS),
    "mixed": (sources.MIXED,),
}


def _selected(only: list[str]) -> list[str]:
    names = [n.strip() for item in only for n in item.split(",") if n.strip()]
    for n in names:
        if n not in FIGURES:
            raise UnknownNameError("figure", n, list(FIGURES))
    return list(dict.fromkeys(names)) or list(FIGURES)


def _plan(names: list[str], results: Path | None, quick: bool):
    """(name, source, note) per figure to draw; raises on bad input. A study figure reads
    ``--results``, else the default study folder, where a missing study's quick run is made
    first."""
    todo = []
    for name in names:
        if name in RUN_FIGURES:
            runs = _RUNS[name]
            have = results is not None and all((results / n / RUN_FILE).is_file() for n in runs)
            note = f"runs from {results}" if have else "simulated" + (" (quick)" * quick)
            todo.append((name, results if have else None, note))
        elif name in STUDY_FIGURES:
            if results is None:  # the default location: run the quick study if it is missing
                path = sources.ensure_study(name, quick=quick)
            else:
                path = sources.study_file(name, results, quick=quick)
            todo.append((name, path, f"study {path}"))
        else:
            todo.append((name, None, "static"))
    return todo


def cmd_figures(args: argparse.Namespace) -> int:
    """Draw the selected figures (all by default) into ``--out``."""
    names = _selected(args.only)
    results = Path(args.results) if args.results else None
    if results is not None and not results.is_dir():
        raise SettingsError("--results", str(results), "must be an existing folder")
    out = Path(args.out) if args.out else DEFAULT_OUT
    if out.exists() and not out.is_dir():
        raise SettingsError("--out", str(out), "must be a folder (it is an existing file)")
    todo = _plan(names, results, args.quick)
    for name, _, _ in todo:
        figure_module(name)  # import errors surface before drawing starts
    for name, source, note in todo:
        paths = make_figure(name, out, results=source, quick=args.quick)
        print(f"{name} ({note}): " + ", ".join(str(p) for p in paths))
    return 0


def cmd_animate(args: argparse.Namespace) -> int:
    """Write the animation of one run folder."""
    from .animate import animate, check_output

    check_output(args.run_dir, args.out)
    path = animate(args.run_dir, args.out, fps=args.fps)
    print(f"animation: {path}")
    return 0


def add_figures_parser(sub) -> None:
    """Add ``figures`` to the ``scp-dzone`` subcommands (entry point ``scp_dzone.commands``)."""
    s = sub.add_parser("figures", help="draw the paper's figures (PNG and PDF)")
    s.add_argument(
        "--only",
        action="append",
        default=[],
        metavar="NAME",
        help=f"figure(s) to draw, repeatable or comma-separated: {', '.join(FIGURES)}",
    )
    s.add_argument(
        "--results",
        default=None,
        metavar="DIR",
        help="folder of run folders (DIR/SCENARIO) and study results "
        f"(DIR/STUDY/results.parquet; default {sources.DEFAULT_STUDIES})",
    )
    s.add_argument("--out", default=None, metavar="DIR", help=f"default {DEFAULT_OUT}")
    s.add_argument(
        "--quick",
        action="store_true",
        help=f"simulated runs take {sources.QUICK_STEPS} steps; prefer quick studies",
    )
    add_plugin_option(s)
    s.set_defaults(func=cmd_figures)


def add_animate_parser(sub) -> None:
    """Add ``animate`` to the ``scp-dzone`` subcommands (entry point ``scp_dzone.commands``)."""
    s = sub.add_parser("animate", help="animate a run folder (GIF, or MP4 with ffmpeg)")
    s.add_argument("run_dir", help="a folder written by `scp-dzone run`")
    s.add_argument(
        "--out",
        default=None,
        metavar="FILE",
        help="a .gif or .mp4 (default RUN_DIR/animation.mp4 with ffmpeg, else .gif)",
    )
    s.add_argument(
        "--fps", type=int_option("--fps", 1), default=6, help="steps per second (default 6)"
    )
    s.set_defaults(func=cmd_animate)
