"""Studies ``solvers`` and ``scaling``: what a plan costs, and how it grows.

``solvers`` plans from random chance-feasible states of a scenario with ``paper-baseline``
under each convex solver (no fallback, so a failure shows), and with the peer
``reference-nlp`` (CasADi + IPOPT, extra ``reference``) on the same state: the relative
objective gap to the peer and ms per plan (after one untimed plan that builds the
models). OSQP only takes the squared-effort QP, i.e.
``effort = "squared"`` without comm zones; other combinations are not cells. QOCO is not
a dependency of the toolkit and is not in the grid.

``scaling`` builds scenarios of M robots, N targets and Z zones (:func:`scaling_scenario`)
and runs ``multi-step`` with horizon H ∈ {1, 3, 5} (H = 1 is the paper's problem) for a
few closed-loop steps: median and p95 ms per step, SCP iterations, and the exponent b of
the least-squares fit ``median_ms ∝ (M·N·H)^b`` per number of zones.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np
import pandas as pd

from scp_dzone import Planner, load_scenario, parse_scenario, risk

from .metrics import run_metrics, scenario_hash
from .study import Axes, Cell, Study, check_integers

__all__ = ["SCALING", "SOLVERS", "feasible_states", "scaling_scenario"]


def feasible_states(scenario, count: int, seed: int, spread: float = 0.6):
    """``count`` states (x, z_hat, P) near the start where every exact risk is ≤ ε.

    Robots are the start positions plus N(0, spread²) noise, redrawn until every robot's
    exact probability in every zone is at most its ε; estimates are the true targets plus
    N(0, 0.1²); P is the scenario's initial covariance.
    """
    rng = np.random.default_rng(seed)
    sc = scenario
    z = sc.target_positions(0)
    P = np.repeat(sc.estimator.initial_cov * np.eye(2)[None], sc.N, axis=0)
    out = []
    for _ in range(1000 * count):
        x = sc.robots.start + rng.normal(0.0, spread, (sc.M, 2))
        ok = all(
            np.all(risk.sensing_probability(x, zn.mean, zn.cov, zn.radius) <= zn.eps)
            for zn in sc.sensing_zones
        )
        ok = ok and all(
            np.all(
                risk.jamming_probability(x, zn.mean, zn.cov, zn.delta, sc.robots.comm_range)
                <= zn.eps
            )
            for zn in sc.comm_zones
        )
        if ok:
            out.append((x, z + rng.normal(0.0, 0.1, z.shape), P))
            if len(out) == count:
                return out
    raise RuntimeError(f"no {count} chance-feasible states near the start of {sc.name}")


# ------------------------------------------------------------------------------- solvers
def _solvers_axes(quick: bool) -> Axes:
    return {
        "scenario": ("paper-sensing-1", "paper-mixed"),
        "solver": ("CLARABEL", "SCS", "OSQP"),
        "effort": ("norm", "squared"),
        "states": (3,) if quick else (30,),
        "seed": (0,),
    }


def _solvers_expand(axes: Axes) -> list[Cell]:
    cells = []
    for name in axes["scenario"]:
        has_comm = bool(load_scenario(name).comm_zones)
        for solver, effort, n, seed in itertools.product(
            axes["solver"], axes["effort"], axes["states"], axes["seed"]
        ):
            if solver == "OSQP" and (effort != "squared" or has_comm):
                continue  # not a QP: OSQP cannot take it
            cells.append(
                {"scenario": name, "solver": solver, "effort": effort, "states": n, "seed": seed}
            )
    return cells


def _solvers_check(cell: Cell) -> None:
    check_integers(cell, {"states": 1, "seed": 0})


def run_solvers_cell(cell: Cell) -> pd.DataFrame:
    """One row per state: objective and ms of the solver, and of the IPOPT peer."""
    sc = load_scenario(cell["scenario"])
    plan = Planner(
        sc, "paper-baseline", solver=cell["solver"], fallback_solvers=(), effort=cell["effort"]
    )
    peer = Planner(sc, "reference-nlp", effort=cell["effort"])
    states = feasible_states(sc, cell["states"], cell["seed"])
    for p in (plan, peer):  # the first plan builds the model: keep it out of the timings
        p.plan(*states[0], warm_start=False)
    rows = []
    for k, (x, z_hat, P) in enumerate(states):
        a = plan.plan(x, z_hat, P, warm_start=False)
        b = peer.plan(x, z_hat, P, warm_start=False)
        rows.append(
            {
                "state": k,
                "objective": a.objective,
                "objective_ref": b.objective,
                "gap_rel": (a.objective - b.objective) / abs(b.objective),
                "solve_ms": a.solve_ms,
                "ref_ms": b.solve_ms,
                "iterations": a.iterations,
                "status": a.status,
                "ref_status": b.status,
                "solvers_used": ",".join(a.solvers),
            }
        )
    df = pd.DataFrame(rows)
    df["scenario_hash"] = scenario_hash(sc)
    return df


def reduce_solvers(frames: Sequence[pd.DataFrame]) -> dict[str, pd.DataFrame]:
    """Per scenario, effort and solver: objective gap to IPOPT and ms per plan."""
    df = pd.concat(frames, ignore_index=True)
    df["not_optimal"] = df["status"] != "optimal"
    t = (
        df.groupby(["scenario", "effort", "solver"], sort=True)
        .agg(
            states=("state", "size"),
            gap_median=("gap_rel", "median"),
            gap_max=("gap_rel", "max"),
            median_ms=("solve_ms", "median"),
            p95_ms=("solve_ms", lambda s: s.quantile(0.95)),
            ref_median_ms=("ref_ms", "median"),
            not_optimal=("not_optimal", "sum"),
        )
        .reset_index()
    )
    t["ms_over_ref"] = t["median_ms"] / t["ref_median_ms"]
    return {"solvers against reference-nlp": t}


# ------------------------------------------------------------------------------- scaling
def scaling_scenario(M: int, N: int, zones: int, steps: int):
    """A scenario of M robots, N targets and ``zones`` danger zones (every third a comm zone).

    Robots start in a block on the left (4 per row), the targets just above them moving
    right at 0.08 m/s; sensing zones (r = 1, Σ = 0.05 I, ε = 0.2) and comm zones
    (Σ = 0.01 I, δ = 0.6, ε = 0.3) alternate above and below the path ahead.
    """
    robots = [[-6.0 + 0.8 * (i % 4), -1.5 - 0.8 * (i // 4)] for i in range(M)]
    targets = [
        {
            "start": [-5.5 + 0.7 * (j % 4), 1.0 + 0.7 * (j // 4)],
            "motion": "constant-velocity",
            "velocity": [0.08, 0.0],
        }
        for j in range(N)
    ]
    sensing, comm = [], []
    for k in range(zones):
        mean = [-1.0 + 2.5 * k, 2.5 if k % 2 else -4.0]
        if k % 3 == 2:
            comm.append({"mean": mean, "cov": [[0.01, 0.0], [0.0, 0.01]], "delta": 0.6, "eps": 0.3})
        else:
            sensing.append(
                {"mean": mean, "cov": [[0.05, 0.0], [0.0, 0.05]], "radius": 1.0, "eps": 0.2}
            )
    d = {
        "name": f"scaling-M{M}-N{N}-Z{zones}",
        "dt": 0.75,
        "steps": steps,
        "robots": {"start": robots, "u_max": 0.3, "comm_range": 1.2},
        "targets": targets,
        "sensing_zones": sensing,
        "comm_zones": comm,
    }
    return parse_scenario(d)


def _scaling_axes(quick: bool) -> Axes:
    if quick:
        return {
            "M": (2, 4),
            "N": (2, 4),
            "zones": (1, 3),
            "H": (1, 3),
            "steps": (3,),
            "seed": (0,),
        }
    return {
        "M": (2, 4, 8, 12),
        "N": (2, 4, 8, 12),
        "zones": (1, 3, 6),
        "H": (1, 3, 5),
        "steps": (10,),
        "seed": (0,),
    }


def _scaling_check(cell: Cell) -> None:
    check_integers(cell, {"M": 1, "N": 1, "zones": 0, "H": 1, "steps": 1, "seed": 0})


def run_scaling_cell(cell: Cell) -> pd.DataFrame:
    """A short closed loop of ``multi-step`` with horizon H on a generated scenario."""
    from scp_dzone import simulate

    sc = scaling_scenario(cell["M"], cell["N"], cell["zones"], cell["steps"])
    run = simulate(sc, "multi-step", steps=cell["steps"], seed=cell["seed"], horizon=cell["H"])
    m = run_metrics(run, seed=cell["seed"])
    keep = ("median_ms", "p95_ms", "mean_iterations", "fallbacks", "statuses", "max_risk_ratio")
    row = {k: m[k] for k in keep}
    row["MNH"] = cell["M"] * cell["N"] * cell["H"]
    row["scenario_hash"] = scenario_hash(sc)
    return pd.DataFrame([row])


def growth_exponent(size: np.ndarray, ms: np.ndarray) -> float:
    """b of the least-squares fit log ms = a + b·log size (NaN with fewer than 2 sizes)."""
    size, ms = np.asarray(size, dtype=float), np.asarray(ms, dtype=float)
    if len(np.unique(size)) < 2:
        return float("nan")
    return float(np.polyfit(np.log(size), np.log(ms), 1)[0])


def reduce_scaling(frames: Sequence[pd.DataFrame]) -> dict[str, pd.DataFrame]:
    """ms per step by (M, N, zones, H), and the growth exponent in M·N·H per zone count."""
    df = pd.concat(frames, ignore_index=True)
    t = (
        df.groupby(["M", "N", "zones", "H"], sort=True)
        .agg(
            MNH=("MNH", "first"),
            median_ms=("median_ms", "median"),
            p95_ms=("p95_ms", "max"),
            iterations=("mean_iterations", "mean"),
            fallbacks=("fallbacks", "sum"),
        )
        .reset_index()
    )
    fit = [
        {"zones": z, "cells": len(g), "exponent": growth_exponent(g["MNH"], g["median_ms"])}
        for z, g in t.groupby("zones")
    ]
    fit.append(
        {"zones": "all", "cells": len(t), "exponent": growth_exponent(t["MNH"], t["median_ms"])}
    )
    return {"ms per step": t, "growth in M*N*H": pd.DataFrame(fit)}


SOLVERS = Study(
    name="solvers",
    description="Clarabel, SCS, OSQP on the baseline: objective gap to IPOPT, ms per plan",
    axes=_solvers_axes,
    run_cell=run_solvers_cell,
    reduce=reduce_solvers,
    expand=_solvers_expand,
    choices={"solver": ("CLARABEL", "SCS", "OSQP"), "effort": ("norm", "squared")},
    check=_solvers_check,
    wall_clock=("solve_ms", "ref_ms"),
)

SCALING = Study(
    name="scaling",
    description="M, N, zones and horizon H grown: ms per step and the fitted growth exponent",
    axes=_scaling_axes,
    run_cell=run_scaling_cell,
    reduce=reduce_scaling,
    check=_scaling_check,
    wall_clock=("median_ms", "p95_ms"),
)
