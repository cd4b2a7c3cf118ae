"""The SCP engine's convergence machinery: the Newton-decrement test and the split
curvature factor."""

from __future__ import annotations

import types

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import scp_dzone as sd
from scp_dzone.engine import scp
from scp_dzone.engine.blocks import (
    Curvature,
    Dynamics,
    Effort,
    LinearTrace,
    ModelBuilder,
    TraceLinearization,
    TrustRegion,
)
from scp_dzone.engine.decrement import newton_decrement
from scp_dzone.formulations.curvature import (
    gradient_and_hessian,
    psd_factor,
    psd_factor_2x2,
    split_psd_factor,
)
from scp_dzone.formulations.tracking import TrackingLinearization
from scp_dzone.problem.step import StepState
from scp_dzone.testing.instances import (
    bench_scenario,
    exact_risk_excess,
    feasible_states,
    identity_covariances,
    make_scenario,
    random_instance,
)
from tests.tolerances import scp_value_tol, tightened_scp, value_bound


def _quadratic_model(n_u: int, u_max: float):
    mb = ModelBuilder(n_u)
    dyn = Dynamics(mb, H=1, M=n_u, Phi=np.eye(2), Lam=0.75 * np.eye(2))
    TrustRegion(mb, u_max=u_max)
    LinearTrace(mb)
    Effort(mb, dyn.u, w2=0.05, c=[1.0], M=n_u, kind="squared")
    Curvature(mb)
    return mb.build()


@pytest.mark.parametrize("seed", range(4))
def test_newton_decrement_is_the_predicted_decrease_of_a_quadratic_model(seed):
    """With the squared effort the model is exactly quadratic; where its minimiser lies
    inside the box and the trust region, δ is the decrease the solve predicts."""
    rng = np.random.default_rng(seed)
    n_u, u_max = 3, 0.3
    model = _quadratic_model(n_u, u_max)
    A = rng.normal(size=(2 * n_u, 2 * n_u))
    L = 0.3 * A + 2.0 * np.eye(2 * n_u)  # well conditioned: the minimiser is a small step
    u_k = rng.uniform(-0.1, 0.1, (n_u, 2))
    g = 0.05 * rng.normal(size=(n_u, 2))
    trace = TraceLinearization(f=1.0, g=g, L=L)
    lin = TrackingLinearization(iterate=u_k, positions=np.zeros_like(u_k), trace=trace)
    model.load(lin)
    model.set_radius(2 * u_max)
    model.penalty.value = 1e3
    sol = scp.solve_once(model, "CLARABEL")
    assert sol.usable
    merit0 = 1.0 + 0.05 * float(np.sum(u_k**2))
    predicted = merit0 - sol.value
    step = np.max(np.abs(sol.du))
    assert step < 0.1 and np.max(np.abs(u_k + sol.du)) < u_max  # interior minimiser
    delta = newton_decrement(model.blocks, lin, u_max)
    # δ is exact for this model; the solve's value is within Clarabel's bound of the optimum.
    assert delta == pytest.approx(predicted, abs=value_bound(merit0))


def test_newton_decrement_declines_where_it_cannot_say():
    """A robot at u_i = 0 (the norm's kink) or a block without ``local``: no estimate."""
    sc = bench_scenario()
    planner = sd.Planner(sc)
    x, z, P = feasible_states(sc, 1)[0]
    state = StepState.from_arrays(sc, x, z, P)
    form, model = planner.formulation, planner.model
    u0 = np.zeros((sc.M, 2))
    lin = form.linearize(state, u0, form.evaluate(state, u0))
    model.load(lin)
    assert newton_decrement(model.blocks, lin, sc.robots.u_max) is None
    assert newton_decrement((*model.blocks, object()), lin, sc.robots.u_max) is None


def test_newton_decrement_declines_on_a_nearly_singular_hessian():
    """A flat direction (the fuzzer found an effort weight of 5e-324) makes K⁻¹r overflow:
    the test must decline (a confirming solve follows), not warn or return inf."""

    class Flat:
        def local(self, lin):
            return np.ones((1, 2)), 1e-310 * np.eye(2)

    lin = types.SimpleNamespace(iterate=np.zeros((1, 2)))
    assert newton_decrement((Flat(),), lin, 1.0) is None


@pytest.mark.parametrize("seed", range(12))
def test_a_plan_stopped_by_the_newton_test_would_be_confirmed_by_a_solve(seed):
    """Where the engine stops on δ ≤ tol, one more convex solve at the final iterate (what
    the engine did before) predicts a decrease below the same tolerance, up to the solver's
    gap; and the plan's objective is that of the always-confirming engine within it."""
    inst = random_instance(np.random.default_rng(seed))
    if inst is None:
        pytest.skip("no feasible instance for this seed")  # the generator's own rejection
    sc, z_hat, P = inst
    fast = sd.Planner(sc)
    slow = sd.Planner(sc, newton_test=False)
    a = fast.plan(sc.robots.start, z_hat, P)
    b = slow.plan(sc.robots.start, z_hat, P)
    tol = fast.settings.tol_decrease
    # Both runs stop where the model cannot improve the merit by more than tol: the same
    # optimum within the SCP stopping bound.
    rtol, atol = scp_value_tol()
    assert a.objective <= b.objective + atol + rtol * abs(b.objective)
    assert a.iterations <= b.iterations
    if a.scp.records and a.scp.records[-1]["accepted"] and a.scp.status == "converged":
        form, model = fast.formulation, fast.model
        state = StepState.from_arrays(sc, sc.robots.start, z_hat, P)
        ev = form.evaluate(state, a.scp.iterate, None)
        if ev.total_violation > 0:
            return
        lin = form.linearize(state, a.scp.iterate, ev)
        model.load(lin)
        model.set_radius(a.scp.records[-1]["radius"])
        sol = scp.solve_once(model, "CLARABEL")
        merit = ev.merit(fast.settings.slack_penalty)
        assert merit - sol.value <= tol * max(1.0, abs(merit)) + value_bound(merit)


@given(
    a=st.floats(-1e3, 1e3),
    b=st.floats(-1e3, 1e3),
    c=st.floats(-1e3, 1e3),
    scale=st.sampled_from([1e-8, 1.0, 1e4]),
)
def test_closed_form_2x2_factor_is_the_eigh_psd_part(a, b, c, scale):
    """psd_factor_2x2 gives the PSD part V diag(max(λ, 0)) Vᵀ of numpy.linalg.eigh."""
    H = scale * np.array([[a, b], [b, c]])
    lam, V = np.linalg.eigh(H)
    ref = (V * np.clip(lam, 0.0, None)) @ V.T
    L = psd_factor_2x2(H)
    np.testing.assert_allclose(L.T @ L, ref, rtol=0, atol=1e-12 * max(np.abs(H).max(), 1e-300))
    np.testing.assert_array_equal(psd_factor(H), L)


@pytest.mark.parametrize("seed", range(5))
def test_split_psd_factor_is_the_block_psd_part(seed):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(6, 6))
    H = A + A.T
    free = rng.random(6) < 0.5
    L = split_psd_factor(H, free)
    C = L.T @ L
    assert np.linalg.eigvalsh(C).min() >= -1e-12
    F, R = np.flatnonzero(free), np.flatnonzero(~free)
    for idx in (F, R):
        if idx.size:
            Li = psd_factor(H[np.ix_(idx, idx)])
            np.testing.assert_allclose(C[np.ix_(idx, idx)], Li.T @ Li, atol=1e-12)
    np.testing.assert_allclose(C[np.ix_(F, R)], 0.0, atol=1e-14)
    # on the free block it is the PSD part of the reduced Hessian: exact where that is PSD
    Hp = H[np.ix_(F, F)]
    lam = np.linalg.eigvalsh(Hp) if F.size else np.zeros(0)
    if lam.size and lam.min() > 0:
        np.testing.assert_allclose(C[np.ix_(F, F)], Hp, atol=1e-10)
    np.testing.assert_allclose(split_psd_factor(H, np.ones(6, bool)), psd_factor(H))


def test_guard_rows_keep_the_newton_test_and_its_answer():
    """With workspace rows (a block of their own) the test still applies where no row is
    violated, and the plan equals the always-confirming engine's within the SCP bound."""
    sc = make_scenario(
        robots={
            "start": [[0.2, 0.0], [-0.3, 0.4]],
            "u_max": 0.3,
            "workspace": [[-3.0, 3.0], [-3.0, 3.0]],
        },
        targets=[{"start": [1.5, 0.5], "motion": "constant-velocity", "velocity": [0.0, 0.0]}],
    )
    args = (sc.robots.start, sc.target_positions(0), identity_covariances(sc.N))
    # At the default tol_decrease this plan stops on its step test before a confirming
    # solve would come; 1000 times tighter, the Newton test is what ends it (from about
    # 300 times on: 100 times, the second solve's prediction already meets the tolerance).
    tight = tightened_scp(1000)
    fast, slow = sd.Planner(sc, **tight), sd.Planner(sc, newton_test=False, **tight)
    assert any(type(b).__name__ == "GuardRows" for b in fast.model.blocks)
    a, b = fast.plan(*args), slow.plan(*args)
    rtol, atol = scp_value_tol(fast.settings)
    assert a.objective <= b.objective + atol + rtol * abs(b.objective)
    assert a.iterations < b.iterations  # the confirming solve was skipped


def _closed_loop_plans(name: str, steps: int, **settings):
    """(state, plan step) of every step of a closed loop."""
    sc = sd.load_scenario(name)
    planner = sd.Planner(sc, **settings)
    plans, plan = [], planner.plan

    def recording(x, z_hat, P, **kw):
        step = plan(x, z_hat, P, **kw)
        plans.append((sd.StepState.from_arrays(sc, x, z_hat, P), step))
        return step

    planner.plan = recording
    sd.simulate(sc, steps=steps, planner=planner)
    return sc, planner, plans


def test_backtracking_takes_a_sufficient_decrease_inside_the_restriction():
    """A rejected step from a feasible iterate is shortened before re-solving: the point
    α·Δu taken decreases the true merit by at least rho1·α·predicted, and it satisfies every
    true chance constraint (it lies between two points of the convex restriction)."""
    sc, planner, plans = _closed_loop_plans("paper-comm-1", 12)
    form, s = planner.formulation, planner.settings
    taken = 0
    for state, step in plans:
        h = step.history
        for k in np.flatnonzero(h["backtrack"].notna().to_numpy()):
            row = h.iloc[k]
            assert row.accepted and row.backtrack in (s.shrink, s.shrink**2)
            assert row.actual >= s.rho1 * row.backtrack * row.predicted
            assert row.rho == pytest.approx(row.actual / (row.backtrack * row.predicted))
            # The accepted iterates are the path; the backtracked one is the k-th accepted
            # solve's (rejections without backtracking add none).
            n_before = int(h["accepted"].iloc[:k].fillna(False).astype(bool).sum())
            cand = step.scp.path[n_before + 1]
            x1 = form.next_positions(state, cand)
            assert exact_risk_excess(sc, x1) <= 1e-9
            taken += 1
    assert taken >= 2, "the closed loop should backtrack somewhere in 12 steps"


def test_backtracking_saves_solves_and_keeps_the_plans():
    """The closed loop's states planned with and without it: fewer convex solves in total,
    and each plan's objective within the SCP's stopping bound of the other's."""
    sc, _, on = _closed_loop_plans("paper-comm-1", 12)
    off = sd.Planner(sc, backtracks=0)
    rtol, atol = scp_value_tol()
    solves_on = solves_off = 0
    for state, step in on:
        ref = off.plan(state.x, state.z_hat, state.P)
        assert ref.history["backtrack"].isna().all()
        assert step.objective == pytest.approx(ref.objective, rel=rtol, abs=atol)
        solves_on += step.iterations
        solves_off += ref.iterations
    assert solves_on < solves_off


@pytest.mark.parametrize("bad", [-1, 1.5, True])
def test_backtracks_setting_is_checked(bad):
    with pytest.raises(sd.SettingsError, match="backtracks"):
        sd.SCPSettings(backtracks=bad)


@pytest.mark.parametrize("central", [True, False])
def test_hessian_by_differences_of_the_gradient_converges_at_its_order(central):
    """f(x) = Σ exp(a·x) + (b·x)⁴ (analytic gradient and Hessian): the difference Hessian's
    error falls as h² (central) or h (forward), at steps well above the rounding floor; the
    gradient returned is the one at x, and the Hessian is symmetric."""
    rng = np.random.default_rng(4)
    A, b = rng.normal(0, 1, (5, 6)), rng.normal(0, 1, 6)
    x = rng.normal(0, 0.3, (3, 2))

    def grad(X):  # batch (B, 3, 2) -> (B, 3, 2)
        v = X.reshape(len(X), -1)
        g = np.exp(v @ A.T) @ A + 4 * ((v @ b) ** 3)[:, None] * b
        return g.reshape(X.shape)

    v = x.ravel()
    exact = (A.T * np.exp(A @ v)) @ A + 12 * (b @ v) ** 2 * np.outer(b, b)
    errors = []
    for h in (1e-3, 5e-4):
        g, H = gradient_and_hessian(grad, x, h, central=central)
        np.testing.assert_allclose(g, grad(x[None])[0], rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(H, H.T, rtol=0, atol=0)
        errors.append(np.abs(H - exact).max())
    order = np.log2(errors[0] / errors[1])
    assert order == pytest.approx(2.0 if central else 1.0, abs=0.15)
