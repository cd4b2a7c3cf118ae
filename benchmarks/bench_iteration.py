"""Python time per SCP iteration against Clarabel's own solve time.

On the near-zone states (:mod:`near_zone`: 3×3 and 12×12, ``paper-baseline``; 6×6 with
``multi-step`` H = 5 against one-step) every plan is timed from u = 0, and every Clarabel
solve's own ``solve_time`` (from its solution object) is summed over the plan. Printed per
size: convex solves per plan, Clarabel milliseconds per solve, the rest of the plan's wall
time per solve (evaluation, linearisation, the fast re-solve's data, the engine), and their
ratio Python / Clarabel (the goal is ≤ 1), as medians over the states (best round per state).

``--baseline REF`` times a git revision (e.g. ``main``) checked out in a temporary worktree
in the same run, in alternating subprocess rounds, so load falls on both sides::

    python benchmarks/bench_iteration.py [--states 12] [--repeat 3] [--rounds 2]
        [--baseline main] [--no-horizon]

Notes on past measurements: ``benchmarks/NOTES.md``.
"""

from __future__ import annotations

import argparse
import importlib.machinery
import importlib.util
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

HERE = Path(__file__).resolve().parents[1]
#: Package name -> folder of the repository (pyproject's package-dir).
_FOLDERS = {
    "scp_dzone": "scp_dzone",
    "scp_dzone.formulations": "formulations",
    "scp_dzone.studies": "studies",
    "scp_dzone.paper_figures": "paper_figures",
}


class _TreeFinder:
    """Import the toolkit from another checkout (``--baseline``) whatever is installed."""

    def __init__(self, root: Path):
        self.root = root

    def find_spec(self, name, path=None, target=None):
        if name not in _FOLDERS:
            return None
        folder = self.root / _FOLDERS[name]
        return importlib.util.spec_from_file_location(
            name, folder / "__init__.py", submodule_search_locations=[str(folder)]
        )


def _use_tree(root: Path) -> None:
    sys.meta_path.insert(0, _TreeFinder(root))


class _Timed:
    """A Clarabel solver whose ``solve`` adds the solution's own ``solve_time`` (wall) and
    the thread's CPU time of the call to totals; ``setup`` sums the wall time of building
    the solvers (Clarabel's setup: equilibration, the KKT system's symbolic factorisation)."""

    total = 0.0
    cpu = 0.0
    setup = 0.0

    def __init__(self, solver):
        self._solver = solver

    def solve(self):
        t0 = time.thread_time()
        sol = self._solver.solve()
        _Timed.cpu += time.thread_time() - t0
        _Timed.total += float(sol.solve_time)
        return sol

    def __getattr__(self, name):
        return getattr(self._solver, name)


def _instrument_clarabel() -> None:
    import clarabel

    original = clarabel.DefaultSolver

    def build(*args, **kw):
        t0 = time.perf_counter()
        solver = original(*args, **kw)
        _Timed.setup += time.perf_counter() - t0
        return _Timed(solver)

    clarabel.DefaultSolver = build


def _groups(states: int, horizon: bool):
    from benchmarks.near_zone import near_zone_cases

    groups = {
        "3x3": (near_zone_cases(3, 3, states), "paper-baseline", {}),
        "12x12": (near_zone_cases(12, 12, 3), "paper-baseline", {}),
    }
    if horizon:
        six = near_zone_cases(6, 6, 4)
        groups["6x6 H=1"] = (six, "paper-baseline", {})
        groups["6x6 H=5"] = (six, "multi-step", {"horizon": 5})
    return groups


def measure(states: int, repeat: int, horizon: bool) -> dict:
    """Per group and state, the best round's wall ms, Clarabel ms, convex solves and the
    plan's objective."""
    import scp_dzone as sd

    _instrument_clarabel()
    groups = _groups(states, horizon)
    planners = {
        label: [sd.Planner(c.scenario, formulation=f, **s) for c in cases]
        for label, (cases, f, s) in groups.items()
    }
    for label, ps in planners.items():  # compile and warm outside the timing
        for p, c in zip(ps, groups[label][0], strict=True):
            p.plan(c.x, c.z_hat, c.P, warm_start=False)
    inf = float("inf")
    # Per state: the best round by wall time (wall ms, Clarabel's solve_time ms, solves,
    # objective, Clarabel's setup ms) and by CPU time (CPU ms, Clarabel's CPU ms).
    out = {label: [[inf, 0.0, 0, 0.0, 0.0, inf, 0.0] for _ in ps] for label, ps in planners.items()}
    for _ in range(repeat):  # interleaved rounds (near_zone.time_interleaved)
        for label, ps in planners.items():
            for k, (p, c) in enumerate(zip(ps, groups[label][0], strict=True)):
                p.reset()
                _Timed.total = _Timed.cpu = _Timed.setup = 0.0
                t0, c0 = time.perf_counter(), time.thread_time()
                step = p.plan(c.x, c.z_hat, c.P, warm_start=False)
                ms, cpu = 1e3 * (time.perf_counter() - t0), 1e3 * (time.thread_time() - c0)
                row = out[label][k]
                if ms < row[0]:
                    clarabel, setup = 1e3 * _Timed.total, 1e3 * _Timed.setup
                    row[:5] = [ms, clarabel, step.iterations, step.objective, setup]
                if cpu < row[5]:
                    row[5:] = [cpu, 1e3 * _Timed.cpu]
    return out


def _child(tree: str, states: int, repeat: int, horizon: bool) -> dict:
    cmd = [sys.executable, __file__, "--child", tree, "--states", str(states)]
    cmd += ["--repeat", str(repeat)] + ([] if horizon else ["--no-horizon"])
    env = dict(os.environ, OPENBLAS_NUM_THREADS=os.environ["OPENBLAS_NUM_THREADS"])
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, check=True)
    return json.loads(res.stdout.splitlines()[-1])


def _merge(a: dict | None, b: dict) -> dict:
    if a is None:
        return b

    def best(x, y):
        return (x[:5] if x[0] <= y[0] else y[:5]) + (x[5:] if x[5] <= y[5] else y[5:])

    return {label: [best(x, y) for x, y in zip(a[label], b[label], strict=True)] for label in a}


def summary(rows: list) -> dict:
    """Medians over the states: ms per plan, solves, per solve Clarabel's solve_time, its
    setup and the rest (Python), the ratio Python / Clarabel's solve_time (wall), and the
    ratio of everything outside Clarabel's solve call to it in CPU time."""
    per = [
        ((r[0] - r[1] - r[4]) / r[2], r[1] / r[2], r[4] / r[2], (r[5] - r[6]) / r[6])
        for r in rows
        if r[2] and r[6] > 0
    ]
    return {
        "plan_ms": statistics.median(r[0] for r in rows),
        "cpu_ms": statistics.median(r[5] for r in rows),
        "solves": statistics.median(r[2] for r in rows),
        "clarabel_ms": statistics.median(x[1] for x in per),
        "setup_ms": statistics.median(x[2] for x in per),
        "python_ms": statistics.median(x[0] for x in per),
        "ratio": statistics.median(x[0] / x[1] for x in per),
        "cpu_ratio": statistics.median(x[3] for x in per),
    }


def report(results: dict[str, dict]) -> None:
    first = next(iter(results.values()))
    head = f"{'tree':<10} {'size':<8} {'plan ms':>8} {'cpu ms':>7} {'solves':>6}"
    print(head + f" {'clarabel':>9} {'setup':>6} {'python':>7} {'py/clar':>8} {'cpu':>6}")
    for tree, res in results.items():
        sums = {label: summary(rows) for label, rows in res.items()}
        for label, s in sums.items():
            print(
                f"{tree:<10} {label:<8} {s['plan_ms']:8.2f} {s['cpu_ms']:7.2f} {s['solves']:6.1f}"
                f" {s['clarabel_ms']:9.3f} {s['setup_ms']:6.3f} {s['python_ms']:7.3f}"
                f" {s['ratio']:8.2f} {s['cpu_ratio']:6.2f}"
            )
        gap = max(
            abs(a[3] - b[3]) / max(1.0, abs(b[3]))
            for label in res
            for a, b in zip(res[label], first[label], strict=True)
        )
        print(f"{tree:<10} largest objective difference to the first tree {gap:.1e} (relative)")
        for key, unit in (("plan_ms", "wall"), ("cpu_ms", "CPU")):
            big = sums["12x12"][key] / sums["3x3"][key]
            extra = f"{tree:<10} {unit}: 12x12 / 3x3 plan time {big:.2f}×"
            if "6x6 H=5" in sums:
                col = 0 if key == "plan_ms" else 5
                ratio = statistics.median(
                    a[col] / b[col] for a, b in zip(res["6x6 H=5"], res["6x6 H=1"], strict=True)
                )
                extra += f", 6x6 H=5 / one-step {ratio:.2f}× (median per state)"
            print(extra)
    print(
        "per solve (medians over the states, best round of each): Clarabel's own solve_time,"
        " its setup (building the solver), the rest of the plan's wall time (python) and"
        " python / solve_time; cpu: (plan − Clarabel's solve calls) / those calls in the"
        " thread's CPU time (setup counted outside)"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--states", type=int, default=12, help="3x3 near-zone states")
    ap.add_argument("--repeat", type=int, default=3, help="rounds per process (best per state)")
    ap.add_argument("--rounds", type=int, default=2, help="alternating processes per tree")
    ap.add_argument("--baseline", help="a git revision to time beside this checkout")
    ap.add_argument("--no-horizon", dest="horizon", action="store_false")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        _use_tree(Path(args.child))
        sys.path.insert(0, str(HERE))
        print(json.dumps(measure(args.states, args.repeat, args.horizon)))
        return
    trees = {"this": str(HERE)}
    with tempfile.TemporaryDirectory() as tmp:
        if args.baseline:
            base = Path(tmp) / "baseline"
            subprocess.run(
                ["git", "-C", str(HERE), "worktree", "add", "--detach", str(base), args.baseline],
                check=True,
                capture_output=True,
            )
            trees = {args.baseline: str(base), **trees}
        try:
            merged: dict[str, dict | None] = dict.fromkeys(trees)
            for _ in range(args.rounds):
                for label, tree in trees.items():
                    merged[label] = _merge(
                        merged[label], _child(tree, args.states, args.repeat, args.horizon)
                    )
        finally:
            if args.baseline:
                subprocess.run(
                    ["git", "-C", str(HERE), "worktree", "remove", "--force", str(base)],
                    check=False,
                    capture_output=True,
                )
        report(merged)


if __name__ == "__main__":
    main()
