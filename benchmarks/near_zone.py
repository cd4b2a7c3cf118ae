"""The near-zone benchmark: planner against IPOPT where the danger constraints bind.

State distribution: 2 anisotropic sensing zones and 1 comm zone per state
(eigen-variances 0.01–0.4, random orientation; radii 0.3–1.0; ε ∈ {0.05, 0.1, 0.2, 0.3};
comm range 1.5, δ₂ 0.3–0.8); every robot 0.3–1.5 beyond a sensing zone's clearance radius
r + Φ⁻¹(1−ε)·√(aᵀΣa) along its direction, resampled until its own rows hold with the worst
c* = c_max; target estimates N(μ, 0.4² I) around a zone mean; prior covariances
AAᵀ + 0.05 I with A entries N(0, 0.3²); sensor height m (``[sensor] min_range``) uniform in
0.1–0.5, drawn last per state.

The peers are ``reference-nlp`` (CasADi SX graph, exact Hessian, no printing), timed from the
same start u = 0 in the same run: the strict one (its defaults: ``tol`` = ``constr_viol_tol`` =
1e-10, no bound relaxation, the exact epigraph of ‖u_i‖) and the one at matched accuracy
(:data:`MATCHED`: what a user would configure, at the tolerance where its objective agrees
with the strict one as closely as the planner's does, measured by :func:`tolerance_sweep`).
The strict peer's best objective over 8 starts (u = 0 and 7 uniform starts in the box) is the
objective reference.

The closed-loop scenario :func:`random_loop_scenario` is the benchmark field of
:func:`scp_dzone.testing.instances.bench_scenario` (2 sensing zones, 1 comm zone) with a
feasible start.
"""

from __future__ import annotations

import dataclasses
import statistics
import time
from dataclasses import dataclass

import numpy as np

import scp_dzone as sd
from scp_dzone.loop import planner
from scp_dzone.maths.risk import risk_quantile
from scp_dzone.problem.step import StepState, paper_objective

__all__ = [
    "MATCHED",
    "MATCHED_LARGE",
    "SWEEP_TOLS",
    "Case",
    "PlanTimes",
    "closed_loop_medians",
    "loop_steps",
    "near_zone_cases",
    "random_loop_scenario",
    "time_interleaved",
    "tolerance_sweep",
]

EPS_CHOICES = (0.05, 0.1, 0.2, 0.3)

#: The peer at matched accuracy on the 3×3 states: ``reference-nlp`` as a user would run it
#: (IPOPT's default bound relaxation 1e-8, a smooth effort √(‖u_i‖² + η²) − η, η = 1e-3) at
#: the loosest tolerance where its objective's relative error to the strict solution is no
#: larger than the planner's (benchmarks/NOTES.md: 90th percentile 1.1e-6 at tol 1e-6
#: against the planner's 1.2e-5; 2.4e-5 at 1e-5). A smaller η (1e-6, 1e-5) gave the same
#: errors but up to 100 IPOPT iterations on some states.
MATCHED = {"tol": 1e-6, "bound_relax": 1e-8, "effort_model": "smooth", "smooth_eta": 1e-3}
#: The matched peer at 12×12: the same with the exact epigraph, since the smooth effort
#: there hit IPOPT's 500-iteration cap at η ≤ 1e-5 (robots held at u_i = 0) and at η = 1e-3
#: erred by up to 5.6e-4 (relative) against the epigraph's 3.9e-6.
MATCHED_LARGE = {"tol": 1e-6, "bound_relax": 1e-8}
#: The tolerances :func:`tolerance_sweep` tries.
SWEEP_TOLS = (1e-4, 1e-5, 1e-6, 1e-7, 1e-8)


@dataclass(frozen=True)
class Case:
    """One benchmark state with its own scenario (the zones are drawn per state)."""

    scenario: sd.Scenario
    x: np.ndarray
    z_hat: np.ndarray
    P: np.ndarray


def _cov(rng: np.random.Generator) -> list[list[float]]:
    lam = rng.uniform(0.01, 0.4, 2)
    t = rng.uniform(0, np.pi)
    R = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
    return (R @ np.diag(lam) @ R.T).tolist()


def _margins_ok(x: np.ndarray, sensing: list[dict], comm: list[dict], c_max: float) -> bool:
    """Rows of one robot at x with a = a(x), comm rows at the worst c* = c_max."""
    for z in sensing + comm:
        d = np.asarray(z["mean"]) - x
        dist = np.linalg.norm(d)
        a = d / dist
        gamma = risk_quantile(z["eps"]) * np.sqrt(a @ np.asarray(z["cov"]) @ a)
        need = z["radius"] if "radius" in z else z["delta"] * c_max
        if dist - need - gamma < 0:
            return False
    return True


def near_zone_case(M: int, N: int, rng: np.random.Generator) -> Case:
    """One state of the near-zone distribution (module docstring)."""
    c_max = 1.5
    sensing = [
        {
            "mean": rng.uniform(-2.5, 2.5, 2).tolist(),
            "cov": _cov(rng),
            "radius": float(rng.uniform(0.3, 1.0)),
            "eps": float(rng.choice(EPS_CHOICES)),
        }
        for _ in range(2)
    ]
    comm = [
        {
            "mean": rng.uniform(-2.5, 2.5, 2).tolist(),
            "cov": _cov(rng),
            "delta": float(rng.uniform(0.3, 0.8)),
            "eps": float(rng.choice(EPS_CHOICES)),
        }
    ]
    x = np.empty((M, 2))
    for i in range(M):
        while True:
            z = sensing[rng.integers(2)]
            t = rng.uniform(0, 2 * np.pi)
            out = np.array([np.cos(t), np.sin(t)])  # from the mean to the robot
            clearance = z["radius"] + risk_quantile(z["eps"]) * np.sqrt(
                out @ np.asarray(z["cov"]) @ out
            )
            x[i] = np.asarray(z["mean"]) + (clearance + rng.uniform(0.3, 1.5)) * out
            if _margins_ok(x[i], sensing, comm, c_max):
                break
    means = [z["mean"] for z in sensing + comm]
    z_hat = np.array([means[rng.integers(3)] for _ in range(N)]) + rng.normal(0, 0.4, (N, 2))
    A = rng.normal(0, 0.3, (N, 2, 2))
    P = A @ A.transpose(0, 2, 1) + 0.05 * np.eye(2)
    d = {
        "name": f"near-zone-{M}x{N}",
        "dt": 0.75,
        "steps": 1,
        "robots": {"start": x.tolist(), "u_max": 0.3, "comm_range": c_max},
        "targets": [
            {"start": z.tolist(), "motion": "constant-velocity", "velocity": [0.0, 0.0]}
            for z in z_hat
        ],
        "sensing_zones": sensing,
        "comm_zones": comm,
        "sensor": {"min_range": float(rng.uniform(0.1, 0.5))},
    }
    sc = sd.parse_scenario(d)
    assert not planner.escape_control(sc, x)[1].any()
    return Case(sc, x, z_hat, P)


def near_zone_cases(M: int, N: int, count: int, seed: int = 11) -> list[Case]:
    rng = np.random.default_rng(seed + 1000 * M + N)
    return [near_zone_case(M, N, rng) for _ in range(count)]


@dataclass
class PlanTimes:
    """Per state: best-of-repeat milliseconds, iterations, objective, status, u on the box."""

    ms: np.ndarray
    iterations: np.ndarray
    objective: np.ndarray
    status: list[str]
    on_box: float

    @property
    def median_ms(self) -> float:
        return float(statistics.median(self.ms))


def time_interleaved(groups: dict[str, tuple], repeat: int) -> dict[str, PlanTimes]:
    """Plan every case of every group from u = 0 ``repeat`` times (best time per case), the
    groups interleaved: each round plans every case of every group once, so that a burst of
    load on a shared machine falls on every group of the round, not on one whole group.

    ``groups`` maps a label to ``(cases, formulation, settings)``; the planners are built and
    warmed per case outside the timing.
    """
    planners = {}
    for label, (cases, formulation, settings) in groups.items():
        planners[label] = []
        for c in cases:
            planner = sd.Planner(c.scenario, formulation=formulation, **settings)
            planner.plan(c.x, c.z_hat, c.P, warm_start=False)
            planners[label].append(planner)
    best = {label: np.full(len(ps), np.inf) for label, ps in planners.items()}
    steps: dict[str, list] = {label: [None] * len(ps) for label, ps in planners.items()}
    for _ in range(repeat):
        for label, ps in planners.items():
            for k, (planner, c) in enumerate(zip(ps, groups[label][0], strict=True)):
                planner.reset()
                t0 = time.perf_counter()
                steps[label][k] = planner.plan(c.x, c.z_hat, c.P, warm_start=False)
                best[label][k] = min(best[label][k], 1e3 * (time.perf_counter() - t0))
    out = {}
    for label, st in steps.items():
        cases = groups[label][0]
        u_max = [c.scenario.robots.u_max for c in cases]
        box = [np.mean(np.abs(s.u) >= u - 1e-6) for s, u in zip(st, u_max, strict=True)]
        out[label] = PlanTimes(
            best[label],
            np.array([s.iterations for s in st]),
            np.array([s.objective for s in st]),
            [s.status for s in st],
            float(np.mean(box)),
        )
    return out


def best_ipopt_objective(cases: list[Case], starts: int = 8, seed: int = 5) -> np.ndarray:
    """IPOPT's best feasible objective over u = 0 and ``starts − 1`` uniform starts."""
    from scp_dzone.formulations.reference_nlp import ipopt_engine

    rng = np.random.default_rng(seed)
    best = []
    for c in cases:
        planner = sd.Planner(c.scenario, formulation="reference-nlp")
        form, model = planner.formulation, planner.model
        state = StepState.from_arrays(c.scenario, c.x, c.z_hat, c.P)
        u_max = c.scenario.robots.u_max
        values = []
        for k in range(starts):
            shape = (c.scenario.M, 2)
            u0 = np.zeros(shape) if k == 0 else rng.uniform(-u_max, u_max, shape)
            res = ipopt_engine(form, model, state, u0, planner.settings)
            if res.status == "converged" and res.evaluation.total_violation == 0:
                values.append(paper_objective(c.scenario, state, res.iterate))
        best.append(min(values) if values else np.nan)
    return np.array(best)


def closed_loop_medians(
    formulation: str = "paper-baseline", **settings
) -> dict[str, tuple[float, float]]:
    """(median convex solves, median wall ms) per step of the closed loop on every built-in
    scenario, the first step left out (it includes the planner's compilation)."""
    out = {}
    for name in sd.builtin_scenarios():
        steps = sd.simulate(name, formulation, **settings).steps
        out[name] = (
            float(np.median(steps["iterations"].to_numpy()[1:])),
            float(np.median(steps["solve_ms"].to_numpy()[1:])),
        )
    return out


def tolerance_sweep(
    cases: list[Case], strict: np.ndarray, tols=SWEEP_TOLS, **peer
) -> dict[float, np.ndarray]:
    """Relative objective error (objective − strict) / |strict| of ``reference-nlp`` with
    ``peer`` settings at each ``tol``, from u = 0, per case."""
    out = {}
    for tol in tols:
        values = []
        for c in cases:
            planner = sd.Planner(c.scenario, formulation="reference-nlp", **{**peer, "tol": tol})
            values.append(planner.plan(c.x, c.z_hat, c.P, warm_start=False).objective)
        out[tol] = (np.array(values) - strict) / np.abs(strict)
    return out


def random_loop_scenario(M: int = 6, N: int = 6, steps: int = 20, seed: int = 0) -> sd.Scenario:
    """The benchmark field (2 sensing zones, 1 comm zone; targets from ``seed``) with a
    feasible start (every deterministic row holds) and ``steps`` control steps."""
    from scp_dzone.testing.instances import bench_scenario, feasible_states

    sc = bench_scenario(M, N, seed=seed)
    x = feasible_states(sc, 1, seed=seed + 1)[0][0]
    robots = dataclasses.replace(sc.robots, start=x)
    return dataclasses.replace(sc, robots=robots, steps=steps)


def loop_steps(scenario: sd.Scenario, formulation: str = "paper-baseline", **settings):
    """The closed loop of ``scenario``: its steps frame, and per step whether the start
    violated a row under the paper's direction a(x) (the rule that labelled a step
    ``"elastic"`` before the label read the previous plan's directions)."""
    planner = sd.Planner(scenario, formulation, **settings)
    plan, paper = planner.plan, []

    def recording(*args, **kwargs):
        step = plan(*args, **kwargs)
        paper.append(step.scp is not None and step.scp.initial.total_violation > 0)
        return step

    planner.plan = recording
    steps = sd.simulate(scenario, planner=planner).steps
    return steps.iloc[1:], np.array(paper)
