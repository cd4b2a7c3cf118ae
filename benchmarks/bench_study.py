"""Speed-up of a study from 1 to 2 workers: the local pool and a local Dask cluster.

Runs ``scp-dzone study run paper-sensing`` (its full grid: 3 settings × 10 seeds × 60
steps, 30 closed-loop cells) as a subprocess with ``--jobs 1``, ``--jobs 2``,
``--dask-workers 1`` and ``--dask-workers 2``, each ``--fresh`` into a temporary folder,
and prints for each the wall time of the whole command and the ``cells_s`` the runner
records in ``study.toml`` (``[last_run]``: from the first cell handed to the backend to
the last shard written, the part that more workers shorten). The speed-ups are ratios of
runs made in this one invocation, repeated ``--repeat`` times (best of).

The command's own start (interpreter, imports: about 1.3 s) and a Dask cluster's start
(about 1.4 s) do not shrink with more workers, so the wall-time speed-up of a 15 s study
stays below the cells' (Amdahl); both are printed.

Usage: ``python benchmarks/bench_study.py [--study NAME] [--repeat K] [--quick]``.
"""

from __future__ import annotations

import argparse
import importlib.util
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

GOAL = 1.8


def run_once(study: str, flag: list[str], out: Path, quick: bool) -> tuple[float, float]:
    """(wall seconds of the command, cells_s from study.toml)."""
    cli = [sys.executable, "-m", "scp_dzone.cli"]
    grid = ["--quick"] if quick else []
    cmd = [*cli, "study", "run", study, *flag, "--fresh", "--out", str(out), *grid]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    doc = tomllib.loads((out / "study.toml").read_text())
    return wall, float(doc["last_run"]["cells_s"])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--study", default="paper-sensing")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="the study's quick grid")
    args = ap.parse_args(argv)
    backends = {"pool": ["--jobs"]}
    if importlib.util.find_spec("distributed") is not None:
        backends["dask"] = ["--dask-workers"]
    else:
        print("(dask not installed: the local pool only; pip install '.[dask]')")
    best: dict[tuple[str, int], tuple[float, float]] = {}
    tmp = Path(tempfile.mkdtemp(prefix="bench-study-"))
    try:
        for _ in range(args.repeat):  # alternate the configurations within each repeat
            for name, flag in backends.items():
                for workers in (1, 2):
                    w, c = run_once(args.study, [*flag, str(workers)], tmp / name, args.quick)
                    old = best.get((name, workers), (float("inf"), float("inf")))
                    best[(name, workers)] = (min(old[0], w), min(old[1], c))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    grid = "quick" if args.quick else "full"
    print(f"study {args.study} ({grid} grid), best of {args.repeat}; goal: cells >= {GOAL}x")
    print(
        "| backend | wall 1 worker (s) | wall 2 (s) | wall speed-up | cells 1 (s) | "
        "cells 2 (s) | cells speed-up | goal met |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for name in backends:
        (w1, c1), (w2, c2) = best[(name, 1)], best[(name, 2)]
        met = "yes" if c1 / c2 >= GOAL else "no"
        print(
            f"| {name} | {w1:.1f} | {w2:.1f} | {w1 / w2:.2f}x | {c1:.1f} | {c2:.1f} | "
            f"{c1 / c2:.2f}x | {met} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
