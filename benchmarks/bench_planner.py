"""Planner timing: paper-baseline (SCP, cvxpy + Clarabel) against reference-nlp (CasADi +
IPOPT), in the same run, on the same states, both from u = 0.

First the near-zone table with its goals (states where the danger constraints
bind, :mod:`near_zone`): time ratio to IPOPT, objective gap to IPOPT's best of 8 starts,
convex solves per plan (a confirming solve included), 12×12 against the peer and against
3×3, multi-step H = 5 against one-step at 6×6, and the median solves per closed-loop step
on every built-in scenario. Its planners are timed in interleaved rounds (every state of
every planner once per round, best of ``--repeat`` rounds per state,
:func:`near_zone.time_interleaved`), so that load on a shared machine falls on both sides
of every ratio.

Then the random states (the robots mostly away from the zones): for each size (M, N)
with 2 sensing zones and 1 comm zone, a fixed set of random states is planned by both;
printed are the median milliseconds per plan call, their ratio
(baseline / reference; < 1 means SCP is faster), the median number of convex solves or IPOPT
iterations, and the objective gap (baseline − reference) / reference, median and worst.

    python benchmarks/bench_planner.py [--states 10] [--repeat 3] [--sizes 2x2,3x3]
        [--near-states 24] [--near 1|0]

A second table times every registered formulation variant (information surrogate,
multi-step H = 1, 3, 5, exact-integral, the baselines risk-neutral and deterministic,
reference-nlp) at ``--table-sizes``, with the median relative objective difference to
paper-baseline on the same states. Notes on past measurements: ``benchmarks/NOTES.md``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

# One BLAS thread unless the caller says otherwise (read when numpy loads): the matrices
# here are at most a few hundred wide, and on a shared 2-core machine OpenBLAS's threads
# make a 60×60 eigh 5–100× slower (benchmarks/NOTES.md). Both planners run under it.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

import scp_dzone as sd

# The instance generators are the tests' (one source); the tests never import this script.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.near_zone import (
    best_ipopt_objective,
    closed_loop_medians,
    near_zone_cases,
    time_interleaved,
)
from scp_dzone.testing.instances import bench_scenario as make_scenario
from scp_dzone.testing.instances import feasible_states

SIZES = [(2, 2), (3, 3), (4, 2), (6, 6), (10, 10)]
#: The formulation table: (label, formulation, settings).
VARIANTS = [
    ("paper-baseline", "paper-baseline", {}),
    ("paper-baseline first-order", "paper-baseline", {"curvature": "none"}),
    ("paper-baseline information", "paper-baseline", {"surrogate": "information"}),
    ("multi-step H=1", "multi-step", {"horizon": 1}),
    ("multi-step H=3", "multi-step", {"horizon": 3}),
    ("multi-step H=5", "multi-step", {"horizon": 5}),
    ("multi-step H=3 information", "multi-step", {"horizon": 3, "surrogate": "information"}),
    ("exact-integral", "exact-integral", {}),
    ("risk-neutral", "risk-neutral", {}),
    ("deterministic", "deterministic", {}),
    ("reference-nlp", "reference-nlp", {}),
]


def time_planner(planner: sd.Planner, states, repeat: int):
    ms, its, objs, ok = [], [], [], []
    for x, z, P in states:
        best = np.inf
        for _ in range(repeat):
            planner.reset()
            t0 = time.perf_counter()
            step = planner.plan(x, z, P, warm_start=False)
            best = min(best, 1e3 * (time.perf_counter() - t0))
        ms.append(best)
        its.append(step.iterations)
        objs.append(step.objective)
        ok.append(step.status)
    return ms, its, np.array(objs), ok


def formulation_table(sizes, n_states: int, repeat: int) -> None:
    """Median ms per plan, iterations and objective (the paper's one-step objective at the
    executed control) of every registered variant, on the same states."""
    names = set(sd.formulation_names())
    print(
        f"\n{'size':>6} {'formulation':30s} {'ms':>8} {'iter':>5} {'objective':>11} "
        f"{'vs baseline':>11}"
    )
    for M, N in sizes:
        sc = make_scenario(M, N)
        states = feasible_states(sc, n_states)
        base_obj = None
        for label, name, settings in VARIANTS:
            if name not in names:
                continue
            try:
                planner = sd.Planner(sc, formulation=name, **settings)
                planner.plan(*states[0])
            except (sd.MissingExtraError, sd.SettingsError) as exc:
                print(f"{M:>3}x{N:<2} {label:30s} skipped: {exc}")
                continue
            ms, its, obj, _ = time_planner(planner, states, repeat)
            if base_obj is None:
                base_obj = obj
            rel = np.median((obj - base_obj) / np.abs(base_obj))
            print(
                f"{M:>3}x{N:<2} {label:30s} {statistics.median(ms):8.2f} "
                f"{statistics.median(its):5.0f} {np.median(obj):11.6f} {rel:11.1e}",
                flush=True,
            )


def _row(measure: str, value: str, goal: str, met: bool) -> None:
    print(f"| {measure} | {value} | {goal} | {'met' if met else 'MISS'} |", flush=True)


def near_zone_table(n_states: int, repeat: int, have_ref: bool) -> None:
    """The near-zone table (module docstring); ratios are medians of per-state ratios."""
    print("\n## Near-zone states (2 sensing + 1 comm zone, anisotropic; from u = 0)\n")
    print("| measure | now | goal | |\n|---|---|---|---|")
    small = near_zone_cases(3, 3, n_states)
    big = near_zone_cases(12, 12, 3)
    # 12 states at least: with 4 the median ratio moved 7.6-12.3x between runs
    mid = near_zone_cases(6, 6, max(12, n_states // 2))
    groups = {
        "scp": (small, "paper-baseline", {}),
        "scp12": (big, "paper-baseline", {}),
        "one": (mid, "paper-baseline", {}),
        "h5": (mid, "multi-step", {"horizon": 5}),
    }
    if have_ref:
        groups |= {"ref": (small, "reference-nlp", {}), "ref12": (big, "reference-nlp", {})}
    t = time_interleaved(groups, repeat)
    scp = t["scp"]
    its = scp.iterations
    _row(
        "3x3 SCP solves per plan (median / mean / max, incl. confirmation)",
        f"{np.median(its):.0f} / {its.mean():.1f} / {its.max()}",
        "median <= 3",
        np.median(its) <= 3,
    )
    print(f"|  control components on the box | {100 * scp.on_box:.0f} % | about 60 % | |")
    if have_ref:
        ref = t["ref"]
        ratio = float(np.median(scp.ms / ref.ms))
        _row(
            "3x3 median time per plan, planner / IPOPT",
            f"{ratio:.2f}x ({scp.median_ms:.1f} ms against {ref.median_ms:.1f} ms)",
            "<= 0.5x",
            ratio <= 0.5,
        )
        best = best_ipopt_objective(small)
        gap = (scp.objective - best) / np.abs(best)
        share = float(np.mean(gap <= 1e-3))
        _row(
            "3x3 plans within 0.1 % of IPOPT's best of 8 (worst gap)",
            f"{100 * share:.0f} % (worst {100 * gap.max():.2f} %; IPOPT from 0 reached the "
            f"best in {np.sum(ref.objective <= best * (1 + 1e-6) + 1e-12)}/{len(small)})",
            ">= 98 %, none worse than 0.5 %",
            share >= 0.98 and gap.max() <= 5e-3,
        )
    scp12 = t["scp12"]
    growth = scp12.median_ms / scp.median_ms
    _row(
        "12x12 plan time / 3x3 plan time",
        f"{growth:.1f}x ({scp12.median_ms:.1f} ms; solves {scp12.iterations.tolist()})",
        "<= 4x",
        growth <= 4,
    )
    if have_ref:
        ref12 = t["ref12"]
        best12 = best_ipopt_objective(big)
        gap12 = (scp12.objective - best12) / np.abs(best12)
        r12 = float(np.median(scp12.ms / ref12.ms))
        _row(
            "12x12 planner / reference-nlp (worst gap to its best of 8)",
            f"{r12:.2f}x ({ref12.median_ms:.1f} ms; worst {100 * gap12.max():.3f} %)",
            "<= 0.25x, no optimum worse by > 0.1 %",
            r12 <= 0.25 and gap12.max() <= 1e-3,
        )
    one, h5 = t["one"], t["h5"]
    r5 = float(np.median(h5.ms / one.ms))
    _row(
        "multi-step H=5 / one-step, 6x6",
        f"{r5:.1f}x ({h5.median_ms:.0f} ms against {one.median_ms:.1f} ms; "
        f"solves {np.median(h5.iterations):.0f} against {np.median(one.iterations):.0f})",
        "<= 5x",
        r5 <= 5,
    )
    medians = closed_loop_medians()
    loop = {k: v[0] for k, v in medians.items()}
    worst = max(loop.values())
    _row(
        "closed loop: median SCP solves per step, built-ins",
        ", ".join(f"{k} {v:g}" for k, v in loop.items()),
        "<= 4 on every one",
        worst <= 4,
    )
    # Not a goal of the table: where a horizon is used, its plans start from the shifted
    # previous plan, which the cold states above cannot show.
    h5_loop = closed_loop_medians("multi-step", horizon=5)
    per = np.array([h5_loop[k][1] / medians[k][1] for k in medians])
    print(
        f"|  closed loop, multi-step H=5 / one-step, median ms per step on the built-ins "
        f"(3 robots; shifted-plan warm start) | {np.median(per):.1f}x "
        f"(range {per.min():.1f}-{per.max():.1f}x) | information | |",
        flush=True,
    )


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--states", type=int, default=10)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--sizes", default=",".join(f"{m}x{n}" for m, n in SIZES))
    ap.add_argument("--formulation", default="paper-baseline")
    ap.add_argument("--near-states", type=int, default=24, help="3x3 near-zone states")
    ap.add_argument("--near", type=int, default=1, help="print the near-zone table (1/0)")
    ap.add_argument(
        "--table-sizes", default="3x3,6x6", help="sizes of the all-formulations table ('' to skip)"
    )
    args = ap.parse_args(argv)
    sizes = [tuple(int(v) for v in s.split("x")) for s in args.sizes.split(",") if s]
    try:
        sd.Planner(make_scenario(2, 2), formulation="reference-nlp").model  # noqa: B018
        have_ref = True
    except sd.MissingExtraError as exc:
        print(f"reference-nlp unavailable ({exc}); timing {args.formulation} alone")
        have_ref = False
    if args.near:
        near_zone_table(args.near_states, args.repeat, have_ref)
        print("\n## Random states\n")
    header = (
        f"{'size':>6} {'scp ms':>8} {'ipopt ms':>9} {'ratio':>6} {'scp it':>7} "
        f"{'ipopt it':>9} {'gap med':>9} {'gap max':>9} {'status':>s}"
    )
    print(header)
    for M, N in sizes:
        sc = make_scenario(M, N)
        states = feasible_states(sc, args.states)
        base = sd.Planner(sc, formulation=args.formulation)
        base.plan(*states[0])  # build the model and warm the solver outside the timing
        b_ms, b_it, b_obj, b_st = time_planner(base, states, args.repeat)
        line = f"{M:>3}x{N:<2} {statistics.median(b_ms):8.2f}"
        if have_ref:
            ref = sd.Planner(sc, formulation="reference-nlp")
            ref.plan(*states[0])
            r_ms, r_it, r_obj, r_st = time_planner(ref, states, args.repeat)
            gap = (b_obj - r_obj) / np.abs(r_obj)
            ratio = statistics.median(np.array(b_ms) / np.array(r_ms))
            line += (
                f" {statistics.median(r_ms):9.2f} {ratio:6.2f} {statistics.median(b_it):7.0f}"
                f" {statistics.median(r_it):9.0f} {np.median(gap):9.1e} {gap.max():9.1e}"
            )
            bad = [s for s in b_st + r_st if s not in ("optimal", "max_iterations", "radius_min")]
            line += f" {'ok' if not bad else ','.join(sorted(set(bad)))}"
        else:
            line += f" {'-':>9} {'-':>6} {statistics.median(b_it):7.0f}"
        print(line, flush=True)
    if args.table_sizes:
        table = [tuple(int(v) for v in s.split("x")) for s in args.table_sizes.split(",")]
        formulation_table(table, args.states, args.repeat)


if __name__ == "__main__":
    main()
