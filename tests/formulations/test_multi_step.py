"""``multi-step``: the horizon mathematics, H = 1 equals the baseline, optimality,
conservativeness at every stage, the receding-horizon warm start, one build per shape."""

from __future__ import annotations

import types

import numpy as np
import pytest
import scipy.optimize
from hypothesis import HealthCheck, given, settings

import scp_dzone as sd
from scp_dzone import risk, sensing
from scp_dzone.engine.blocks import Dynamics, InformationTrace, StageCurvature
from scp_dzone.formulations.curvature import gradient_and_hessian
from scp_dzone.formulations.horizon import (
    control_map,
    information_jacobian,
    information_linearization,
    path_gradient,
    propagate,
    stage_hessians,
    trace_gradient,
)
from scp_dzone.loop.planner import escape_control, paper_objective
from scp_dzone.testing.instances import (
    bench_scenario,
    feasible_instances,
    feasible_states,
    identity_covariances,
    make_scenario,
)
from tests.tolerances import scp_value_tol, scp_vs_ipopt_tol, tightened_scp

SENSOR = sensing.SensorModel(min_range=0.3)
Q = 0.05


def _random_case(rng, H, M, N):
    X = rng.uniform(-2, 2, (H, M, 2))
    z_hat = rng.uniform(-2, 2, (N, 2))
    A = rng.normal(size=(N, 2, 2))
    return X, z_hat, A @ np.swapaxes(A, -1, -2) + 0.3 * np.eye(2)


# The benchmark's field and states (two sensing zones, one comm zone).
_bench_like = bench_scenario
_feasible_states = feasible_states


# -- the information recursion --------------------------------------------------------


def test_recursion_is_the_random_walk_ekf_stage_by_stage():
    rng = np.random.default_rng(0)
    X, z_hat, P_prior = _random_case(rng, 3, 2, 3)
    hz = propagate(X, z_hat, P_prior, Q, SENSOR)
    prior = P_prior
    for h in range(3):
        P = sensing.posterior_covariance(X[h], z_hat, prior, SENSOR)
        np.testing.assert_allclose(hz.P[h], P, rtol=1e-12)
        np.testing.assert_allclose(hz.trace[h], np.trace(P, axis1=-2, axis2=-1).sum(), rtol=1e-12)
        prior = sensing.predict_covariance(P, Q)
    # Robots far away add (almost) nothing: the covariance grows by Q per stage.
    far = propagate(X + 1e3, z_hat, P_prior, Q, SENSOR)
    for h in range(3):
        np.testing.assert_allclose(far.P[h], P_prior + h * Q * np.eye(2), atol=1e-9)


@pytest.mark.parametrize("c", [[1.0, 1.0, 1.0], [0.0, 0.0, 1.0], [1.0, 0.8, 0.64]])
def test_horizon_gradient_matches_finite_differences(c):
    rng = np.random.default_rng(1)
    X, z_hat, P_prior = _random_case(rng, 3, 2, 3)
    c = np.array(c)

    def F(X):
        return propagate(X, z_hat, P_prior, Q, SENSOR).trace @ c

    grad = trace_gradient(propagate(X, z_hat, P_prior, Q, SENSOR), z_hat, SENSOR, c)
    h = 1e-6
    E = np.eye(X.size).reshape(-1, *X.shape) * h
    fd = (F(X[None] + E) - F(X[None] - E)) / (2 * h)
    np.testing.assert_allclose(grad.ravel(), fd, rtol=1e-6, atol=1e-9)
    # batched over candidate paths, as the finite-difference Hessian uses it
    batch = path_gradient(np.stack([X, X + 0.1]), z_hat, P_prior, Q, SENSOR, c)
    np.testing.assert_allclose(batch[0], grad, rtol=1e-12)


def _dense_trace_gradient(hz, z_hat, c):
    """The adjoint with matmul and the dense ∂I/∂x tensor: the reference for the closed form."""
    S = np.linalg.inv(hz.prior[..., 1:, :, :, :])
    W = np.empty(hz.P.shape)
    for h in reversed(range(hz.H)):
        Lam = c[h] * np.eye(2)
        if h < hz.H - 1:
            Lam = Lam + S[..., h, :, :, :] @ W[..., h + 1, :, :, :] @ S[..., h, :, :, :]
        W[..., h, :, :, :] = hz.P[..., h, :, :, :] @ Lam @ hz.P[..., h, :, :, :]
    dI = sensing.information_gradient(hz.X, z_hat, SENSOR)  # (..., H, M, N, 2, 2, 2)
    return -np.einsum("...hjab,...hijabk->...hik", W, dI)


@pytest.mark.parametrize("c", [[1.0, 1.0, 1.0, 1.0], [0.0, 0.0, 0.0, 1.0], [1.0, 0.9, 0.81, 0.73]])
def test_horizon_gradient_equals_the_dense_tensor_route(c):
    rng = np.random.default_rng(5)
    X, z_hat, P_prior = _random_case(rng, 4, 3, 2)
    batch = X + 0.3 * rng.normal(size=(2, 3, *X.shape))  # candidates, batched like the Hessian
    hz = propagate(batch, z_hat, P_prior, Q, SENSOR)
    c = np.array(c)
    grad = trace_gradient(hz, z_hat, SENSOR, c)
    assert grad.shape == batch.shape
    dense = _dense_trace_gradient(hz, z_hat, c)
    np.testing.assert_allclose(grad, dense, rtol=1e-10, atol=1e-13 * np.abs(dense).max())
    np.testing.assert_allclose(
        path_gradient(batch, z_hat, P_prior, Q, SENSOR, c), grad, rtol=1e-15, atol=0
    )


def test_one_stage_is_the_papers_trace_and_the_adjoint_agrees():
    rng = np.random.default_rng(2)
    X, z_hat, P_prior = _random_case(rng, 2, 3, 2)
    trace, grad = sensing.posterior_trace_and_grad(X[0], z_hat, P_prior, SENSOR)
    hz1 = propagate(X[:1], z_hat, P_prior, Q, SENSOR)
    assert hz1.trace[0] == pytest.approx(trace, rel=1e-13)
    np.testing.assert_allclose(trace_gradient(hz1, z_hat, SENSOR, np.ones(1))[0], grad)
    # The general (adjoint) path with the second stage weighted 0 gives the same.
    hz2 = propagate(X, z_hat, P_prior, Q, SENSOR)
    g2 = trace_gradient(hz2, z_hat, SENSOR, np.array([1.0, 0.0]))
    np.testing.assert_allclose(g2[0], grad, rtol=1e-10, atol=1e-14)
    np.testing.assert_array_equal(g2[1], 0.0)


def test_information_jacobian_matches_finite_differences():
    rng = np.random.default_rng(3)
    H, M, N = 3, 2, 2
    X, z_hat, P_prior = _random_case(rng, H, M, N)
    D = information_jacobian(propagate(X, z_hat, P_prior, Q, SENSOR), z_hat, SENSOR)
    h = 1e-6
    E = np.eye(X.size).reshape(-1, *X.shape) * h
    Yp = propagate(X[None] + E, z_hat, P_prior, Q, SENSOR).Y
    Ym = propagate(X[None] - E, z_hat, P_prior, Q, SENSOR).Y
    fd = (Yp - Ym) / (2 * h)  # (coordinate (s, i, k), h, j, a, b)
    got = D.transpose(1, 2, 6, 0, 3, 4, 5).reshape(fd.shape)
    np.testing.assert_allclose(got, fd, rtol=1e-5, atol=1e-7)
    assert np.all(D[0, 1:] == 0) and np.all(D[1, 2:] == 0)  # no effect of later stages


def test_control_map_and_entry_jacobian_follow_the_dynamics():
    rng = np.random.default_rng(4)
    H, M, N = 3, 2, 2
    Phi, Lam = np.array([[1.0, 0.1], [0.0, 0.9]]), np.array([[0.75, 0.0], [0.2, 0.6]])
    x0 = rng.uniform(-2, 2, (M, 2))
    z_hat, P_prior = _random_case(rng, 1, 1, N)[1:]

    def path(U):
        X, x = [], x0
        for h in range(H):
            x = x @ Phi.T + U[..., h, :, :] @ Lam.T
            X.append(x)
        return np.stack(X, axis=-3)

    B = control_map(H, M, Phi, Lam)
    U, dU = rng.uniform(-0.3, 0.3, (2, H, M, 2))
    np.testing.assert_allclose((path(U + dU) - path(U)).ravel(), B @ dU.ravel(), atol=1e-14)
    Yk, G = information_linearization(
        propagate(path(U), z_hat, P_prior, Q, SENSOR), z_hat, SENSOR, B
    )

    def entries(U):
        Y = propagate(path(U), z_hat, P_prior, Q, SENSOR).Y
        return np.stack([Y[..., 0, 0], Y[..., 0, 1], Y[..., 1, 1]], axis=-1).reshape(
            *U.shape[:-3], H, 3 * N
        )

    np.testing.assert_allclose(Yk, entries(U), rtol=1e-14)
    h = 1e-6
    E = np.eye(U.size).reshape(-1, *U.shape) * h
    fd = (entries(U[None] + E) - entries(U[None] - E)) / (2 * h)
    np.testing.assert_allclose(G, np.moveaxis(fd, 0, -1), rtol=1e-5, atol=1e-7)


# -- the formulation ------------------------------------------------------------------


@pytest.mark.parametrize("surrogate", ["linear", "information"])
@pytest.mark.parametrize("curvature", ["hessian", "none"])
def test_horizon_one_reproduces_paper_baseline(surrogate, curvature):
    sc = _bench_like()
    kw = {"surrogate": surrogate, "curvature": curvature}
    base = sd.Planner(sc, **kw)
    multi = sd.Planner(sc, formulation="multi-step", horizon=1, **kw)
    for x, z, P in _feasible_states(sc, 4):
        a, b = base.plan(x, z, P), multi.plan(x, z, P)
        # H = 1 builds the baseline's problem with the same data: the same computation, so
        # equal to rounding (no solver tolerance enters).
        np.testing.assert_allclose(b.u, a.u, atol=1e-6)
        assert b.objective == pytest.approx(a.objective, rel=1e-9)
        assert b.plan.shape == (1, sc.M, 2) and b.status == a.status


@pytest.mark.parametrize("surrogate", ["linear", "information"])
def test_model_at_zero_step_equals_the_true_merit(surrogate):
    sc = _bench_like()
    x, z, P = _feasible_states(sc, 1)[0]
    planner = sd.Planner(sc, formulation="multi-step", surrogate=surrogate, curvature="none")
    form, model = planner.formulation, planner.model
    state = sd.StepState.from_arrays(sc, x, z, P)
    u = np.full((form.horizon * sc.M, 2), 0.05)
    ev = form.evaluate(state, u)
    model.load(form.linearize(state, u, ev))
    values = {"du": 0.0, "x_plan": model.block(Dynamics).x_base.value, "slack": ev.violation}
    if surrogate == "information":
        values["y_info"] = model.block(InformationTrace).Yk.value
    for var in model.problem.variables():
        var.value = np.broadcast_to(values[var.name()], var.shape)
    model.penalty.value = 1e3
    assert model.problem.objective.value == pytest.approx(ev.merit(1e3), rel=1e-12)


def test_stage_weights_and_true_objective():
    sc = _bench_like()
    state = sd.StepState.from_arrays(sc, *_feasible_states(sc, 1)[0])
    U = np.random.default_rng(5).uniform(-0.3, 0.3, (4, sc.M, 2))
    X = np.cumsum(U @ sc.dynamics.Lambda.T, axis=0) + state.x
    traces = propagate(X, state.z_hat, state.P_prior, Q, sc.sensor).trace
    efforts = np.linalg.norm(U, axis=-1).sum(axis=-1)
    w1, w2 = sc.weights.trace, sc.weights.effort
    for kw, c, e in [
        ({}, np.ones(4), np.ones(4)),
        ({"stage_cost": "terminal"}, np.array([0, 0, 0, 1.0]), np.ones(4)),
        ({"discount": 0.5}, 0.5 ** np.arange(4), 0.5 ** np.arange(4)),
    ]:
        form = sd.Planner(sc, formulation="multi-step", horizon=4, **kw).formulation
        np.testing.assert_allclose(form.stage_weights(), (c, e))
        expected = w1 * traces @ c + w2 * efforts @ e
        assert form.evaluate(state, U).objective == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("curvature", ["stage", "hessian"])
@pytest.mark.parametrize("stage_cost", ["sum", "terminal"])
@pytest.mark.parametrize("surrogate", ["linear", "information"])
def test_reaches_the_optimum_of_the_horizon_problem(stage_cost, surrogate, curvature):
    """No zones and a smooth (squared) effort: the SCP plan is a minimiser of the true
    horizon objective, as L-BFGS-B with the analytic gradient finds it."""
    sc = make_scenario(
        robots={"start": [[-1.0, 0.3], [0.8, -0.6]]},
        weights={"effort": 0.05},
        targets=[
            {"start": t, "motion": "constant-velocity", "velocity": [0, 0]}
            for t in ([0.4, 0.9], [-0.7, -1.0])
        ],
    )
    P = identity_covariances(2, 0.6)
    planner = sd.Planner(
        sc,
        formulation="multi-step",
        effort="squared",
        stage_cost=stage_cost,
        surrogate=surrogate,
        curvature=curvature,
    )
    step = planner.plan(sc.robots.start, sc.target_positions(0), P)
    form = planner.formulation
    B = form.B
    state = sd.StepState.from_arrays(sc, sc.robots.start, sc.target_positions(0), P)
    c = form.stage_weights()[0]

    def fun(v):
        ev = form.evaluate(state, v)
        g = trace_gradient(ev.horizon, state.z_hat, sc.sensor, c).ravel() @ B
        return ev.objective, sc.weights.trace * g + 2 * sc.weights.effort * v

    ref = scipy.optimize.minimize(
        fun,
        np.zeros(12),
        jac=True,
        method="L-BFGS-B",
        bounds=[(-0.3, 0.3)] * 12,
        options={"ftol": 1e-15, "gtol": 1e-12},
    )
    assert step.status == "optimal"
    own = form.evaluate(state, step.plan).objective
    # Within the SCP's own stopping bound of the optimum L-BFGS-B finds (tests/tolerances.py).
    rtol, atol = scp_value_tol()
    assert own == pytest.approx(ref.fun, rel=rtol, abs=atol)
    assert own <= ref.fun + atol + rtol * abs(ref.fun)
    np.testing.assert_allclose(step.u, step.plan[0])


@pytest.mark.parametrize("surrogate", ["linear", "information"])
def test_agrees_with_reference_nlp_when_no_constraint_is_active(surrogate):
    """H = 1 is the NLP reference-nlp solves (multi-step's longer horizons optimise a
    different objective; their optimality is checked against L-BFGS-B above)."""
    pytest.importorskip("casadi")
    sc = sd.load_scenario("paper-sensing-1")
    args = (sc.robots.start, sc.target_positions(0), identity_covariances(sc.N))
    ref = sd.Planner(sc, formulation="reference-nlp").plan(*args)
    # One interior optimum, two methods: SCP stopped 1000x tighter than its default against
    # IPOPT at its tol (tests/tolerances.py).
    tight = tightened_scp()
    step = sd.Planner(sc, formulation="multi-step", horizon=1, surrogate=surrogate, **tight).plan(
        *args
    )
    assert ref.status == step.status == "optimal" and step.violation == 0
    rtol, atol = scp_vs_ipopt_tol(sd.SCPSettings(**tight))
    assert step.objective == pytest.approx(ref.objective, rel=rtol, abs=atol)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(feasible_instances())
def test_conservative_exact_risk_below_eps_at_every_stage(inst):
    """From a feasible start every planned position x_{t+1} … x_{t+H} has exact risk ≤ ε:
    each stage's restriction is conservative at that stage's iterate."""
    if inst is None:
        return
    sc, z_hat, P = inst
    step = sd.Planner(sc, formulation="multi-step").plan(sc.robots.start, z_hat, P)
    assert step.status in ("optimal", "max_iterations", "radius_min")
    X = np.cumsum(step.plan @ sc.dynamics.Lambda.T, axis=0) + sc.robots.start
    np.testing.assert_allclose(X[0], step.x_next)
    for x in X:
        for z in sc.sensing_zones:
            assert np.all(risk.sensing_probability(x, z.mean, z.cov, z.radius) <= z.eps + 1e-9)
        for z in sc.comm_zones:
            p = risk.jamming_probability(x, z.mean, z.cov, z.delta, sc.robots.comm_range)
            assert np.all(p <= z.eps + 1e-9)


@pytest.mark.parametrize("surrogate", ["linear", "information"])
def test_is_dpp_and_built_once(surrogate, monkeypatch):
    from scp_dzone.formulations.multi_step import MultiStep

    builds = []
    original = MultiStep.build
    monkeypatch.setattr(
        MultiStep, "build", lambda self, sc: builds.append(sc.name) or original(self, sc)
    )
    sc = _bench_like()
    planner = sd.Planner(sc, formulation="multi-step", surrogate=surrogate)
    assert planner.model.problem.is_dpp()
    model = planner.model
    for x, z, P in _feasible_states(sc, 2):
        step = planner.plan(x, z, P)
        assert step.status in ("optimal", "max_iterations", "radius_min")
    assert planner.model is model and len(builds) == 1


def test_plan_record_and_accepted_steps_decrease_the_merit():
    sc = _bench_like()
    x, z, P = _feasible_states(sc, 1)[0]
    step = sd.Planner(sc, formulation="multi-step", horizon=3).plan(x, z, P)
    assert step.plan.shape == (3, sc.M, 2)
    np.testing.assert_array_equal(step.u, step.plan[0])
    assert np.all(np.abs(step.plan) <= sc.robots.u_max + 1e-9)
    state = sd.StepState.from_arrays(sc, x, z, P)
    assert step.objective == pytest.approx(paper_objective(sc, state, step.u))
    h = step.history
    assert len(h) == step.iterations >= 1
    acc = h[h.accepted.astype(bool)]
    assert (acc.actual >= 0).all() and (acc.rho >= 0).all()
    assert np.all(np.diff(h.merit.to_numpy()) <= 1e-12)


def test_receding_horizon_warm_start_uses_the_shifted_plan_only_when_feasible():
    sc = _bench_like()
    planner = sd.Planner(sc, formulation="multi-step", horizon=3)
    form = planner.formulation
    x, z, P = _feasible_states(sc, 1)[0]
    first = planner.plan(x, z, P)
    state = sd.StepState.from_arrays(sc, first.x_next, z, P)
    shifted = np.concatenate([first.plan[1:], np.zeros((1, sc.M, 2))]).reshape(-1, 2)
    np.testing.assert_array_equal(form.initial_iterate(state, first), shifted)
    second = planner.plan(first.x_next, z, P)  # the planner passes its previous step
    assert second.scp.initial.objective == pytest.approx(form.evaluate(state, shifted).objective)
    assert second.scp.initial.total_violation == 0
    # A plan that drives a robot into a zone is not reused: start from u = 0.
    zone = sc.sensing_zones[0]
    for angle in np.linspace(0, 2 * np.pi, 16, endpoint=False):
        away = np.array([np.cos(angle), np.sin(angle)])
        x_near = x.copy()
        x_near[0] = zone.mean + 1.2 * away  # just outside the zone's risk boundary
        if not escape_control(sc, x_near)[1].any():
            break
    toward = np.zeros((3, sc.M, 2))
    toward[:, 0] = -sc.robots.u_max * away / np.abs(away).max()
    here = sd.StepState.from_arrays(sc, x_near, z, P)
    assert form.evaluate(here, np.zeros((3, sc.M, 2))).total_violation == 0
    assert form.evaluate(here, np.concatenate([toward[1:], 0 * toward[:1]])).total_violation > 0
    prev = types.SimpleNamespace(plan=toward)
    np.testing.assert_array_equal(form.initial_iterate(here, prev), 0.0)
    np.testing.assert_array_equal(form.initial_iterate(here, None), 0.0)
    # Fallbacks keep the (H, M, 2) plan: the control, then zeros.
    it = form.stages(form.iterate_from_control(np.ones((sc.M, 2))))
    assert it.shape == (3, sc.M, 2) and np.all(it[1:] == 0)
    np.testing.assert_array_equal(form.control(it), 1.0)


@pytest.mark.parametrize("surrogate", ["linear", "information"])
def test_fast_resolve_matches_problem_solve(surrogate):
    sc = _bench_like()
    fast = sd.Planner(sc, formulation="multi-step", surrogate=surrogate)
    slow = sd.Planner(sc, formulation="multi-step", surrogate=surrogate, fast_resolve=False)
    for x, z, P in _feasible_states(sc, 2):
        a, b = fast.plan(x, z, P), slow.plan(x, z, P)
        rtol, atol = scp_value_tol()  # one SCP on two solve paths (tests/tolerances.py)
        assert a.objective == pytest.approx(b.objective, rel=rtol, abs=atol)
    assert fast.model.data["resolver_strict"] is not None  # the fast path ran, not a fallback


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("horizon", 0),
        ("horizon", 2.0),
        ("horizon", True),
        ("stage_cost", "last"),
        ("discount", 0.0),
        ("discount", 1.5),
        ("surrogate", "quadratic"),
        ("information_cone", "lmi"),
        ("curvature", "auto"),
    ],
)
def test_bad_settings_are_one_line_errors(key, value):
    with pytest.raises(sd.SettingsError, match=key):
        sd.Planner("paper-mixed", formulation="multi-step", **{key: value})


def _linearised_horizon(H=3, seed=0, **kw):
    """A multi-step planner with its model loaded at a random iterate of a bench state."""
    sc = bench_scenario()
    x, z, P = feasible_states(sc, 1, seed=seed)[0]
    planner = sd.Planner(sc, formulation="multi-step", horizon=H, **kw)
    form = planner.formulation
    state = sd.StepState.from_arrays(sc, x, z, P)
    u = np.random.default_rng(seed).uniform(-0.2, 0.2, (H * sc.M, 2))
    ev = form.evaluate(state, u)
    lin = form.linearize(state, u, ev)
    planner.model.load(lin)
    return planner, state, u, ev, lin


def _stage_hessian(planner, state, ev):
    """w1 · the trace term's Hessian w.r.t. the positions, by central differences of its
    gradient (``curvature="stage"`` takes its diagonal blocks analytically, by the
    second-order adjoint: agreement to the differences' O(h²) error)."""
    sc, c = planner.scenario, planner.formulation.stage_weights()[0]
    Hx = gradient_and_hessian(
        lambda X: path_gradient(X, state.z_hat, state.P_prior, Q, sc.sensor, c),
        ev.horizon.X,
    )[1]
    return sc.weights.trace * Hx


@pytest.mark.parametrize(
    ("H", "seed", "c"),
    [(2, 0, [1.0, 1.0]), (4, 1, [0.9**h for h in range(4)]), (5, 2, [0.0, 0.0, 0.0, 0.0, 1.0])],
)
def test_stage_hessians_match_differences_of_the_gradient(H, seed, c):
    """horizon.stage_hessians (second-order adjoint) against central differences of the
    horizon's analytic gradient, stage block by stage block, for equal, discounted and
    terminal-only stage weights; its gradient is trace_gradient's."""
    planner, state, _u, ev, _lin = _linearised_horizon(H=H, seed=seed)
    sc, c = planner.scenario, np.asarray(c)
    hz = ev.horizon
    grad, blocks = stage_hessians(hz, state.z_hat, sc.sensor, c)
    gX, Hx = gradient_and_hessian(
        lambda X: path_gradient(X, state.z_hat, state.P_prior, Q, sc.sensor, c), hz.X
    )
    np.testing.assert_allclose(grad, gX, rtol=1e-10, atol=1e-14)
    k = 2 * sc.M
    for h in range(H):
        ref = Hx[h * k : (h + 1) * k, h * k : (h + 1) * k]
        assert np.abs(blocks[h] - ref).max() <= 1e-7 * np.abs(Hx).max() + 1e-12


def test_stage_curvature_is_the_psd_part_of_every_stage_block():
    """curvature="stage": L_hᵀL_h is the PSD part of stage h's diagonal block of the trace
    Hessian w.r.t. the positions (negative eigenvalues clipped, the rest kept)."""
    planner, state, _u, ev, _lin = _linearised_horizon(H=3, seed=2)
    block = planner.model.block(StageCurvature)
    Hx = _stage_hessian(planner, state, ev)
    k = 2 * planner.scenario.M
    clipped = 0
    for h, Lh in enumerate(block.L):
        lam, V = np.linalg.eigh(Hx[h * k : (h + 1) * k, h * k : (h + 1) * k])
        clipped += int(np.sum(lam < -1e-6))
        expected = (V * np.clip(lam, 0, None)) @ V.T
        np.testing.assert_allclose(Lh.value.T @ Lh.value, expected, atol=1e-8 * np.abs(lam).max())
    assert clipped  # the trace is not convex here, so the clipping is exercised


def test_stage_curvature_term_is_the_hessian_the_decrement_reads():
    """The cone program's term at a step Δu (positions moved by the dynamics) equals
    ½ Δuᵀ H Δu with H what the block reports to the Newton decrement (``local``)."""
    planner, _state, u, _ev, lin = _linearised_horizon(H=4, seed=3)
    model, form = planner.model, planner.formulation
    block = model.block(StageCurvature)
    Hu = block.local(lin)[1]
    assert np.linalg.eigvalsh(Hu).min() >= -1e-10 * np.abs(Hu).max()
    rng = np.random.default_rng(0)
    for _ in range(3):
        du = rng.normal(0, 0.1, u.shape)
        model.du.value = du
        model.block(Dynamics).x.value = lin.positions + (form.B @ du.ravel()).reshape(du.shape)
        assert block.term.value == pytest.approx(0.5 * du.ravel() @ Hu @ du.ravel(), rel=1e-10)


def test_stage_curvature_makes_a_sparser_cone_program_than_the_dense_factor():
    """H = 4, 3 robots: the per-stage factors are H blocks of (2M)² in the constraint matrix,
    the dense factor one (2HM)² block; every other block of the model is the same."""
    nnz = {}
    for curvature in ("stage", "hessian"):
        planner, *_ = _linearised_horizon(H=4, seed=3, curvature=curvature)
        data = planner.model.strict.get_problem_data("CLARABEL")[0]
        nnz[curvature] = data["A"].nnz
    H, k = 4, 2 * 3
    assert nnz["hessian"] - nnz["stage"] == (H * k) ** 2 - H * k * k
