"""``exact-integral``: exact chance constraints, never worse than paper-baseline, fallback."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from scipy.special import ndtri

import scp_dzone as sd
from scp_dzone import risk
from scp_dzone.formulations import exact_integral
from scp_dzone.formulations.exact_integral import ExactIntegral, certified_risk, exact_rows
from scp_dzone.loop.planner import paper_objective
from scp_dzone.problem.restriction import Rows, linearize_rows
from scp_dzone.testing.instances import OK, feasible_instances, identity_covariances, make_scenario
from tests.tolerances import (
    CLARABEL_ROW_VIOLATION,
    active_margin_bound,
    scp_vs_ipopt_tol,
    tightened_scp,
)

TARGET = [{"start": [0.0, 0.0], "motion": "constant-velocity", "velocity": [0.0, 0.0]}]
ZONE = {"mean": [0.0, 0.0], "cov": [[0.1, 0.0], [0.0, 0.1]], "radius": 0.5, "eps": 0.2}
JAMMER = {"mean": [0.0, 0.0], "cov": [[0.02, 0.0], [0.0, 0.02]], "delta": 0.6, "eps": 0.2}


def _exact_risk(sc, x):
    """Exact risk of every (zone, robot) at positions x, with ε: [(P (M,), eps), ...]."""
    out = [(risk.sensing_probability(x, z.mean, z.cov, z.radius), z.eps) for z in sc.sensing_zones]
    c_max = sc.robots.comm_range
    out += [
        (risk.jamming_probability(x, z.mean, z.cov, z.delta, c_max), z.eps) for z in sc.comm_zones
    ]
    return out


def _assert_within_eps(sc, x):
    for P, eps in _exact_risk(sc, x):
        assert np.all(P <= eps + exact_integral.EXACT_TOL), (P, eps)


def _args(sc):
    return sc.robots.start, sc.target_positions(0), identity_covariances(sc.N)


# -- (1) exact risk ≤ ε after every plan (the conservativeness property of the SCP) --
@pytest.mark.parametrize("start", ["baseline", "iterate"])
@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(inst=feasible_instances())
def test_exact_risk_below_eps_after_plan(start, inst):
    sc, z_hat, P = inst
    planner = sd.Planner(sc, formulation="exact-integral", start=start)
    step = planner.plan(sc.robots.start, z_hat, P)
    assert step.status in (*OK, "fallback-baseline")
    _assert_within_eps(sc, step.x_next)
    assert step.violation == 0


# -- (2) where the half-space binds: no worse than the baseline, within ε, and the gap --------
BINDING = {
    # robot next to a sensing zone whose centre holds the target
    "sensing": dict(robots={"start": [[-0.85, 0.1]]}, sensing_zones=[ZONE]),
    "sensing-narrow": dict(
        robots={"start": [[-0.85, 0.1]]},
        sensing_zones=[dict(ZONE, cov=[[0.01, 0.0], [0.0, 0.01]], eps=0.05)],
    ),
    # the front robot is jammed through its distance to the teammate (uncapped pair)
    "comm": dict(
        robots={"start": [[-0.7, 0.1], [-1.5, 0.1]], "comm_range": 1.2}, comm_zones=[JAMMER]
    ),
}


def _halfspace_margins(sc, x):
    m = [risk.sensing_margin(x, z.mean, z.cov, z.radius, z.eps) for z in sc.sensing_zones]
    if sc.comm_zones:
        c_star = risk.comm_radius(x, sc.robots.comm_range)
        m += [risk.comm_margin(x, c_star, z.mean, z.cov, z.delta, z.eps) for z in sc.comm_zones]
    return np.concatenate(m)


@pytest.mark.parametrize("case", list(BINDING))
def test_no_worse_than_baseline_where_the_halfspace_binds(case):
    sc = make_scenario(targets=TARGET, **BINDING[case])
    # An SCP stops up to ~tol_decrease/|∂f/∂margin| inside an active row (tests/tolerances.py):
    # with the default tolerances that is close to the 1e-6 "binds" threshold below, so both
    # planners stop 1000x tighter.
    tight = tightened_scp()
    base = sd.Planner(sc, formulation="paper-baseline", **tight).plan(*_args(sc))
    exact = sd.Planner(sc, formulation="exact-integral", **tight).plan(*_args(sc))
    # the constructed state makes the baseline's half-space bind ...
    assert base.status == "optimal"
    assert np.min(np.abs(_halfspace_margins(sc, base.x_next))) < 1e-6
    # ... where the exact constraint is loose, so exact-integral goes further, within ε
    assert exact.status == "optimal"
    _assert_within_eps(sc, exact.x_next)
    assert exact.objective <= base.objective + 1e-9
    gap = (base.objective - exact.objective) / base.objective
    assert gap > 1e-4, f"{case}: baseline {base.objective:.6f}, exact {exact.objective:.6f}"
    # the exact constraint is what stops it: the worst row sits on ε
    worst = max(float(np.max(P - eps)) for P, eps in _exact_risk(sc, exact.x_next))
    assert worst == pytest.approx(0.0, abs=1e-5)


def test_gap_is_large_where_the_tangent_is_loose():
    """σ comparable to r: the tangent half-space overstates the risk most; measured 5.3 %."""
    sc = make_scenario(targets=TARGET, **BINDING["sensing"])
    base = sd.Planner(sc).plan(*_args(sc))
    exact = sd.Planner(sc, formulation="exact-integral").plan(*_args(sc))
    assert (base.objective - exact.objective) / base.objective > 0.03


def test_record_is_the_common_one_and_the_merit_never_rises():
    sc = make_scenario(targets=TARGET, **BINDING["comm"])
    step = sd.Planner(sc, formulation="exact-integral").plan(*_args(sc))
    h = step.history
    assert len(h) == step.iterations >= 2  # both phases recorded, numbered on
    assert list(h.iteration) == list(range(len(h)))
    assert np.all(np.diff(h.merit.to_numpy()) <= 1e-12)
    acc = h[h.accepted.astype(bool)]
    assert (acc.actual >= 0).all()
    assert h.objective.iloc[-1] == pytest.approx(step.objective, rel=1e-12)


# -- (3) agreement with the reference NLP where no constraint is active -------------------
def test_agrees_with_reference_nlp_without_active_constraints():
    pytest.importorskip("casadi")
    far = dict(ZONE, mean=[3.0, 3.0])
    sc = make_scenario(
        robots={"start": [[-0.6, 0.2], [0.5, -0.4]], "comm_range": 1.2},
        sensing_zones=[far],
        comm_zones=[dict(JAMMER, mean=[-3.0, 3.0])],
        targets=[
            {"start": t, "motion": "constant-velocity", "velocity": [0.0, 0.0]}
            for t in ([0.0, 0.0], [0.3, -0.2])
        ],
    )
    # One interior optimum, two methods: SCP stopped 1000x tighter than its default against
    # IPOPT at its tol (tests/tolerances.py).
    tight = tightened_scp()
    exact = sd.Planner(sc, formulation="exact-integral", **tight).plan(*_args(sc))
    ref = sd.Planner(sc, formulation="reference-nlp").plan(*_args(sc))
    assert np.all(_halfspace_margins(sc, ref.x_next) > 0.1)  # nothing active
    rtol, atol = scp_vs_ipopt_tol(sd.SCPSettings(**tight))
    assert exact.objective == pytest.approx(ref.objective, rel=rtol, abs=atol)


# -- (4) the fallback: an SCP that ends infeasible is replaced by the baseline's step --------
@pytest.mark.parametrize("start", ["baseline", "iterate"])
def test_infeasible_end_falls_back_to_baseline(monkeypatch, start):
    def blind(layout, X, halfspace):  # a model and merit that do not see the zones
        P = real(layout, X, halfspace)[2]
        n = layout.n
        rows = Rows(a=np.zeros((n, 2)), b=np.ones(n), sel=np.zeros(n), margin=np.ones(n))
        return rows, np.zeros(n), P

    real = exact_integral.exact_rows
    monkeypatch.setattr(exact_integral, "exact_rows", blind)
    sc = make_scenario(targets=TARGET, **BINDING["sensing"])
    step = sd.Planner(sc, formulation="exact-integral", start=start).plan(*_args(sc))
    base = sd.Planner(sc, formulation="paper-baseline").plan(*_args(sc))
    assert step.status == "fallback-baseline"
    _assert_within_eps(sc, step.x_next)
    np.testing.assert_allclose(step.u, base.u, atol=1e-9)
    assert step.objective == pytest.approx(base.objective, rel=1e-9)
    # without the patch the same state keeps its own, better step
    monkeypatch.setattr(exact_integral, "exact_rows", real)
    assert sd.Planner(sc, formulation="exact-integral").plan(*_args(sc)).status == "optimal"


def test_start_inside_a_zone():
    """Deep inside, no step reaches P ≤ ε: the baseline's elastic escape is executed. Just
    inside, the elastic exact step gets out, onto P = ε, no worse than the baseline's."""
    zone = dict(ZONE, cov=[[0.05, 0.0], [0.0, 0.05]], radius=1.0)
    for start, status in (([0.3, 0.1], "fallback-baseline"), ([1.1, 0.3], "elastic")):
        sc = make_scenario(robots={"start": [start]}, sensing_zones=[zone], targets=TARGET)
        base = sd.Planner(sc).plan(*_args(sc))
        step = sd.Planner(sc, formulation="exact-integral").plan(*_args(sc))
        assert step.status == status
        assert step.objective <= base.objective + 1e-9
        if status == "elastic":
            _assert_within_eps(sc, step.x_next)
        else:
            np.testing.assert_allclose(step.u, base.u, atol=1e-9)


# -- (5) DPP, built once ---------------------------------------------------------------------
def test_problem_is_dpp_and_built_once():
    sc = sd.load_scenario("paper-mixed")
    planner = sd.Planner(sc, formulation="exact-integral")
    model = planner.model
    assert model.problem.is_dpp()
    P = identity_covariances(sc.N)
    planner.plan(sc.robots.start, sc.target_positions(0), P)
    planner.plan(sc.robots.start + 0.01, sc.target_positions(1), P)
    assert planner.model is model
    assert isinstance(planner.formulation, ExactIntegral)


# -- the mathematics of the rows --------------------------------------------------------------
def test_probit_rows_match_finite_differences():
    """The model row (A·Δx_i + sel·(‖x_i − x_j‖ − d)) is the first-order expansion of
    Φ⁻¹(P): its error falls 100-fold per decade of the step, for sensing rows and for comm
    pairs (through the mean and, uncapped, through the radius, moving both robots)."""
    sc = make_scenario(
        robots={"start": [[-0.8, 0.2], [-1.4, -0.3], [0.6, -0.9]], "comm_range": 1.2},
        sensing_zones=[dict(ZONE, cov=[[0.08, 0.02], [0.02, 0.05]])],
        comm_zones=[dict(JAMMER, mean=[-0.3, 0.6])],
    )
    form = ExactIntegral.from_settings(sc)
    lay, X = form.layout, sc.robots.start.copy()
    rows, _, P = exact_rows(lay, X, linearize_rows(lay, X))
    A, sel = rows.a, rows.sel
    assert np.all(P > 1e-15) and np.any(sel > 0) and np.any(lay.is_comm & (sel == 0))
    q = ndtri(P)
    D = np.random.default_rng(3).normal(size=X.shape)
    d0 = np.linalg.norm(X[lay.robot] - X[lay.mate], axis=1)
    err = []
    for h in (1e-3, 1e-4):
        Y = X + h * D
        d1 = np.linalg.norm(Y[lay.robot] - Y[lay.mate], axis=1)
        pred = np.einsum("ni,ni->n", A, h * D[lay.robot]) + sel * (d1 - d0)
        err.append(np.abs(ndtri(certified_risk(lay, Y, screen=np.inf)) - q - pred))
    assert np.all(err[0] < 1e-4)
    ratio = err[0] / err[1]
    assert np.all((ratio > 70) & (ratio < 130)), ratio


def test_void_comm_row_for_a_lone_robot():
    """M = 1: c* = 0, nothing can be jammed, so the row must not constrain; the half-space
    of eq. type_II_determin still keeps the baseline γ = Φ⁻¹(1−ε)·σ from the jammer's mean."""
    jammer = dict(JAMMER, mean=[-0.52, 0.0])  # about the best standoff from the target
    sc = make_scenario(
        robots={"start": [[-0.7, 0.02]], "comm_range": 1.2}, comm_zones=[jammer], targets=TARGET
    )
    tight = tightened_scp()  # the baseline's row is active: resolve where it stops
    base = sd.Planner(sc, **tight).plan(*_args(sc))
    step = sd.Planner(sc, formulation="exact-integral").plan(*_args(sc))
    gamma = ndtri(0.8) * np.sqrt(0.02)
    # On the row's boundary up to what the stopping rule leaves unused (tests/tolerances.py):
    # the objective's slope along the jammer's direction prices the margin.
    state = sd.StepState.from_arrays(sc, *_args(sc))
    v = base.x_next[0] - np.asarray(jammer["mean"])
    n, e = v / np.linalg.norm(v), 1e-6
    df = paper_objective(sc, state, base.u + e * n) - paper_objective(sc, state, base.u - e * n)
    bound = active_margin_bound(
        base.objective, df / (2 * e * sc.dt), np.sqrt(2) * sc.dt, sd.SCPSettings(**tight)
    )
    assert -CLARABEL_ROW_VIOLATION <= np.linalg.norm(v) - gamma <= bound
    assert step.status == "optimal"
    assert np.linalg.norm(step.x_next[0] - jammer["mean"]) < 0.5 * gamma
    assert step.objective < base.objective - 1e-5


def test_bad_start_setting_is_a_one_line_error():
    with pytest.raises(sd.SettingsError, match="start"):
        sd.Planner(sd.load_scenario("paper-mixed"), formulation="exact-integral", start="zero")


def test_steps_that_land_on_p_eps_are_executed_not_fallen_back():
    """Its solves land on P = ε only to the solver's accuracy; the certificate admits what
    the engine counts as feasible, so such a step is executed. With a certificate at 1e-9
    (tighter than the engine's FEASIBILITY_TOL on these rows) step 37 of this run fell back
    to the baseline's step: its final iterate was 2.5e-9 above ε."""
    from scp_dzone.studies.metrics import with_zone_uncertainty

    sc = with_zone_uncertainty(sd.load_scenario("paper-sensing-1"), eps=0.2, sigma2=0.5)
    run = sd.simulate(sc, "exact-integral", steps=40, seed=0)
    assert not (run.steps.status == "fallback-baseline").any()
    for k in range(1, 41):
        x = run.robots[run.robots.step == k].sort_values("robot")[["x", "y"]].to_numpy()
        _assert_within_eps(sc, x)
