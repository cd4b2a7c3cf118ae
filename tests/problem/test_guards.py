"""Separation and workspace rows (scp_dzone.problem.guards) in every formulation.

Binding instances: two robots pulled together by their targets against ``min_separation``,
and a robot pulled towards a target beyond a workspace edge. In each, the constraint is
active at the plan (the plan without it violates it), holds at every accepted iterate, and
every formulation agrees with ``reference-nlp`` (the unfrozen ‖x_i − x_j‖ ≥ d) within 0.1 %.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import scp_dzone as sd
from scp_dzone.errors import ScenarioError
from scp_dzone.problem.formulation import Formulation
from scp_dzone.problem.guards import guard_layout, guard_values
from scp_dzone.problem.registry import formulation_class
from scp_dzone.problem.restriction import row_layout
from scp_dzone.testing.instances import identity_covariances, make_scenario

NAMES = sd.formulation_names()
#: Solved by SCP: the formulations that linearise (reference-nlp's engine is IPOPT).
SCP_NAMES = [n for n in NAMES if formulation_class(n).linearize is not Formulation.linearize]
#: Those that keep min_separation between every pair (``decentralised`` does not: a robot
#: planning alone cannot see its teammates' next positions; its class says so).
#: Those that keep it by the team's own rows; a class with ``separation_split`` keeps it by
#: splitting each pair by a line through their midpoint (``decentralised``: a robot planning
#: alone cannot see its teammate's next position), a conservative restriction.
SEPARATING = [n for n in NAMES if not getattr(formulation_class(n), "separation_split", False)]
SPLITTING = [n for n in NAMES if getattr(formulation_class(n), "separation_split", False)]
#: IPOPT's tol (1e-10) and the SCP's tol_decrease (1e-7 relative) are both far below the
#: 0.1 % asked for.
AGREE = 1e-3
#: Active: the plan's margin is within this of 0. The SCP stops when its predicted decrease
#: is below 1e-7 relative; the margin of a binding row it leaves is of that order, far
#: below the 0.2 m (separation) and 0.1 m (workspace) by which the unconstrained plans
#: overshoot (asserted).
ACTIVE = 1e-4
FAR_ZONE = {"mean": [3.0, 3.0], "cov": [[0.1, 0.0], [0.0, 0.1]], "radius": 0.5, "eps": 0.2}


def _target(p):
    return {"start": p, "motion": "constant-velocity", "velocity": [0.0, 0.0]}


def _separation_instance(d: float | None = 1.4):
    robots = {"start": [[-0.8, 0.1], [0.8, -0.1]], "u_max": 0.3}
    if d is not None:
        robots["min_separation"] = d
    sc = make_scenario(
        robots=robots,
        targets=[_target([-0.1, 0.5]), _target([0.1, -0.5])],
        sensing_zones=[FAR_ZONE],
    )
    return sc, (sc.robots.start, sc.target_positions(0), identity_covariances(sc.N, 4.0))


def _workspace_instance(bounded: bool = True):
    robots = {"start": [[0.9, 0.0]], "u_max": 0.3}
    if bounded:
        robots["workspace"] = [[-1.0, 1.0], [-1.0, 1.0]]
    sc = make_scenario(robots=robots, targets=[_target([2.0, 0.0])], sensing_zones=[FAR_ZONE])
    return sc, (sc.robots.start, sc.target_positions(0), identity_covariances(sc.N))


def _separation(x):
    return float(np.linalg.norm(x[0] - x[1]))


def _plan(sc, args, name, **kw):
    if name == "reference-nlp":
        pytest.importorskip("casadi")
    if name == "multi-step":
        kw.setdefault("horizon", 1)
    planner = sd.Planner(sc, formulation=name, **kw)
    return planner, planner.plan(*args)


def _accepted_margins(planner, step, sc, args):
    """Guard margins at every stage of the start and of every accepted iterate."""
    form, lay = planner.formulation, guard_layout(sc)
    state = sd.StepState.from_arrays(sc, *args)
    return [guard_values(lay, form.path(state, it)).margin for it in step.scp.path]


@pytest.mark.parametrize("name", SEPARATING)
def test_separation_binds_holds_and_agrees_with_reference_nlp(name):
    free_sc, free_args = _separation_instance(None)
    free = _plan(free_sc, free_args, "paper-baseline")[1]
    assert _separation(free.x_next) < 1.4 - 0.2  # without the row the robots come closer
    sc, args = _separation_instance()
    planner, step = _plan(sc, args, name)
    assert step.status == "optimal" and step.violation == 0
    assert 0 <= _separation(step.x_next) - 1.4 <= ACTIVE
    if name != "reference-nlp":
        for margin in _accepted_margins(planner, step, sc, args):
            assert np.all(margin >= 0)
    ref = _plan(sc, args, "reference-nlp")[1]
    assert step.objective == pytest.approx(ref.objective, rel=AGREE)


@pytest.mark.parametrize("name", SPLITTING)
def test_a_split_separation_holds_and_costs_at_least_the_reference(name):
    sc, args = _separation_instance()
    step = _plan(sc, args, name)[1]
    assert step.status == "optimal" and step.violation == 0
    assert _separation(step.x_next) >= 1.4 - 1e-7  # FEASIBILITY_TOL
    ref = _plan(sc, args, "reference-nlp")[1]
    assert step.objective >= ref.objective * (1 - AGREE)


@pytest.mark.parametrize("name", NAMES)
def test_workspace_edge_binds_holds_and_agrees_with_reference_nlp(name):
    free = _plan(*_workspace_instance(False), "paper-baseline")[1]
    assert free.x_next[0, 0] > 1.0 + 0.1  # without the bound the robot leaves
    sc, args = _workspace_instance()
    planner, step = _plan(sc, args, name)
    assert step.status == "optimal" and step.violation == 0
    assert 0 <= 1.0 - step.x_next[0, 0] <= ACTIVE
    if name != "reference-nlp":
        for margin in _accepted_margins(planner, step, sc, args):
            assert np.all(margin >= 0)
    ref = _plan(sc, args, "reference-nlp")[1]
    assert step.objective == pytest.approx(ref.objective, rel=AGREE)


def test_multi_step_keeps_every_stage_inside_the_workspace():
    sc, args = _workspace_instance()
    planner, step = _plan(sc, args, "multi-step", horizon=3)
    state = sd.StepState.from_arrays(sc, *args)
    X = planner.formulation.path(state, step.scp.iterate)  # (3, 1, 2)
    assert np.all(X[..., 0] <= 1.0) and np.all(X[..., 0] >= -1.0)
    assert 1.0 - X[:, 0, 0].max() <= ACTIVE
    for margin in _accepted_margins(planner, step, sc, args):
        assert np.all(margin >= 0)


@pytest.mark.parametrize("name", SCP_NAMES)
def test_models_with_guards_are_dpp_with_a_row_per_pair_bound_and_stage(name):
    sc = make_scenario(
        robots={
            "start": [[-1.0, 0.0], [1.0, 0.0], [0.0, 1.5]],
            "min_separation": 0.5,
            "workspace": [[-3.0, 3.0], [-3.0, 3.0]],
        },
        sensing_zones=[FAR_ZONE],
    )
    kw = {"horizon": 3} if name == "multi-step" else {}
    model = sd.Planner(sc, formulation=name, **kw).model
    assert model.problem.is_dpp()
    H = 3 if name == "multi-step" else 1
    block = next(b for b in model.blocks if type(b).__name__ == "GuardRows")
    assert block.elastic.slack.shape == (H * (3 + 4 * 3),)
    # the record (the engine's slack column) holds every elastic block's slacks
    danger = 0 if name == "risk-neutral" else H * row_layout(sc).n
    assert model.slack.size == H * (3 + 4 * 3) + danger


@pytest.mark.parametrize("name", SCP_NAMES)
def test_a_start_closer_than_d_is_recovered_elastically(name):
    """Robots 0.5 apart with d = 1: the elastic step separates them as fast as the box
    allows (each robot 0.3·0.75 along the axis: 0.95), and the true violation the planner
    reports is d − ‖x_i − x_j‖ at the executed step."""
    sc = make_scenario(
        robots={"start": [[-0.25, 0.0], [0.25, 0.0]], "u_max": 0.3, "min_separation": 1.0},
        targets=[_target([0.0, 2.0])],
        sensing_zones=[FAR_ZONE],
    )
    args = (sc.robots.start, sc.target_positions(0), identity_covariances(1))
    step = _plan(sc, args, name)[1]
    assert step.status == "elastic"
    gap = _separation(step.x_next)
    assert gap == pytest.approx(0.5 + 2 * 0.3 * 0.75, abs=1e-6)
    assert step.violation == pytest.approx(1.0 - gap, abs=1e-9)
    # the model's record holds the guard slacks next to the (inactive) danger rows' ones
    assert step.scp.history["slack"].iloc[0] > 0


@settings(max_examples=200, deadline=None)
@given(
    xk=st.lists(st.floats(-3, 3), min_size=4, max_size=4),
    x=st.lists(st.floats(-3, 3), min_size=4, max_size=4),
    d=st.floats(0.01, 2.0),
)
def test_the_restriction_at_any_iterate_implies_the_separation(xk, x, d):
    """a_ijᵀ(x_i − x_j) ≥ d with a_ij frozen at any iterate implies ‖x_i − x_j‖ ≥ d, and
    at the iterate the restricted margin is the true one."""
    sc = make_scenario(robots={"start": [[0.0, 0.0], [1.0, 0.0]], "min_separation": d})
    lay = guard_layout(sc)
    Xk, X = np.reshape(xk, (1, 2, 2)), np.reshape(x, (1, 2, 2))
    at = guard_values(lay, Xk)
    assert at.margin[0] == pytest.approx(_separation(Xk[0]) - d, abs=1e-12)
    restricted = at.a[0] @ (X[0, 0] - X[0, 1]) - d
    if restricted >= 0:
        assert _separation(X[0]) >= d - 1e-12


@pytest.mark.parametrize(
    ("robots", "field"),
    [
        ({"min_separation": -1.0}, "robots.min_separation"),
        ({"workspace": [[1.0, -1.0], [0.0, 1.0]]}, "robots.workspace"),
        ({"workspace": [[0.0, 1.0]]}, "robots.workspace"),
    ],
)
def test_bad_guards_are_one_line_errors(robots, field):
    with pytest.raises(ScenarioError, match=field.replace(".", r"\.")) as err:
        make_scenario(robots={"start": [[0.0, 0.0]], **robots})
    assert "\n" not in str(err.value)
