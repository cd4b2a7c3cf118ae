"""Shared instance generators of the tests (and of the planner benchmark).

Scenarios built in code, so that each test states its geometry: :func:`make_scenario`
(one robot, one target, overrides merged), :func:`bench_scenario` and
:func:`feasible_states` (the benchmark's field: two sensing zones and one comm zone, random
feasible states), and :func:`random_instance` / :func:`feasible_instances` (instances built
to make the danger constraints bind, for the conservativeness properties).
"""

from __future__ import annotations

import copy

import numpy as np
from hypothesis import assume
from hypothesis import strategies as st

import scp_dzone as sd
from scp_dzone import risk
from scp_dzone.loop import planner
from scp_dzone.testing.checks import FEASIBLE_STATUSES

__all__ = [
    "BASE",
    "OK",
    "bench_scenario",
    "exact_risk_excess",
    "feasible_instances",
    "feasible_states",
    "identity_covariances",
    "make_scenario",
    "random_instance",
]

#: Statuses of a plan that ended feasible (those of the contract checks).
OK = FEASIBLE_STATUSES

BASE = {
    "name": "tiny",
    "dt": 0.75,
    "steps": 5,
    "robots": {"start": [[-2.0, 0.0]], "u_max": 0.3},
    "targets": [{"start": [0.0, 0.0], "motion": "constant-velocity", "velocity": [0.0, 0.0]}],
}


def make_scenario(**changes):
    """BASE with top-level entries replaced (dicts merged one level deep)."""
    d = copy.deepcopy(BASE)
    for k, v in changes.items():
        if isinstance(v, dict) and isinstance(d.get(k), dict):
            d[k] = {**d[k], **v}
        else:
            d[k] = v
    return sd.parse_scenario(d)


def identity_covariances(n: int, p: float = 1.0) -> np.ndarray:
    return np.repeat(p * np.eye(2)[None], n, axis=0)


def bench_scenario(M: int = 3, N: int = 3, seed: int = 0) -> sd.Scenario:
    """M robots, N targets in a 6 x 6 field with 2 sensing zones and 1 comm zone."""
    rng = np.random.default_rng(seed)
    d = {
        "name": f"bench-{M}x{N}",
        "dt": 0.75,
        "steps": 1,
        "robots": {"start": rng.uniform(-3, 3, (M, 2)).tolist(), "u_max": 0.3, "comm_range": 1.2},
        "targets": [
            {
                "start": rng.uniform(-2.5, 2.5, 2).tolist(),
                "motion": "constant-velocity",
                "velocity": [0.0, 0.0],
            }
            for _ in range(N)
        ],
        "sensing_zones": [
            {"mean": [-1.0, 0.5], "cov": [[0.05, 0.01], [0.01, 0.04]], "radius": 0.8, "eps": 0.2},
            {"mean": [1.2, -0.8], "cov": [[0.03, 0.0], [0.0, 0.06]], "radius": 0.6, "eps": 0.1},
        ],
        "comm_zones": [
            {"mean": [0.3, 1.5], "cov": [[0.01, 0.0], [0.0, 0.01]], "delta": 0.6, "eps": 0.3}
        ],
    }
    return sd.parse_scenario(d)


def feasible_states(sc: sd.Scenario, count: int, seed: int = 1, rows=None):
    """Random states (x, z_hat, P) whose robots satisfy every deterministic constraint:
    the danger rows ``rows`` (a formulation's own, e.g. ``planner.formulation.promise().rows``;
    default the scenario's rows with the paper's Gaussian margin)."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < count:
        x = rng.uniform(-3, 3, (sc.M, 2))
        if planner.escape_control(sc, x, rows)[1].any():
            continue
        z = np.stack([t.start for t in sc.targets]) + rng.normal(0, 0.3, (sc.N, 2))
        P = np.repeat(np.eye(2)[None], sc.N, axis=0) * rng.uniform(0.3, 1.5)
        out.append((x, z, P))
    return out


def random_instance(rng: np.random.Generator, formulation=None):
    """A feasible instance built to make the danger constraints bind: targets sit inside or
    beside the zones and every robot starts just outside a zone's deterministic margin, so
    the unconstrained step would enter it. Returns (scenario, z_hat, P) or None.

    ``formulation`` (a name or class): the start must satisfy that formulation's own rows
    (its ``promise()``: its risk model and the ε it enforces), not the scenario's rows
    with the paper's margin; the draws from ``rng`` are the same either way."""
    M = int(rng.integers(1, 4))
    L = int(rng.integers(0, 3))
    K = int(rng.integers(0, 2)) if M > 1 else 0
    if L + K == 0:
        L = 1
    zones, comm = [], []
    for _ in range(L):
        s = 10 ** rng.uniform(-2.5, -0.5)
        A = rng.normal(size=(2, 2)) * np.sqrt(s)
        zones.append(
            {
                "mean": rng.uniform(-2, 2, 2).tolist(),
                "cov": (A @ A.T + s * np.eye(2)).tolist(),
                "radius": float(rng.uniform(0.3, 1.2)),
                "eps": float(rng.uniform(0.02, 0.6)),
            }
        )
    for _ in range(K):
        s = 10 ** rng.uniform(-3, -1)
        comm.append(
            {
                "mean": rng.uniform(-2, 2, 2).tolist(),
                "cov": (s * np.eye(2)).tolist(),
                "delta": float(rng.uniform(0.3, 0.8)),
                "eps": float(rng.uniform(0.05, 0.5)),
            }
        )
    centres = [z["mean"] for z in zones + comm]
    N = int(rng.integers(1, 4))
    z_hat = np.array([centres[rng.integers(len(centres))] for _ in range(N)])
    z_hat += rng.normal(0, 0.3, z_hat.shape)
    targets = [
        {"start": z.tolist(), "motion": "constant-velocity", "velocity": [0.0, 0.0]} for z in z_hat
    ]
    for _ in range(200):
        # each robot beside a random zone: its clearance plus a little (up to one step)
        x = np.empty((M, 2))
        for i in range(M):
            k = rng.integers(len(centres))
            reach = zones[k]["radius"] if k < L else comm[k - L]["delta"] * 1.2
            angle = rng.uniform(0, 2 * np.pi)
            dist = reach + rng.uniform(0.05, 0.6)
            x[i] = np.array(centres[k]) + dist * np.array([np.cos(angle), np.sin(angle)])
        sc = make_scenario(
            robots={"start": x.tolist(), "comm_range": 1.2},
            targets=targets,
            sensing_zones=zones,
            comm_zones=comm,
        )
        if not planner.escape_control(sc, x, _rows(sc, formulation))[1].any():
            return sc, z_hat, identity_covariances(N, rng.uniform(0.2, 2.0))
    return None


def _rows(sc: sd.Scenario, formulation):
    """The danger rows of ``formulation`` on ``sc`` (None: the scenario's paper rows)."""
    if formulation is None:
        return None
    form = sd.Planner(sc, formulation=formulation).formulation
    promise = form.promise() if hasattr(form, "promise") else None
    return None if promise is None else promise.rows


@st.composite
def feasible_instances(draw, formulation=None):
    """Hypothesis wrapper of :func:`random_instance` (shrinks over the seed); ``formulation``
    as there."""
    seed = draw(st.integers(0, 2**32 - 1))
    inst = random_instance(np.random.default_rng(seed), formulation)
    assume(inst is not None)
    return inst


def exact_risk_excess(sc, x1, promise=None) -> float:
    """max over robots and zones of exact P − ε at positions x1 (ε per robot): the zone's
    own ε, or the one ``promise`` (a formulation's :class:`~scp_dzone.problem.risk_model.Promise`)
    enforces there."""
    worst = -np.inf
    for k, z in enumerate(sc.sensing_zones):
        eps = z.eps if promise is None else promise.eps_of("sensing", k, sc.M)
        worst = max(worst, np.max(risk.sensing_probability(x1, z.mean, z.cov, z.radius) - eps))
    for k, z in enumerate(sc.comm_zones):
        eps = z.eps if promise is None else promise.eps_of("comm", k, sc.M)
        p = risk.jamming_probability(x1, z.mean, z.cov, z.delta, sc.robots.comm_range)
        worst = max(worst, np.max(p - eps))
    return worst
