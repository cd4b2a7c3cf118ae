"""Fuzzing the closed loop: random valid scenarios, a few steps of every risk-aware
formulation.

Properties, for every generated scenario and formulation:

* nothing raises out of :func:`scp_dzone.loop.simulate` (solver trouble is recovered inside);
* every executed step has a recorded, non-empty status;
* exact risk ≤ ε + ``RISK_TOL`` at step k whenever the state at step k − 1 was feasible,
  i.e. every deterministic margin (g of eq. type_I_determin, h of eq. type_II_determin, at
  the paper's direction a = (μ − x)/‖μ − x‖) was ≥ 0 there.

Why that precondition: each planning step restricts the danger constraints at the current
state with those same directions, and a fixed unit direction gives a valid bound
(``docs/maths/halfspace.md``), so when every margin is ≥ 0 the zero step (which, with Φ = I, keeps
the robots
in place) satisfies the restriction and every candidate the planner can accept or fall back
to is certified: the next state has P ≤ ε. A state with a negative margin may still have
P ≤ ε (the bound is conservative) but is infeasible for the restriction, so the planner is in
elastic mode and one step need not bring the risk under ε (a robot inside a zone cannot
leave it in one step). The generator keeps Φ = I and both noises off, which is what makes
the precondition sufficient; starts are left free, so both cases occur.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.special import ndtri

import scp_dzone as sd
from scp_dzone import risk
from scp_dzone.loop.simulate import RISK_TOL
from scp_dzone.problem import registry

STEPS = 5
BOX = 3.0  # robots, targets and zone means lie in [-BOX, BOX]²


def _risk_aware() -> list[str]:
    names = []
    for name in sd.formulation_names():
        cls = registry.formulation_class(name)
        if getattr(cls, "risk_aware", True):
            names.append(name)
    return names


def _has_casadi() -> bool:
    try:
        import casadi  # noqa: F401
    except ImportError:
        return False
    return True


FORMULATIONS = [n for n in _risk_aware() if n != "reference-nlp" or _has_casadi()]

coord = st.floats(-BOX, BOX, allow_nan=False, allow_infinity=False)
point = st.tuples(coord, coord).map(list)
# ε across (0, 1), both sides of ½ (where Φ⁻¹(1 − ε) changes sign), extremes included.
eps_value = st.one_of(
    st.floats(1e-4, 0.9999, allow_nan=False), st.sampled_from([1e-4, 0.05, 0.5, 0.95, 0.9999])
)


def _accepts_per_robot_eps() -> bool:
    """Whether this version's schema takes a zone's ε as a list of M values (one per robot)."""
    zone = {"mean": [0.0, 0.0], "cov": [[0.1, 0.0], [0.0, 0.1]], "radius": 0.5}
    data = {
        "dt": 0.75,
        "steps": 1,
        "robots": {"start": [[2.0, 0.0], [0.0, 2.0]]},
        "targets": [{"start": [1.0, 1.0], "motion": "constant-velocity", "velocity": [0, 0]}],
        "sensing_zones": [{**zone, "eps": [0.1, 0.2]}],
    }
    try:
        sd.parse_scenario(data)
    except sd.ScenarioError:
        return False
    return True


PER_ROBOT_EPS = _accepts_per_robot_eps()


def zone_eps(M: int):
    """A zone's ε: one number, or (where the schema takes it) one per robot."""
    if not PER_ROBOT_EPS:
        return eps_value
    return st.one_of(eps_value, st.lists(eps_value, min_size=M, max_size=M))


@st.composite
def covariance(draw, lo: float, hi: float) -> list[list[float]]:
    """An anisotropic covariance R diag(s₁, s₂) Rᵀ, variances in [10^lo, 10^hi]."""
    s1, s2 = (10 ** draw(st.floats(lo, hi)) for _ in range(2))
    t = draw(st.floats(0.0, math.pi))
    R = np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])
    S = R @ np.diag([s1, s2]) @ R.T
    S = 0.5 * (S + S.T)
    return S.tolist()


@st.composite
def target(draw) -> dict:
    if draw(st.booleans()):
        v = st.floats(-0.15, 0.15)
        return {"start": draw(point), "motion": "constant-velocity", "velocity": [draw(v), draw(v)]}
    return {
        "motion": "circle",
        "center": draw(point),
        "radius": draw(st.floats(0.2, 2.0)),
        "speed": draw(st.floats(-0.15, 0.15)),
        "phase": draw(st.floats(0.0, 2 * math.pi)),
    }


def _gamma(zone: dict) -> float:
    """γ of the zone along its widest axis (an upper bound over directions when ε < ½)."""
    sigma = math.sqrt(max(np.linalg.eigvalsh(np.array(zone["cov"]))))
    return float(ndtri(1.0 - np.min(zone["eps"]))) * sigma


@st.composite
def scenarios(draw) -> sd.Scenario:
    """A valid random scenario: 1–6 robots, 1–6 targets, 0–4 zones of each kind, free starts."""
    M = draw(st.integers(1, 6))
    N = draw(st.integers(1, 6))
    sensing = [
        {
            "mean": draw(point),
            "cov": draw(covariance(-3.0, 0.0)),
            "radius": draw(st.floats(0.1, 1.5)),
            "eps": draw(zone_eps(M)),
        }
        for _ in range(draw(st.integers(0, 4)))
    ]
    comm = [
        {
            "mean": draw(point),
            "cov": draw(covariance(-3.5, -0.5)),
            "delta": draw(st.floats(0.1, 1.0)),
            "eps": draw(zone_eps(M)),
        }
        for _ in range(draw(st.integers(0, 4)))
    ]
    comm_range = draw(st.floats(0.3, 2.5))
    # Each robot anywhere, or beside a zone: from just inside its deterministic boundary
    # (reach plus γ = Φ⁻¹(1 − ε)·σ) to a few steps out, so that danger rows bind and starts
    # that violate a margin occur.
    reach = [z["radius"] + _gamma(z) for z in sensing] + [
        z["delta"] * comm_range + _gamma(z) for z in comm
    ]
    centres = [z["mean"] for z in sensing + comm]
    start = []
    for _ in range(M):
        if centres and draw(st.booleans()):
            k = draw(st.integers(0, len(centres) - 1))
            t = draw(st.floats(0.0, 2 * math.pi))
            d = max(0.0, reach[k] + draw(st.floats(-0.2, 0.8)))
            start.append([centres[k][0] + d * math.cos(t), centres[k][1] + d * math.sin(t)])
        else:
            start.append(draw(point))
    robots = {"start": start, "u_max": draw(st.floats(0.05, 0.5))}
    if comm:
        robots["comm_range"] = comm_range
    data = {
        "name": "fuzz",
        "dt": draw(st.floats(0.2, 1.0)),
        "steps": STEPS,
        "robots": robots,
        "targets": [draw(target()) for _ in range(N)],
        "sensing_zones": sensing,
        "comm_zones": comm,
        "weights": {"trace": draw(st.floats(0.1, 5.0)), "effort": draw(st.floats(0.0, 0.1))},
    }
    sc = sd.parse_scenario(data)
    if draw(st.booleans()):  # half of the starts are moved just outside every margin
        clearance = draw(st.floats(0.0, 0.3))
        x = _push_out(sc, np.array(start), clearance)
        sc = sd.parse_scenario({**data, "robots": {**robots, "start": x.tolist()}})
    return sc


def _margins(sc: sd.Scenario, x: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """(zone mean, deterministic margin per robot) for every zone, at positions ``x``."""
    out = [
        (np.asarray(z.mean), risk.sensing_margin(x, z.mean, z.cov, z.radius, z.eps))
        for z in sc.sensing_zones
    ]
    if sc.comm_zones:
        c_star = risk.comm_radius(x, sc.robots.comm_range)
        out += [
            (np.asarray(z.mean), risk.comm_margin(x, c_star, z.mean, z.cov, z.delta, z.eps))
            for z in sc.comm_zones
        ]
    return out


def _push_out(sc: sd.Scenario, x: np.ndarray, clearance: float) -> np.ndarray:
    """Move robots away from the zones whose margins they violate, to ``clearance`` outside
    (a few passes: moving one robot changes its teammates' comm margins)."""
    for _ in range(10):
        moved = False
        for mean, margin in _margins(sc, x):
            for i in np.flatnonzero(margin < 0):
                v = mean - x[i]
                a = v / np.linalg.norm(v) if np.linalg.norm(v) > 1e-9 else np.array([1.0, 0.0])
                x[i] -= a * (clearance - margin[i])
                moved = True
        if not moved:
            break
    return x


def _check_run(sc: sd.Scenario, formulation: str) -> None:
    run = sd.simulate(sc, formulation=formulation, steps=STEPS, seed=0)
    steps = run.steps
    assert list(steps["step"]) == list(range(STEPS + 1))
    executed = steps[steps["step"] > 0]
    assert executed["status"].map(lambda s: isinstance(s, str) and s not in ("", "initial")).all()
    if run.risk.empty:
        return
    r = run.risk
    for k in range(1, STEPS + 1):
        before = r[r["step"] == k - 1]
        if (before["margin"] >= 0).all():
            now = r[r["step"] == k]
            excess = now["probability"] - now["eps"]
            worst = now.loc[excess.idxmax()]
            status = executed.loc[executed["step"] == k, "status"].item()
            assert excess.max() <= RISK_TOL, (formulation, k, status, worst.to_dict())


def _fuzz(sc: sd.Scenario) -> None:
    for formulation in FORMULATIONS:
        _check_run(sc, formulation)


_COMMON = {"deadline": None, "suppress_health_check": [HealthCheck.too_slow]}


@settings(max_examples=25, **_COMMON)
@given(scenarios())
def test_closed_loop_never_raises_and_stays_within_eps(sc):
    _fuzz(sc)


@pytest.mark.slow
@settings(max_examples=300, **_COMMON)
@given(scenarios())
def test_closed_loop_never_raises_and_stays_within_eps_many(sc):
    _fuzz(sc)


def test_generator_covers_feasible_infeasible_and_binding_starts():
    """The property is only informative if every case occurs: starts that violate a margin,
    feasible starts, and feasible starts with a danger row within one step of binding."""
    feasible = infeasible = near = 0

    @settings(max_examples=60, database=None, derandomize=True, **_COMMON)
    @given(scenarios())
    def count(sc):
        nonlocal feasible, infeasible, near
        margins = _margins(sc, sc.robots.start)
        rows = np.concatenate([m for _, m in margins]) if margins else np.zeros(0)
        if rows.size and rows.min() < 0:
            infeasible += 1
        else:
            feasible += 1
            one_step = math.sqrt(2) * sc.robots.u_max * sc.dt
            near += bool(rows.size and rows.min() < one_step)

    count()
    assert feasible >= 10 and infeasible >= 10 and near >= 5, (feasible, infeasible, near)
