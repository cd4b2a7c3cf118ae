"""The SCP engine and the paper-baseline planner: optimality, conservativeness, recovery."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings

import scp_dzone as sd
from scp_dzone import risk
from scp_dzone.engine import scp
from scp_dzone.loop.planner import next_positions, paper_objective
from scp_dzone.testing.instances import (
    exact_risk_excess,
    feasible_instances,
    identity_covariances,
    make_scenario,
    random_instance,
)
from tests.tolerances import (
    CLARABEL_ROW_VIOLATION,
    active_margin_bound,
    clarabel_value_tol,
    scp_value_tol,
    scs_value_tol,
    tightened_scp,
)

ZONE = {"mean": [0.0, 0.0], "cov": [[0.05, 0.0], [0.0, 0.05]], "radius": 1.0, "eps": 0.2}


def _grid_optimum(sc, state, n=121):
    """Dense grid over u in the box for M = 1, restricted to the true deterministic
    constraint (eq. type_I_determin with a = a(x))."""
    g = np.linspace(-sc.robots.u_max, sc.robots.u_max, n)
    U = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    best, best_u = np.inf, None
    for u in U:
        u = u[None]
        x1 = next_positions(sc, state.x, u)
        if any(
            risk.sensing_margin(x1, z.mean, z.cov, z.radius, z.eps)[0] < 0 for z in sc.sensing_zones
        ):
            continue
        f = paper_objective(sc, state, u)
        if f < best:
            best, best_u = f, u
    return best, best_u, g[1] - g[0]


@pytest.mark.parametrize("with_zone", [False, True])
def test_scp_matches_dense_grid_search(with_zone):
    zones = [dict(ZONE, mean=[-1.0, -1.2])] if with_zone else []
    sc = make_scenario(
        robots={"start": [[-2.2, -0.3]]},
        sensing_zones=zones,
        targets=[{"start": [-0.6, -0.9], "motion": "constant-velocity", "velocity": [0.0, 0.0]}],
    )
    P = identity_covariances(1)
    tight = tightened_scp()  # so that the active row below is resolved well inside 1e-6
    step = sd.Planner(sc, **tight).plan(sc.robots.start, sc.target_positions(0), P)
    state = sd.StepState.from_arrays(sc, sc.robots.start, sc.target_positions(0), P)
    best, _, h = _grid_optimum(sc, state)
    # SCP is no worse than the grid (up to its stopping rule and Clarabel's box residual),
    # and the grid's best is within one cell of it.
    rtol, atol = scp_value_tol(sd.SCPSettings(**tight))
    assert step.objective <= best + atol + rtol * abs(best)
    lipschitz = 4.0  # |∇objective| on this box, bounded generously
    assert step.objective >= best - lipschitz * h * np.sqrt(2)
    assert step.status == "optimal"
    if with_zone:  # the zone binds: the unconstrained optimum would enter it
        x1 = step.x_next
        mean = np.asarray(sc.sensing_zones[0].mean)
        margin = risk.sensing_margin(x1, mean, sc.sensing_zones[0].cov, 1.0, 0.2)
        # On the boundary up to what the stopping rule leaves unused: the objective's slope
        # across the row (central difference along the zone normal a) prices the margin.
        a = (mean - x1[0]) / np.linalg.norm(mean - x1[0])
        e = 1e-6
        df = paper_objective(sc, state, step.u + e * a) - paper_objective(sc, state, step.u - e * a)
        slope = df / (2 * e * sc.dt)  # per unit of margin: x moves by dt·Δu
        bound = active_margin_bound(
            step.objective, slope, np.sqrt(2) * sc.dt, sd.SCPSettings(**tight)
        )
        assert -CLARABEL_ROW_VIOLATION <= margin[0] <= bound
        assert bound < 1e-6  # the check is as tight as the one it replaces


def test_problem_is_dpp_and_built_once():
    sc = sd.load_scenario("paper-mixed")
    planner = sd.Planner(sc)
    assert planner.model.problem.is_dpp()
    model = planner.model
    P = identity_covariances(sc.N)
    planner.plan(sc.robots.start, sc.target_positions(0), P)
    planner.plan(sc.robots.start + 0.01, sc.target_positions(1), P)
    assert planner.model is model


@pytest.mark.parametrize("curvature", ["hessian", "none"])
@pytest.mark.parametrize("name", ["paper-mixed", "paper-comm-1"])
def test_accepted_steps_decrease_the_true_objective(name, curvature):
    """Recomputed independently of the engine's bookkeeping: along the accepted iterates the
    paper's objective (eq. opt_approx_objective, no slack) never rises, every accepted
    iterate keeps the exact risk within ε, and the history agrees with the path."""
    sc = sd.load_scenario(name)
    # targets beside the robots so that the SCP runs several iterations
    z_hat = sc.robots.start[: sc.N] + 0.4 if sc.N <= sc.M else sc.target_positions(0)
    P = identity_covariances(sc.N, 0.5)
    state = sd.StepState.from_arrays(sc, sc.robots.start, z_hat, P)
    step = sd.Planner(sc, curvature=curvature).plan(sc.robots.start, z_hat, P)
    path = step.scp.path
    assert len(path) >= 3
    objectives = [paper_objective(sc, state, u) for u in path]
    assert np.all(np.diff(objectives) <= 1e-12), objectives
    for u in path:
        assert exact_risk_excess(sc, next_positions(sc, state.x, u)) <= 1e-9
        assert np.all(np.abs(u) <= sc.robots.u_max + 1e-9)
    h = step.history
    assert h.accepted.astype(bool).sum() == len(path) - 1 and len(h) == step.iterations
    np.testing.assert_allclose(h[h.accepted.astype(bool)].objective, objectives[1:], rtol=1e-12)
    assert step.objective == pytest.approx(objectives[-1], rel=1e-12)


def test_both_trace_models_reach_the_same_interior_optimum():
    """Where the optimum is interior (not at the box), the PSD-Hessian model needs far fewer
    convex solves than the first-order model; both reach the same objective."""
    sc = make_scenario(
        robots={"start": [[0.0, 0.0]]},
        weights={"effort": 0.02},
        targets=[
            {"start": t, "motion": "constant-velocity", "velocity": [0, 0]}
            for t in ([0.8, 0.3], [-0.5, 0.9], [0.2, -0.9])
        ],
    )
    args = (sc.robots.start, sc.target_positions(0), identity_covariances(sc.N))
    a = sd.Planner(sc, curvature="hessian").plan(*args)
    b = sd.Planner(sc, curvature="none", max_iterations=200).plan(*args)
    rtol, atol = scp_value_tol()  # two SCP runs to one optimum (tests/tolerances.py)
    assert a.objective == pytest.approx(b.objective, rel=rtol, abs=atol)
    assert np.abs(a.u).max() < 0.9 * sc.robots.u_max  # interior
    assert 2 * a.iterations <= b.iterations


def test_instances_exercise_active_constraints():
    """The conservativeness property is only informative where constraints bind: on the
    instance generator, most plans end on a danger-row boundary, all within ε."""
    rng = np.random.default_rng(7)
    active = total = 0
    for _ in range(30):
        inst = random_instance(rng)
        if inst is None:
            continue
        sc, z_hat, P = inst
        # Run to 1e-8 (tightened_scp) so that "ends on the boundary" means within 1e-6.
        planner = sd.Planner(sc, **tightened_scp(1e3))
        step = planner.plan(sc.robots.start, z_hat, P)
        margin = step.scp.evaluation.rows.margin
        active += bool(margin.min() < 1e-6)
        total += 1
        assert exact_risk_excess(sc, step.x_next) <= 1e-9
    assert total >= 25
    assert active >= 0.4 * total, (active, total)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(feasible_instances())
def test_conservative_exact_risk_below_eps_after_plan(inst):
    """From a feasible start, the planned x_{t+1} has EXACT risk ≤ ε for every robot and
    zone: the frozen-direction restriction is conservative, whatever the iterates do."""
    sc, z_hat, P = inst
    step = sd.Planner(sc).plan(sc.robots.start, z_hat, P)
    assert step.status in ("optimal", "max_iterations", "radius_min")
    x1 = step.x_next
    for z in sc.sensing_zones:
        p = risk.sensing_probability(x1, z.mean, z.cov, z.radius)
        assert np.all(p <= z.eps + 1e-9)
    for z in sc.comm_zones:
        p = risk.jamming_probability(x1, z.mean, z.cov, z.delta, sc.robots.comm_range)
        assert np.all(p <= z.eps + 1e-9)


@pytest.mark.slow
@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(feasible_instances())
def test_conservative_exact_risk_many_examples(inst):
    """The property above on 400 instances (make test-slow)."""
    sc, z_hat, P = inst
    step = sd.Planner(sc).plan(sc.robots.start, z_hat, P)
    assert exact_risk_excess(sc, step.x_next) <= 1e-9


def test_robot_starting_inside_a_zone_leaves_it_elastically():
    sc = make_scenario(
        robots={"start": [[0.3, 0.1]]},
        sensing_zones=[ZONE],
        targets=[{"start": [0.0, 0.0], "motion": "constant-velocity", "velocity": [0.0, 0.0]}],
    )
    planner = sd.Planner(sc)
    x, P = sc.robots.start.copy(), identity_covariances(1)
    statuses, first = [], None
    for _ in range(15):
        step = planner.plan(x, sc.target_positions(0), P)
        statuses.append(step.status)
        first = step if first is None else first
        # it heads away from the zone mean at full speed on some axis
        assert np.dot(step.u[0], x[0] - ZONE["mean"]) > 0 or step.violation == 0
        x = step.x_next
        if step.violation == 0:
            break
    assert statuses[0] == "elastic"
    assert first.history.elastic.iloc[0]  # the start violates its row: the slacks are needed
    margin = risk.sensing_margin(x, ZONE["mean"], ZONE["cov"], 1.0, 0.2)
    assert margin[0] >= -1e-9
    # one more step from outside is a regular, feasible plan, on the strict twin throughout
    step = planner.plan(x, sc.target_positions(0), P)
    assert step.status == "optimal" and step.violation == 0
    assert not step.history.elastic.any()


def test_escape_setting_uses_the_papers_escape_control():
    sc = make_scenario(robots={"start": [[0.3, 0.1]]}, sensing_zones=[ZONE])
    step = sd.Planner(sc, infeasible="escape").plan(
        sc.robots.start, sc.target_positions(0), identity_covariances(1)
    )
    assert step.status == "escape"
    away = sc.robots.start[0] - np.array(ZONE["mean"])
    np.testing.assert_allclose(step.u[0], 0.3 * away / np.abs(away).max())


def test_injected_solver_failure_is_recovered(monkeypatch):
    sc = make_scenario(robots={"start": [[0.3, 0.1]]}, sensing_zones=[ZONE])
    monkeypatch.setattr(
        scp,
        "solve_once",
        lambda model, solver, fast=True: scp.ConvexSolution("error: injected", 0.0),
    )
    step = sd.Planner(sc).plan(sc.robots.start, sc.target_positions(0), identity_covariances(1))
    assert step.status == "escape"  # inside a zone: the paper's escape control
    assert (step.history.solver_status == "error: injected").all()
    sc2 = make_scenario()
    step = sd.Planner(sc2).plan(sc2.robots.start, sc2.target_positions(0), identity_covariances(1))
    assert step.status == "zero"
    np.testing.assert_array_equal(step.u, 0.0)


def test_first_solver_failing_falls_back_to_the_next(monkeypatch):
    real = scp.solve_once

    def flaky(model, solver, fast=True):
        if solver == "CLARABEL":
            return scp.ConvexSolution("error: injected", 0.0)
        return real(model, solver, fast)

    monkeypatch.setattr(scp, "solve_once", flaky)
    sc = sd.load_scenario("paper-sensing-1")
    args = (sc.robots.start, sc.target_positions(0), identity_covariances(sc.N))
    step = sd.Planner(sc).plan(*args)
    assert step.solvers == ["SCS"]
    monkeypatch.setattr(scp, "solve_once", real)
    ref = sd.Planner(sc).plan(*args)
    rtol, atol = scs_value_tol()  # SCS at cvxpy's default eps (tests/tolerances.py)
    assert step.objective == pytest.approx(ref.objective, rel=rtol, abs=atol)


def test_squared_effort_is_a_qp_for_osqp():
    sc = sd.load_scenario("paper-sensing-1")
    planner = sd.Planner(sc, effort="squared")
    step = planner.plan(sc.robots.start, sc.target_positions(0), identity_covariances(sc.N))
    assert planner.model.solvers[0] == "OSQP"
    assert step.solvers[0] == "OSQP"
    assert step.status == "optimal"


def test_bad_settings_and_names_are_one_line_errors():
    sc = sd.load_scenario("paper-mixed")
    with pytest.raises(sd.SettingsError, match="shrink"):
        sd.Planner(sc, shrink=1.5)
    with pytest.raises(sd.SettingsError, match="not a setting of 'paper-baseline'"):
        sd.Planner(sc, horizon=3)
    with pytest.raises(sd.SettingsError, match="effort"):
        sd.Planner(sc, effort="cubic")
    with pytest.raises(sd.UnknownNameError, match="paper-baseline"):
        sd.Planner(sc, formulation="nope")
    with pytest.raises(sd.SettingsError, match=r"x = .*shape \(3, 2\)"):
        sd.Planner(sc).plan(np.zeros((2, 2)), np.zeros((3, 2)), identity_covariances(3))


@pytest.mark.parametrize("name", ["paper-mixed", "paper-sensing-1"])
def test_fast_resolve_gives_the_same_plan_as_problem_solve(name):
    """scp_dzone.engine.fastsolve re-solves from cvxpy's compiled map: same plan as
    Problem.solve."""
    sc = sd.load_scenario(name)
    args = (sc.robots.start, sc.target_positions(0), identity_covariances(sc.N))
    fast = sd.Planner(sc)
    slow = sd.Planner(sc, fast_resolve=False)
    a, b = fast.plan(*args), slow.plan(*args)
    # the fast path was really taken (on the strict twin: the iterates violate no row)
    assert fast.model.data["resolver_strict"] is not None
    assert not {"resolver", "resolver_strict"} & set(slow.model.data)
    # Equal up to Clarabel's own tolerances (the cvxpy path updates a cached solver): each
    # convex solve's value to the stopping rule's bound (tests/tolerances.py), hence the same
    # accept/reject decisions and the same plan up to a step the model cannot resolve.
    rtol, atol = clarabel_value_tol()
    assert a.iterations == b.iterations
    np.testing.assert_allclose(a.history.model_value, b.history.model_value, rtol=rtol, atol=atol)
    assert a.objective == pytest.approx(b.objective, rel=rtol, abs=atol)
