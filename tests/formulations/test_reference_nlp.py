"""``reference-nlp``: the symbolic NLP equals the numpy mathematics, and IPOPT finds its optimum."""

from __future__ import annotations

import sys

import numpy as np
import pytest

casadi = pytest.importorskip("casadi")

import scp_dzone as sd  # noqa: E402
from scp_dzone import sensing  # noqa: E402
from scp_dzone.errors import MissingExtraError, SettingsError  # noqa: E402
from scp_dzone.formulations.reference_nlp import (  # noqa: E402
    NLPModel,
    ReferenceNLP,
    ReferenceNLPSettings,
    ipopt_engine,
)
from scp_dzone.loop.planner import StepState, next_positions, paper_objective  # noqa: E402
from scp_dzone.problem.formulation import Formulation  # noqa: E402
from scp_dzone.problem.registry import formulation_class  # noqa: E402
from scp_dzone.problem.restriction import row_margins  # noqa: E402
from scp_dzone.testing.instances import identity_covariances, make_scenario  # noqa: E402
from tests.tolerances import scp_vs_ipopt_tol, tightened_scp  # noqa: E402

ZONE = {"mean": [0.0, 0.0], "cov": [[0.05, 0.0], [0.0, 0.05]], "radius": 1.0, "eps": 0.2}


def _random_spd(rng, n):
    L = rng.normal(size=(n, 2, 2))
    return L @ np.swapaxes(L, -1, -2) + 0.2 * np.eye(2)


def _random_step(rng, sc):
    x = rng.uniform(-3, 3, size=(sc.M, 2))
    z_hat = rng.uniform(-3, 3, size=(sc.N, 2))
    return StepState.from_arrays(sc, x, z_hat, _random_spd(rng, sc.N)), rng.uniform(
        -sc.robots.u_max, sc.robots.u_max, size=(sc.M, 2)
    )


@pytest.mark.parametrize("effort", ["norm", "squared"])
def test_symbolic_objective_equals_sensing(effort):
    sc = sd.load_scenario("paper-mixed")
    form = ReferenceNLP(sc, ReferenceNLPSettings(effort=effort))
    model = form.build(sc)
    rng = np.random.default_rng(0)
    w1, w2 = sc.weights.trace, sc.weights.effort
    for _ in range(50):
        state, u = _random_step(rng, sc)
        x1 = next_positions(sc, state.x, u)
        trace = sensing.posterior_trace(x1, state.z_hat, state.P_prior, sc.sensor)
        effort_value = np.linalg.norm(u, axis=1).sum() if effort == "norm" else np.sum(u * u)
        expected = w1 * trace + w2 * effort_value
        got = float(model.objective(form.decision(u), form.parameters(state)))
        assert got == pytest.approx(expected, rel=1e-12, abs=0)
        assert form.evaluate(state, u).objective == pytest.approx(expected, rel=1e-14)


@pytest.mark.parametrize("name", ["paper-mixed", "one-robot-comm"])
def test_symbolic_rows_equal_row_margins(name):
    if name == "one-robot-comm":  # M = 1: the single comm row with j = i (c* = 0)
        sc = make_scenario(
            robots={"comm_range": 1.2},
            sensing_zones=[ZONE],
            comm_zones=[
                {"mean": [1.0, -1.0], "cov": [[0.02, 0.01], [0.01, 0.03]], "delta": 0.6, "eps": 0.3}
            ],
        )
    else:
        sc = sd.load_scenario(name)
    form = ReferenceNLP(sc, ReferenceNLPSettings())
    model = form.build(sc)
    n = form.layout.n
    rng = np.random.default_rng(1)
    capped = uncapped = 0
    for _ in range(50):
        state, u = _random_step(rng, sc)
        x1 = next_positions(sc, state.x, u)
        g = np.asarray(model.constraints(form.decision(u), form.parameters(state))).ravel()
        np.testing.assert_allclose(g[:n], row_margins(form.layout, x1), rtol=0, atol=1e-12)
        # Epigraph rows t_i² − ‖u_i‖² vanish at t_i = ‖u_i‖.
        np.testing.assert_allclose(g[n:], 0.0, atol=1e-15)
        lay = form.layout
        d = np.linalg.norm(x1[lay.robot] - x1[lay.mate], axis=1)[lay.is_comm]
        capped += int(np.sum(d >= lay.c_max))
        uncapped += int(np.sum((d < lay.c_max) & (d > 0)))
    if sc.M > 1:  # both pieces of the cap were exercised
        assert capped > 0 and uncapped > 0


def test_agrees_with_paper_baseline_when_no_constraint_is_active():
    sc = sd.load_scenario("paper-sensing-1")
    args = (sc.robots.start, sc.target_positions(0), identity_covariances(sc.N))
    ref = sd.Planner(sc, formulation="reference-nlp").plan(*args)
    # One interior optimum, two methods: SCP stopped 1000x tighter than its default against
    # IPOPT at its tol (tests/tolerances.py).
    tight = tightened_scp()
    base = sd.Planner(sc, formulation="paper-baseline", **tight).plan(*args)
    assert ref.status == "optimal" and ref.solvers == ["IPOPT"]
    assert ref.violation == 0.0
    rtol, atol = scp_vs_ipopt_tol(sd.SCPSettings(**tight))
    assert ref.objective == pytest.approx(base.objective, rel=rtol, abs=atol)


def test_at_least_as_good_as_a_dense_grid():
    sc = make_scenario(
        robots={"start": [[0.0, 0.0]]},
        targets=[{"start": [1.0, 0.4], "motion": "constant-velocity", "velocity": [0.0, 0.0]}],
    )
    P = identity_covariances(1)
    state = StepState.from_arrays(sc, sc.robots.start, sc.target_positions(0), P)
    step = sd.Planner(sc, formulation="reference-nlp").plan(state.x, state.z_hat, P)
    assert step.status == "optimal"
    g = np.linspace(-sc.robots.u_max, sc.robots.u_max, 41)
    U = np.stack(np.meshgrid(g, g, indexing="ij"), axis=-1).reshape(-1, 1, 2)
    X1 = next_positions(sc, state.x, U)
    grid = sc.weights.trace * sensing.posterior_trace(
        X1, state.z_hat, state.P_prior, sc.sensor
    ) + sc.weights.effort * np.linalg.norm(U, axis=-1).sum(axis=-1)
    # IPOPT's interior point stops ~tol inside the box: compare to its tolerance.
    assert step.objective <= grid.min() * (1 + 1e-9)
    assert step.objective == pytest.approx(paper_objective(sc, state, step.u), rel=1e-14)
    # The optimum is within one grid cell of the grid's best point.
    h = g[1] - g[0]
    assert np.max(np.abs(step.u - U[np.argmin(grid)])) <= h + 1e-12


def test_active_sensing_constraint_is_satisfied():
    # Robot beside the zone, target inside it: the robot stops on the zone's boundary.
    sc = make_scenario(
        robots={"start": [[1.3, 0.2]], "comm_range": 1.2},
        targets=[{"start": [0.3, 0.0], "motion": "constant-velocity", "velocity": [0.0, 0.0]}],
        sensing_zones=[ZONE],
    )
    args = (sc.robots.start, sc.target_positions(0), identity_covariances(1))
    planner = sd.Planner(sc, formulation="reference-nlp")
    step = planner.plan(*args)
    assert step.status == "optimal"
    margin = row_margins(planner.formulation.layout, step.x_next)
    assert margin.min() >= -1e-7
    assert margin.min() <= 1e-6  # the constraint is active: the test means something
    # The SCP restriction is an inner approximation, so the NLP optimum is no worse.
    base = sd.Planner(sc, formulation="paper-baseline").plan(*args)
    assert step.objective <= base.objective + 1e-9


def test_solver_is_built_once(monkeypatch):
    builds = []
    original = ReferenceNLP.build

    def counting(self, scenario):
        builds.append(scenario.name)
        return original(self, scenario)

    monkeypatch.setattr(ReferenceNLP, "build", counting)
    sc = sd.load_scenario("paper-mixed")
    planner = sd.Planner(sc, formulation="reference-nlp")
    P = identity_covariances(sc.N)
    first = planner.plan(sc.robots.start, sc.target_positions(0), P)
    model = planner.model
    second = planner.plan(first.x_next, sc.target_positions(1), P)
    assert builds == ["paper-mixed"] and planner.model is model
    assert first.status == second.status == "optimal"
    assert first.scp.records[0]["solver"] == "IPOPT" and first.iterations > 0


def test_solver_failure_falls_back_without_raising():
    sc = sd.load_scenario("paper-mixed")
    step = sd.Planner(sc, formulation="reference-nlp", max_iter=1).plan(
        sc.robots.start, sc.target_positions(0), identity_covariances(sc.N)
    )
    assert step.status == "zero" and np.all(step.u == 0)
    assert step.scp.status == "solver_failed"
    assert step.scp.records[0]["solver_status"] == "Maximum_Iterations_Exceeded"


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("effort", "l1"),
        ("tol", 0.0),
        ("tol", 1.0),
        ("max_iter", 0),
        ("max_iter", 2.5),
        ("linear_solver", "nope"),
        ("bound_relax", -1e-8),
        ("bound_relax", 0.1),
        ("effort_model", "huber"),
        ("smooth_eta", 0.0),
        ("smooth_eta", True),
        ("curvature", "none"),
    ],
)
def test_bad_settings_are_one_line_errors(key, value):
    with pytest.raises(SettingsError, match=key):
        sd.Planner("paper-mixed", formulation="reference-nlp", **{key: value})


def test_missing_casadi_is_a_missing_extra_error(monkeypatch):
    sc = sd.load_scenario("paper-mixed")
    form = ReferenceNLP(sc, ReferenceNLPSettings())
    monkeypatch.setitem(sys.modules, "casadi", None)  # makes `import casadi` fail
    with pytest.raises(MissingExtraError, match=r"scp_dzone\[reference\]"):
        form.build(sc)


def test_is_a_formulation_whose_engine_is_ipopt():
    """reference-nlp is a formulation like the others (registered as one, planned by the
    Planner itself), whose engine() replaces SCP by IPOPT and whose model is the NLP; the
    planner records its settings in full."""
    assert formulation_class("reference-nlp") is ReferenceNLP
    assert issubclass(ReferenceNLP, Formulation)
    sc = sd.load_scenario("paper-mixed")
    planner = sd.Planner(sc, formulation="reference-nlp", tol=1e-8)
    assert type(planner) is sd.Planner and isinstance(planner.formulation, ReferenceNLP)
    assert planner.name == "reference-nlp" and planner.formulation.engine() is ipopt_engine
    assert isinstance(planner.model, NLPModel)
    record = planner.settings_in_force()
    assert record["formulation"] == "reference-nlp"
    assert record["settings"] == {
        "effort": "norm",
        "tol": 1e-8,
        "max_iter": 500,
        "linear_solver": "mumps",
        "bound_relax": 0.0,
        "effort_model": "epigraph",
        "smooth_eta": 1e-6,
    }
    assert record["engine"]["infeasible"] == "elastic"
    planner.reset()


def test_smooth_effort_is_the_stated_function_and_reports_the_papers_objective():
    """IPOPT sees w1·trace + w2·Σ(√(‖u_i‖² + η²) − η) (no t), which is below the paper's
    objective by at most w2·M·η; evaluate reports the paper's norm objective."""
    sc = sd.load_scenario("paper-mixed")
    eta = 1e-3
    form = ReferenceNLP(sc, ReferenceNLPSettings(effort_model="smooth", smooth_eta=eta))
    model = form.build(sc)
    assert model.n_t == 0
    rng = np.random.default_rng(3)
    w1, w2 = sc.weights.trace, sc.weights.effort
    for _ in range(20):
        state, u = _random_step(rng, sc)
        x1 = next_positions(sc, state.x, u)
        trace = sensing.posterior_trace(x1, state.z_hat, state.P_prior, sc.sensor)
        smooth = np.sum(np.sqrt(np.sum(u * u, axis=1) + eta**2) - eta)
        got = float(model.objective(form.decision(u), form.parameters(state)))
        assert got == pytest.approx(w1 * trace + w2 * smooth, rel=1e-12)
        paper = w1 * trace + w2 * np.linalg.norm(u, axis=1).sum()
        assert paper - w2 * sc.M * eta <= got <= paper
        assert form.evaluate(state, u).objective == pytest.approx(paper, rel=1e-14)


@pytest.mark.parametrize("bound_relax", [0.0, 1e-8])
def test_users_ipopt_agrees_with_the_strict_one_to_its_tolerance(bound_relax):
    """The smooth effort at tol 1e-6 with or without bound relaxation ends at the strict
    solution's objective to a relative 1e-5 (its error is O(tol) + O(w2·η)), feasible to
    FEASIBILITY_TOL, with an active row (the test is about the constrained optimum)."""
    sc = make_scenario(
        robots={"start": [[1.3, 0.2]], "comm_range": 1.2},
        targets=[{"start": [0.3, 0.0], "motion": "constant-velocity", "velocity": [0.0, 0.0]}],
        sensing_zones=[ZONE],
    )
    args = (sc.robots.start, sc.target_positions(0), identity_covariances(1))
    strict = sd.Planner(sc, formulation="reference-nlp").plan(*args)
    user = sd.Planner(
        sc,
        formulation="reference-nlp",
        tol=1e-6,
        bound_relax=bound_relax,
        effort_model="smooth",
    )
    step = user.plan(*args)
    assert step.status == strict.status == "optimal"
    assert step.violation == 0.0
    assert row_margins(user.formulation.layout, strict.x_next).min() <= 1e-6
    assert step.objective == pytest.approx(strict.objective, rel=1e-5)
    assert step.objective >= strict.objective * (1 - 1e-7)
