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

``--start-methods`` compares instead how the local pool starts its workers (``fork``,
``forkserver``, ``spawn``), each in a fresh interpreter that has imported the toolkit and
planned once: the time until 2 workers have answered a task that imports what a cell needs,
and the wall time and ``cells_s`` of a small ``resilience`` grid (12 runs of 30 steps) with
``--jobs 2 --start-method M``; medians of ``--repeat`` rounds, and whether Python warned
about forking a multi-threaded process.

Usage: ``python benchmarks/bench_study.py [--study NAME] [--repeat K] [--quick]
[--start-methods]``.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

GOAL = 1.8
METHODS = ("fork", "forkserver", "spawn")
SMALL_RESILIENCE = [
    "--quick",
    "--set",
    "scenario=paper-mixed,paper-sensing-1",
    "--set",
    "formulation=paper-baseline,risk-neutral",
    "--set",
    "source_seed=0,1,2",
    "--set",
    "eps=0.1",
]
# A parent like the command line's (the toolkit imported, one plan made), then a pool.
_READY = """
import sys, time
import scp_dzone as sd
import scp_dzone.studies.registry
from concurrent.futures import ProcessPoolExecutor
from scp_dzone.studies import backends as b
sd.simulate(sd.load_scenario("paper-mixed"), steps=1, seed=0)
sys.path.insert(0, sys.argv[2])
import bench_study
t0 = time.perf_counter()
ctx = b._context(sys.argv[1])
with b._single_thread_env(), ProcessPoolExecutor(2, mp_context=ctx) as pool:
    pids = {f.result() for f in [pool.submit(bench_study.probe) for _ in range(2)]}
print(time.perf_counter() - t0)
"""


def probe() -> int:
    """A worker's first task: the imports a cell needs (free where they are preloaded)."""
    import cvxpy  # noqa: F401
    import pandas  # noqa: F401

    import scp_dzone.formulations
    import scp_dzone.studies.registry  # noqa: F401

    return os.getpid()


def start_methods(repeat: int) -> int:
    """The ``--start-methods`` table (module docstring)."""
    here = str(Path(__file__).resolve().parent)
    ready: dict[str, list[float]] = {m: [] for m in METHODS}
    wall: dict[str, list[float]] = {m: [] for m in METHODS}
    cells: dict[str, list[float]] = {m: [] for m in METHODS}
    warned: dict[str, bool] = dict.fromkeys(METHODS, False)
    py = [sys.executable, "-W", "always::DeprecationWarning"]
    tmp = Path(tempfile.mkdtemp(prefix="bench-start-"))
    try:
        for _ in range(repeat):
            for m in METHODS:
                r = subprocess.run([*py, "-c", _READY, m, here], capture_output=True, text=True)
                r.check_returncode()
                ready[m].append(float(r.stdout.split()[-1]))
                cmd = [*py, "-m", "scp_dzone.cli", "study", "run", "resilience", *SMALL_RESILIENCE]
                cmd += ["--jobs", "2", "--start-method", m, "--fresh", "--out", str(tmp / m)]
                t0 = time.perf_counter()
                run = subprocess.run(cmd, capture_output=True, text=True)
                wall[m].append(time.perf_counter() - t0)
                run.check_returncode()
                cells[m].append(
                    tomllib.loads((tmp / m / "study.toml").read_text())["last_run"]["cells_s"]
                )
                warned[m] |= "fork()" in r.stderr + run.stderr
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"Python {sys.version.split()[0]}, medians of {repeat}")
    print("| start method | 2 workers ready (s) | study wall (s) | cells_s (s) | fork warning |")
    print("|---|---|---|---|---|")
    for m in METHODS:
        med = [statistics.median(v[m]) for v in (ready, wall, cells)]
        print(
            f"| {m} | {med[0]:.2f} | {med[1]:.2f} | {med[2]:.2f} | {'yes' if warned[m] else 'no'} |"
        )
    return 0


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
    ap.add_argument("--start-methods", action="store_true", help="compare the start methods")
    args = ap.parse_args(argv)
    if args.start_methods:
        return start_methods(args.repeat)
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
