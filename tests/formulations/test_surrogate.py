"""The information-matrix surrogate (``surrogate="information"``): exact at the iterate,
first-order consistent with the linear surrogate, its own curvature, both cone forms, both
solve paths, the reference optimum, and conservativeness."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings

import scp_dzone as sd
from scp_dzone import risk
from scp_dzone.engine.blocks import Curvature, InformationTrace, LinearTrace, StageCurvature
from scp_dzone.formulations.curvature import gradient_and_hessian
from scp_dzone.formulations.horizon import (
    information_linearization,
    information_model_hessian,
    path_gradient,
)
from scp_dzone.testing.instances import bench_scenario as _bench_like
from scp_dzone.testing.instances import feasible_instances, identity_covariances, make_scenario
from scp_dzone.testing.instances import feasible_states as _feasible_states
from tests.tolerances import (
    clarabel_value_tol,
    scp_value_tol,
    scp_vs_ipopt_tol,
    step_bound,
    tightened_clarabel,
    tightened_scp,
    value_bound,
    with_options,
)


def _linearised(formulation="paper-baseline", seed=0, **kw):
    """A planner, its state and an iterate with the model's parameters set there."""
    sc = _bench_like()
    x, z, P = _feasible_states(sc, 1, seed=seed)[0]
    planner = sd.Planner(sc, formulation=formulation, **kw)
    form, model = planner.formulation, planner.model
    state = sd.StepState.from_arrays(sc, x, z, P)
    u = np.random.default_rng(seed).uniform(-0.1, 0.1, (form.horizon * sc.M, 2))
    ev = form.evaluate(state, u)
    model.load(form.linearize(state, u, ev))
    return planner, state, u, ev


def _curvature_hessian(planner):
    """The curvature term's Hessian w.r.t. Δu, from the loaded parameters: LᵀL for
    ``Curvature``, Bᵀ diag_h(L_hᵀL_h) B for ``StageCurvature`` (positions x = x^k + BΔu)."""
    model = planner.model
    dense = model.block(Curvature)
    if dense is not None:
        return dense.L.value.T @ dense.L.value
    Ls = [L.value for L in model.block(StageCurvature).L]
    k = Ls[0].shape[0]
    Hx = np.zeros((k * len(Ls), k * len(Ls)))
    for h, Lh in enumerate(Ls):
        Hx[h * k : (h + 1) * k, h * k : (h + 1) * k] = Lh.T @ Lh
    B = planner.formulation.B
    return B.T @ Hx @ B


def _trace_model(model, c, w1):
    """The information model's trace term as a function of Δu (numpy, from the parameters)."""
    info = model.block(InformationTrace)
    Yk, G = info.Yk.value, dict((h, Gh.value) for h, Gh in info.G)

    def value(du):
        total = 0.0
        for h, Gh in G.items():
            y = (Yk[h] + Gh @ du.ravel()[: Gh.shape[1]]).reshape(-1, 3)
            total += c[h] * np.sum((y[:, 0] + y[:, 2]) / (y[:, 0] * y[:, 2] - y[:, 1] ** 2))
        return w1 * total

    return value


@pytest.mark.parametrize(("formulation", "horizon"), [("paper-baseline", 1), ("multi-step", 3)])
def test_information_model_is_exact_and_first_order_consistent(formulation, horizon):
    """At Δu = 0 the model's trace equals w1·Σ c_h Tr(P_h), and its gradient equals the
    linear surrogate's: the linearised information matrices carry the chain rule exactly."""
    kw = {} if formulation == "paper-baseline" else {"horizon": horizon}
    info, _, u, _ = _linearised(formulation, surrogate="information", **kw)
    lin = _linearised(formulation, surrogate="linear", **kw)[0]
    sc, form = info.scenario, info.formulation
    c = form.stage_weights()[0]
    model = _trace_model(info.model, c, sc.weights.trace)
    p_lin = lin.model.block(LinearTrace)
    assert model(np.zeros_like(u)) == pytest.approx(p_lin.f.value, rel=1e-13)
    h = 1e-6
    E = np.eye(u.size).reshape(-1, *u.shape) * h
    fd = np.array([(model(e) - model(-e)) / (2 * h) for e in E])
    np.testing.assert_allclose(fd, p_lin.g.value.ravel(), rtol=1e-6, atol=1e-9)


def test_information_model_hessian_matches_finite_differences():
    planner, _, u, ev = _linearised("multi-step", horizon=2, surrogate="information")
    form, info = planner.formulation, planner.model.block(InformationTrace)
    c = form.stage_weights()[0]
    model = _trace_model(planner.model, c, 1.0)
    G = np.zeros((2, info.Yk.shape[1], u.size))
    for h, Gh in info.G:
        G[h, :, : Gh.shape[1]] = Gh.value
    H = information_model_hessian(ev.horizon, G, c)
    e, n = 1e-4, u.size
    steps = np.eye(n).reshape(n, *u.shape) * e
    fd = np.array(
        [
            [
                (model(a + b) - model(a - b) - model(b - a) + model(-a - b)) / (4 * e * e)
                for b in steps
            ]
            for a in steps
        ]
    )
    np.testing.assert_allclose(H, fd, rtol=1e-4, atol=1e-5)


def test_curvature_correction_makes_the_model_at_least_as_curved_as_the_trace():
    """curvature="hessian" adds the PSD part of (true − model) Hessian: model + LᵀL ⪰ true."""
    planner, state, u, ev = _linearised(
        "multi-step", horizon=2, surrogate="information", curvature="hessian"
    )
    sc, model = planner.scenario, planner.model
    info = model.block(InformationTrace)
    c = planner.formulation.stage_weights()[0]
    G = np.zeros((2, info.Yk.shape[1], u.size))
    for h, Gh in info.G:
        G[h, :, : Gh.shape[1]] = Gh.value
    model_h = sc.weights.trace * information_model_hessian(ev.horizon, G, c)
    Hx = gradient_and_hessian(
        lambda X: path_gradient(X, state.z_hat, state.P_prior, 0.05, sc.sensor, c),
        ev.horizon.X,
    )[1]
    B = planner.formulation.B
    true_h = sc.weights.trace * B.T @ Hx @ B
    assert np.linalg.eigvalsh(true_h).min() < -1e-3  # the trace is not convex here
    L = model.block(Curvature).L.value
    assert np.linalg.eigvalsh(model_h + L.T @ L - true_h).min() >= -1e-7
    assert np.linalg.eigvalsh(model_h).min() >= -1e-9  # convex by itself (tr_inv)


def test_stage_curvature_correction_makes_each_stage_at_least_as_curved_as_the_trace():
    """curvature="stage" with the information model: per stage, w.r.t. the positions, the
    model's own Hessian plus L_hᵀL_h ⪰ the trace's (the PSD part of what the model lacks)."""
    H = 3
    planner, state, u, ev = _linearised("multi-step", horizon=H, surrogate="information")
    sc, model = planner.scenario, planner.model
    c = planner.formulation.stage_weights()[0]
    Gx = information_linearization(ev.horizon, state.z_hat, sc.sensor, None)[1]
    model_h = sc.weights.trace * information_model_hessian(ev.horizon, Gx, c)
    Hx = (
        sc.weights.trace
        * gradient_and_hessian(
            lambda X: path_gradient(X, state.z_hat, state.P_prior, 0.05, sc.sensor, c),
            ev.horizon.X,
            # as the stage factors take it (accuracy: tests/engine/test_convergence.py)
            central=False,
        )[1]
    )
    # The model's Hessian w.r.t. the positions is its Hessian w.r.t. the controls through B.
    B = planner.formulation.B
    info = model.block(InformationTrace)
    G = np.zeros((H, info.Yk.shape[1], u.size))
    for h, Gh in info.G:
        G[h, :, : Gh.shape[1]] = Gh.value
    np.testing.assert_allclose(
        B.T @ model_h @ B,
        sc.weights.trace * information_model_hessian(ev.horizon, G, c),
        rtol=1e-9,
        atol=1e-12,
    )
    k = 2 * sc.M
    worst, clipped = np.inf, np.inf
    for h, Lh in enumerate(model.block(StageCurvature).L):
        s = slice(h * k, (h + 1) * k)
        gap = model_h[s, s] + Lh.value.T @ Lh.value - Hx[s, s]
        worst = min(worst, np.linalg.eigvalsh(gap).min())
        clipped = min(clipped, np.linalg.eigvalsh(Hx[s, s] - model_h[s, s]).min())
    assert worst >= -1e-7
    assert clipped < -1e-3  # some stage's correction was clipped


@pytest.mark.parametrize("horizon", [1, 3])
def test_psd_and_soc_forms_are_the_same_model(horizon):
    # Two conic forms of one model: their optimal values agree to what Clarabel's stopping
    # rule guarantees (tests/tolerances.py). At the default 1e-8 that bound is barely above
    # the differences seen across machines, so both are solved 100x tighter.
    options = tightened_clarabel()
    steps = []
    for cone in ("psd", "soc"):
        planner, *_ = _linearised(
            "multi-step", horizon=horizon, surrogate="information", information_cone=cone
        )
        planner.model.set_radius(0.2)
        planner.model.penalty.value = 1e3
        problem = planner.model.problem
        problem.solve(solver="CLARABEL", **options)
        assert problem.status == "optimal"  # full accuracy, not the reduced "AlmostSolved"
        steps.append((float(problem.value), np.array(planner.model.du.value)))
    (v_psd, du_psd), (v_soc, du_soc) = steps
    tight = with_options(options)
    assert abs(v_psd - v_soc) <= value_bound(v_psd, tight)
    # The step is fixed only through the model's curvature μ (quadratic growth): the trace
    # model's Hessian plus the curvature term LᵀL, by finite differences of the numpy model
    # (the effort and the constraints only add convexity).
    c = planner.formulation.stage_weights()[0]
    trace = _trace_model(planner.model, c, planner.scenario.weights.trace)
    n, e = du_psd.size, 1e-4
    E = np.eye(n).reshape(n, *du_psd.shape) * e
    H = np.array(
        [
            [
                (
                    trace(du_psd + a + b)
                    - trace(du_psd + a - b)
                    - trace(du_psd - a + b)
                    + trace(du_psd - a - b)
                )
                / (4 * e * e)
                for b in E
            ]
            for a in E
        ]
    )
    mu = np.linalg.eigvalsh(H + _curvature_hessian(planner)).min()
    assert mu > 0
    np.testing.assert_allclose(du_psd, du_soc, atol=step_bound(v_psd, mu, tight))


@pytest.mark.parametrize("cone", ["psd", "soc"])
def test_fast_resolve_matches_problem_solve_for_the_cone_program(cone):
    sc = _bench_like()
    kw = {"surrogate": "information", "information_cone": cone}
    fast, slow = sd.Planner(sc, **kw), sd.Planner(sc, fast_resolve=False, **kw)
    for x, z, P in _feasible_states(sc, 3):
        a, b = fast.plan(x, z, P), slow.plan(x, z, P)
        # The first convex solve is the same problem on both paths (Clarabel's bound); the
        # SCP ends agree to the SCP's tolerance (a flat direction lets u differ by more).
        rtol, atol = clarabel_value_tol()
        first = a.history.model_value[0]
        assert first == pytest.approx(b.history.model_value[0], rel=rtol, abs=atol)
        rtol, atol = scp_value_tol()
        assert a.objective == pytest.approx(b.objective, rel=rtol, abs=atol)
    resolver = fast.model.data["resolver_strict"]  # feasible states: the strict twin
    assert resolver is not None  # Clarabel's PSD cones on the fast path
    if cone == "psd":
        assert resolver.cones[-1].__class__.__name__ == "PSDTriangleConeT"


def test_information_surrogate_is_dpp_built_once_and_a_cone_program():
    sc = sd.load_scenario("paper-mixed")
    planner = sd.Planner(sc, surrogate="information", effort="squared")
    assert planner.model.problem.is_dpp()
    assert planner.model.solvers == ("CLARABEL",)  # not a QP, whatever the effort
    model = planner.model
    P = identity_covariances(sc.N)
    first = planner.plan(sc.robots.start, sc.target_positions(0), P)
    planner.plan(first.x_next, sc.target_positions(1), P)
    assert planner.model is model
    assert first.status == "optimal" and first.solvers == ["CLARABEL"]
    h = first.history
    assert len(h) == first.iterations and np.all(np.diff(h.merit.to_numpy()) <= 1e-12)


def test_information_surrogate_agrees_with_reference_nlp_when_no_constraint_is_active():
    pytest.importorskip("casadi")
    sc = sd.load_scenario("paper-sensing-1")
    args = (sc.robots.start, sc.target_positions(0), identity_covariances(sc.N))
    ref = sd.Planner(sc, formulation="reference-nlp").plan(*args)
    # One interior optimum, two methods: SCP stopped 1000x tighter than its default against
    # IPOPT at its tol (tests/tolerances.py).
    tight = tightened_scp()
    step = sd.Planner(sc, surrogate="information", **tight).plan(*args)
    assert ref.status == step.status == "optimal" and step.violation == 0
    rtol, atol = scp_vs_ipopt_tol(sd.SCPSettings(**tight))
    assert step.objective == pytest.approx(ref.objective, rel=rtol, abs=atol)


@pytest.mark.parametrize("curvature", ["hessian", "none"])
def test_both_surrogates_reach_the_same_interior_optimum(curvature):
    sc = make_scenario(
        robots={"start": [[0.0, 0.0]]},
        weights={"effort": 0.02},
        targets=[
            {"start": t, "motion": "constant-velocity", "velocity": [0, 0]}
            for t in ([0.15, 0.0], [-0.3, 0.2])
        ],
    )
    args = (sc.robots.start, sc.target_positions(0), identity_covariances(sc.N))
    a = sd.Planner(sc).plan(*args)
    b = sd.Planner(sc, surrogate="information", curvature=curvature, max_iterations=100).plan(*args)
    assert b.status == "optimal"
    rtol, atol = scp_value_tol()  # two SCP runs to one interior optimum
    assert b.objective == pytest.approx(a.objective, rel=rtol, abs=atol)
    np.testing.assert_allclose(b.u, a.u, atol=1e-3)


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(feasible_instances())
def test_conservative_exact_risk_below_eps_after_plan(inst):
    """The trace model does not touch the restriction: exact risk ≤ ε after the plan."""
    sc, z_hat, P = inst
    step = sd.Planner(sc, surrogate="information").plan(sc.robots.start, z_hat, P)
    assert step.status in ("optimal", "max_iterations", "radius_min")
    for z in sc.sensing_zones:
        p = risk.sensing_probability(step.x_next, z.mean, z.cov, z.radius)
        assert np.all(p <= z.eps + 1e-9)
    for z in sc.comm_zones:
        p = risk.jamming_probability(step.x_next, z.mean, z.cov, z.delta, sc.robots.comm_range)
        assert np.all(p <= z.eps + 1e-9)
