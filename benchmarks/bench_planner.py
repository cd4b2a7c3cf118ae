"""Planner timing: paper-baseline (SCP, cvxpy + Clarabel) against reference-nlp (CasADi +
IPOPT), in the same run, on the same states, both from u = 0.

First the near-zone table with its goals (states where the danger constraints
bind, :mod:`near_zone`): time ratio to IPOPT at matched accuracy (the headline:
``near_zone.MATCHED``, a user's IPOPT at the tolerance where its objective agrees with the
strict solution as closely as the planner's, the tolerance sweep printed) and to the strict
IPOPT, objective gap to IPOPT's best of 8 starts with and without ``second_start`` and the
second start's cost, convex solves per plan (a confirming solve included), 12×12 against
the peers and against 3×3, multi-step H = 5 against one-step at 6×6 from cold states, the
median solves per closed-loop step on every built-in scenario, multi-step H = 5 against
one-step per closed-loop step on the built-ins and on random 6×6 scenarios
(:func:`near_zone.random_loop_scenario`, 20 steps), and the steps of those labelled
``"elastic"``. Its planners are timed in interleaved rounds (every state of every planner
once per round, best of ``--repeat`` rounds per state, :func:`near_zone.time_interleaved`),
so that load on a shared machine falls on both sides of every ratio.

Then the random states (the robots mostly away from the zones): for each size (M, N)
with 2 sensing zones and 1 comm zone, a fixed set of random states is planned by both;
printed are the median milliseconds per plan call, their ratio
(baseline / reference; < 1 means SCP is faster), the median number of convex solves or IPOPT
iterations, and the objective gap (baseline − reference) / reference, median and worst.

    python benchmarks/bench_planner.py [--states 10] [--repeat 3] [--sizes 2x2,3x3]
        [--near-states 24] [--near 1|0]

A second table times every registered formulation variant (information surrogate, second
start, multi-step H = 1, 3, 5, exact-integral, the baselines risk-neutral and deterministic,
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
    MATCHED,
    MATCHED_LARGE,
    best_ipopt_objective,
    closed_loop_medians,
    loop_steps,
    near_zone_cases,
    random_loop_scenario,
    time_interleaved,
    tolerance_sweep,
)
from scp_dzone.testing.instances import bench_scenario as make_scenario
from scp_dzone.testing.instances import feasible_states

SIZES = [(2, 2), (3, 3), (4, 2), (6, 6), (10, 10)]
#: The formulation table: (label, formulation, settings).
VARIANTS = [
    ("paper-baseline", "paper-baseline", {}),
    ("paper-baseline first-order", "paper-baseline", {"curvature": "none"}),
    ("paper-baseline information", "paper-baseline", {"surrogate": "information"}),
    ("paper-baseline second start", "paper-baseline", {"second_start": True}),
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


def _gap_row(label: str, objective: np.ndarray, best: np.ndarray, goal: bool) -> np.ndarray:
    gap = (objective - best) / np.abs(best)
    share = float(np.mean(gap <= 1e-3))
    worse = int(np.sum(gap > 5e-3))
    _row(
        label,
        f"{100 * share:.0f} % / {worse} (worst {100 * gap.max():.2f} %)",
        ">= 98 % / 0" if goal else "information",
        share >= 0.98 and worse == 0,
    )
    return gap


def _rel(e: np.ndarray) -> str:
    a = np.abs(e)
    return f"median {np.median(a):.1e}, p90 {np.quantile(a, 0.9):.1e}, max {a.max():.1e}"


def near_zone_table(n_states: int, repeat: int, have_ref: bool, loop_seeds: int = 3) -> None:
    """The near-zone table (module docstring); ratios are medians of per-state ratios."""
    print("\n## Near-zone states (2 sensing + 1 comm zone, anisotropic; from u = 0)\n")
    print("| measure | now | goal | |\n|---|---|---|---|")
    small = near_zone_cases(3, 3, n_states)
    big = near_zone_cases(12, 12, 3)
    # 12 states at least: with 4 the median ratio moved 7.6-12.3x between runs
    mid = near_zone_cases(6, 6, max(12, n_states // 2))
    groups = {
        "scp": (small, "paper-baseline", {}),
        "scp2": (small, "paper-baseline", {"second_start": True}),
        "scp12": (big, "paper-baseline", {}),
        "one": (mid, "paper-baseline", {}),
        "h5": (mid, "multi-step", {"horizon": 5}),
    }
    if have_ref:
        groups |= {
            "ref": (small, "reference-nlp", {}),
            "match": (small, "reference-nlp", MATCHED),
            "ref12": (big, "reference-nlp", {}),
            "match12": (big, "reference-nlp", MATCHED_LARGE),
        }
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
        ref, match = t["ref"], t["match"]
        ratio_m = float(np.median(scp.ms / match.ms))
        ratio_s = float(np.median(scp.ms / ref.ms))
        _row(
            "**headline** 3x3 median time per plan, planner / IPOPT at matched accuracy "
            f"(reference-nlp {MATCHED})",
            f"{ratio_m:.2f}x ({scp.median_ms:.1f} ms against {match.median_ms:.1f} ms)",
            "<= 0.25x",
            ratio_m <= 0.25,
        )
        _row(
            "3x3 median time per plan, planner / strict IPOPT (tol 1e-10, no bound "
            "relaxation, epigraph)",
            f"{ratio_s:.2f}x ({ref.median_ms:.1f} ms)",
            "information",
            True,
        )
        strict = ref.objective
        e_scp = (scp.objective - strict) / np.abs(strict)
        e_match = (match.objective - strict) / np.abs(strict)
        print(
            f"|  relative objective error to the strict IPOPT: planner {_rel(e_scp)}; "
            f"matched IPOPT {_rel(e_match)} | | |"
        )
        sweep = tolerance_sweep(small, strict, **{k: v for k, v in MATCHED.items() if k != "tol"})
        print(
            "|  matched peer's tolerance, measured: its error to the strict IPOPT at tol "
            + "; ".join(
                f"{tol:g}: p90 {np.quantile(np.abs(e), 0.9):.1e}" for tol, e in sweep.items()
            )
            + f" (picked tol {MATCHED['tol']:g}: the loosest whose p90 is at most the planner's "
            f"{np.quantile(np.abs(e_scp), 0.9):.1e}) | | |",
            flush=True,
        )
        best = best_ipopt_objective(small)
        _gap_row(
            "3x3 plans within 0.1 % of IPOPT's best of 8 / worse than 0.5 %",
            scp.objective,
            best,
            True,
        )
        scp2 = t["scp2"]
        _gap_row(
            "3x3 the same with `second_start` (escape start where a danger row is active)",
            scp2.objective,
            best,
            True,
        )
        extra = scp2.iterations - its
        print(
            f"|  `second_start`: second runs on {np.sum(extra > 0)}/{len(small)} plans, "
            f"solves mean {its.mean():.2f} -> {scp2.iterations.mean():.2f}; time per plan "
            f"median {np.median(scp2.ms / scp.ms):.2f}x, "
            f"mean {scp2.ms.mean() / scp.ms.mean():.2f}x of one run | information | |",
            flush=True,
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
        ref12, match12 = t["ref12"], t["match12"]
        best12 = best_ipopt_objective(big)
        gap12 = (scp12.objective - best12) / np.abs(best12)
        r12 = float(np.median(scp12.ms / match12.ms))
        r12s = float(np.median(scp12.ms / ref12.ms))
        _row(
            f"12x12 planner / matched IPOPT ({MATCHED_LARGE}; strict; worst gap to its best of 8)",
            f"{r12:.2f}x ({match12.median_ms:.1f} ms; strict {r12s:.2f}x, "
            f"{ref12.median_ms:.1f} ms; worst {100 * gap12.max():.3f} %)",
            "<= 0.25x, no optimum worse by > 0.1 %",
            r12 <= 0.25 and gap12.max() <= 1e-3,
        )
    one, h5 = t["one"], t["h5"]
    r5 = float(np.median(h5.ms / one.ms))
    _row(
        "multi-step H=5 / one-step, 6x6 cold states",
        f"{r5:.1f}x ({h5.median_ms:.0f} ms against {one.median_ms:.1f} ms; "
        f"solves {np.median(h5.iterations):.0f} against {np.median(one.iterations):.0f})",
        "information",
        True,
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
    # Where a horizon is used, its plans start from the shifted previous plan, which the
    # cold states above cannot show.
    h5_loop = closed_loop_medians("multi-step", horizon=5)
    per = np.array([h5_loop[k][1] / medians[k][1] for k in medians])
    _row(
        "closed loop, multi-step H=5 / one-step, median ms per step: built-ins (3 robots)",
        f"{np.median(per):.1f}x (range {per.min():.1f}-{per.max():.1f}x)",
        "<= 4x",
        np.median(per) <= 4,
    )
    ratios, labels = [], []
    for seed in range(loop_seeds):
        sc = random_loop_scenario(6, 6, 20, seed=seed)
        one_steps, one_paper = loop_steps(sc)
        h5_steps, h5_paper = loop_steps(sc, "multi-step", horizon=5)
        ms_one = float(np.median(one_steps["solve_ms"].to_numpy()[1:]))
        ms_h5 = float(np.median(h5_steps["solve_ms"].to_numpy()[1:]))
        ratios.append(ms_h5 / ms_one)
        labels.append(
            f"seed {seed}: one-step {int(np.sum(one_steps['status'] == 'elastic'))} "
            f"(a(x) alone {int(one_paper.sum())}), H=5 "
            f"{int(np.sum(h5_steps['status'] == 'elastic'))} (a(x) alone {int(h5_paper.sum())})"
        )
    ratios = np.array(ratios)
    _row(
        "closed loop, multi-step H=5 / one-step, median ms per step: random 6x6, 20 steps "
        f"({loop_seeds} scenarios)",
        ", ".join(f"{r:.1f}x" for r in ratios),
        "<= 4x",
        bool(np.all(ratios <= 4)),
    )
    print(
        "|  steps labelled elastic from a feasible start, random 6x6, 20 steps (in "
        "parentheses: starts whose row reads violated under the paper's a(x) alone, the "
        f"label's old rule) | {'; '.join(labels)} | only where a row is violated beyond "
        "the tolerance | |",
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
