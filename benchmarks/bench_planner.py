"""Planner timing: paper-baseline (SCP, cvxpy + Clarabel) against reference-nlp (CasADi +
IPOPT), in the same run, on the same states, both from u = 0.

For each size (M, N) with 2 sensing zones and 1 comm zone, a fixed set of random states is
planned by both; printed are the median milliseconds per plan call, their ratio
(baseline / reference; < 1 means SCP is faster), the median number of convex solves or IPOPT
iterations, and the objective gap (baseline − reference) / reference, median and worst.

    python benchmarks/bench_planner.py [--states 10] [--repeat 3] [--sizes 2x2,3x3]

A second table times every registered formulation variant (information surrogate,
multi-step H = 1, 3, 5, exact-integral, the baselines risk-neutral and deterministic,
reference-nlp) at ``--table-sizes``, with the median relative objective difference to
paper-baseline on the same states. Notes on past measurements: ``benchmarks/NOTES.md``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

import scp_dzone as sd

# The instance generators are the tests' (one source); the tests never import this script.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tests.instances import bench_scenario as make_scenario
from tests.instances import feasible_states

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


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--states", type=int, default=10)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--sizes", default=",".join(f"{m}x{n}" for m, n in SIZES))
    ap.add_argument("--formulation", default="paper-baseline")
    ap.add_argument(
        "--table-sizes", default="3x3,6x6", help="sizes of the all-formulations table ('' to skip)"
    )
    args = ap.parse_args(argv)
    sizes = [tuple(int(v) for v in s.split("x")) for s in args.sizes.split(",")]
    try:
        sd.Planner(make_scenario(2, 2), formulation="reference-nlp").model  # noqa: B018
        have_ref = True
    except sd.MissingExtraError as exc:
        print(f"reference-nlp unavailable ({exc}); timing {args.formulation} alone")
        have_ref = False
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
