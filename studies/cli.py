"""``scp-dzone study``: list, run and tabulate studies.

Published to the core command line through the entry-point group ``scp_dzone.commands``
(pyproject): :func:`add_parser` adds the subcommand, so ``scp_dzone`` never imports this
layer. Bad names, grid keys or values and an unreachable scheduler raise the toolkit's
typed errors (one line, exit 2); a study with failed cells exits 1. A folder another run is
writing is refused (exit 2), or waited for with ``--wait``. ``--plugin MODULE``
imports a plugin here (the core's ``main`` does, before the command) and in every worker.
"""

from __future__ import annotations

import argparse
import multiprocessing
import sys

from scp_dzone.cli import add_plugin_option, int_option

__all__ = ["add_parser"]


def cmd_list(args: argparse.Namespace) -> int:
    from .registry import get_study, study_names

    for name in study_names():
        print(f"{name:14s} {get_study(name).description}")
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from .registry import get_study
    from .runner import Backend, run_study
    from .study import parse_grid_overrides
    from .tables import render

    study = get_study(args.name)
    overrides = parse_grid_overrides(args.set)
    backend = Backend(
        jobs=args.jobs,
        scheduler=args.scheduler,
        dask_workers=args.dask_workers,
        start_method=args.start_method,
    )
    run = run_study(
        study,
        out=args.out,
        quick=args.quick,
        overrides=overrides,
        seeds=args.seeds,
        backend=backend,
        fresh=args.fresh,
        wait=args.wait,
    )
    if run.moved_to is not None:
        print(f"earlier results moved to {run.moved_to}")
    print(render(run.tables, "md"))
    cells = run.results["cell"].nunique()
    print(
        f"{cells} cells ({run.computed} computed now, {cells - run.computed} reused), "
        f"{len(run.failed)} failed; results: {run.out}/"
    )
    t = run.timing
    print(
        f"cells {t['cells_s']:.1f} s on {t['workers']} worker(s), {t['backend']}; "
        f"setup {t['setup_s']:.1f} s, total {t['total_s']:.1f} s"
    )
    if run.failed:
        errors = run.results.drop_duplicates("cell").set_index("cell")["error"]
        for key in run.failed:
            print(f"scp-dzone: cell {key} failed: {errors[key]}", file=sys.stderr)
        return 1
    return 0


def cmd_table(args: argparse.Namespace) -> int:
    from .registry import get_study
    from .runner import default_out, load_results, study_lock, summary_tables
    from .tables import render, write_tables

    study = get_study(args.name)
    out = args.out if args.out is not None else default_out(study.name, args.quick)
    results = load_results(out)
    with study_lock(out):  # the tables of a folder being written would be overwritten
        tables = summary_tables(study, results)
        write_tables(out, tables)
    print(render(tables, args.format), end="")
    return 0


def add_parser(subparsers) -> None:
    """Add ``study`` with ``list``, ``run`` and ``table`` to the ``scp-dzone`` subparsers."""
    p = subparsers.add_parser("study", help="run experiments (grids of cells) and tabulate them")
    sub = p.add_subparsers(dest="study_command", required=True, parser_class=type(p))

    s = sub.add_parser("list", help="the studies, with one line each")
    s.set_defaults(func=cmd_list)

    s = sub.add_parser("run", help="run a study's missing cells and write its tables")
    s.add_argument("name", help="study name (see `scp-dzone study list`)")
    s.add_argument("--out", default=None, help="folder (default out/studies/NAME[-quick])")
    where = s.add_mutually_exclusive_group()
    where.add_argument(
        "--jobs",
        type=int_option("--jobs", 1),
        default=None,
        help="local worker processes (default: the number of cores)",
    )
    where.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="an existing Dask scheduler, e.g. tcp://host:8786",
    )
    where.add_argument(
        "--dask-workers",
        type=int_option("--dask-workers", 1),
        default=None,
        help="start a local Dask cluster with this many workers",
    )
    s.add_argument(
        "--start-method",
        choices=multiprocessing.get_all_start_methods(),
        default=None,
        help="how the local pool starts its workers (default: forkserver on Linux, else spawn)",
    )
    s.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=V1,V2",
        help="replace a grid axis' values, repeatable",
    )
    s.add_argument(
        "--seeds",
        type=int_option("--seeds", 1),
        default=None,
        help="seeds 0..K-1 instead of the default",
    )
    s.add_argument("--quick", action="store_true", help="the small grid (under a minute)")
    s.add_argument(
        "--fresh",
        action="store_true",
        help="move an existing folder aside (NAME.previous-TIME), recompute all",
    )
    s.add_argument(
        "--wait",
        action="store_true",
        help="if another run is writing the folder, wait for it (default: refuse, exit 2)",
    )
    add_plugin_option(s)
    s.set_defaults(func=cmd_run)

    s = sub.add_parser("table", help="re-render a study's tables from its results")
    s.add_argument("name", help="study name")
    s.add_argument("--out", default=None, help="folder (default out/studies/NAME[-quick])")
    s.add_argument("--quick", action="store_true", help="the quick run's default folder")
    s.add_argument("--format", choices=("md", "tex", "csv"), default="md")
    add_plugin_option(s)
    s.set_defaults(func=cmd_table)
