"""The SCP engine's own machinery: the fast-path retry, the cheap parameter checks, and the
solver settings' errors."""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest

import scp_dzone as sd
from scp_dzone.engine import convex, model, scp
from scp_dzone.engine.fastsolve import Resolved
from scp_dzone.problem.restriction import DangerRows
from scp_dzone.testing.instances import identity_covariances
from tests.tolerances import clarabel_value_tol


def _args(sc):
    return sc.robots.start, sc.target_positions(0), identity_covariances(sc.N)


class PanicException(BaseException):
    """Stands in for pyo3's ``PanicException`` (a Rust panic inside Clarabel)."""


def _break_fast_path(model, solve):
    """Replace the fast re-solve of both of the model's problems (the elastic one and its
    strict twin, whichever the iterates need) by ``solve``."""
    for problem in (model.problem, model.strict):
        if problem is not None:
            resolver = convex.resolver(model, problem)
            assert resolver is not None
            resolver.solve = solve


def _failing(status=None, exc=None):
    def solve():
        if exc is not None:
            raise exc
        return Resolved(status, float("nan"), {})

    return solve


@pytest.mark.parametrize(
    ("status", "exc", "recorded"),
    [
        ("clarabel: NumericalError", None, "clarabel: NumericalError"),
        (None, FloatingPointError("injected"), "error: FloatingPointError"),
        (None, RuntimeError("injected"), "error: RuntimeError"),
        (None, PanicException("injected"), "error: PanicException"),
    ],
)
def test_failed_fast_resolve_is_retried_with_plain_clarabel(status, exc, recorded):
    """A fast re-solve that fails (bad status or an exception) is retried through
    ``Problem.solve`` with Clarabel before the next solver (SCS) is tried; the record says
    so, and the plan is the fast path's."""
    sc = sd.load_scenario("paper-mixed")
    reference = sd.Planner(sc).plan(*_args(sc))
    assert reference.history.fast_failure.eq("").all()  # the fast path answered itself

    planner = sd.Planner(sc)
    _break_fast_path(planner.model, _failing(status, exc))
    step = planner.plan(*_args(sc))
    h = step.history
    assert step.solvers == ["CLARABEL"]  # never SCS: the plain retry answered
    assert (h.solver == "CLARABEL").all()
    assert (h.fast_failure == recorded).all()
    assert h.failed_solvers.eq("").all() and (h.failed_attempts == 1).all()
    assert step.scp.failed_solves == len(h)
    assert h.solver_status.isin(["optimal", "optimal_inaccurate"]).all()
    assert step.status == reference.status == "optimal"
    # Both paths are Clarabel at its default tolerances on the same data, so the solves agree
    # to what those tolerances guarantee (tests/tolerances.py), not bit for bit; the values
    # are compared (a flat direction of the model would let u differ by more).
    assert step.iterations == reference.iterations
    rtol, atol = clarabel_value_tol()
    np.testing.assert_allclose(h.model_value, reference.history.model_value, rtol=rtol, atol=atol)
    assert step.objective == pytest.approx(reference.objective, rel=rtol, abs=atol)


def test_fast_and_plain_clarabel_both_failing_moves_to_the_next_solver(monkeypatch):
    sc = sd.load_scenario("paper-sensing-1")
    planner = sd.Planner(sc)
    _break_fast_path(planner.model, _failing("clarabel: NumericalError"))
    real_solve = cp.Problem.solve

    def no_clarabel(self, *args, **kwargs):
        if kwargs.get("solver") == "CLARABEL":
            raise cp.error.SolverError("injected")
        return real_solve(self, *args, **kwargs)

    monkeypatch.setattr(cp.Problem, "solve", no_clarabel)
    step = planner.plan(*_args(sc))
    assert step.solvers == ["SCS"]
    assert (step.history.solver == "SCS").all()
    # The record of each solve is the one that answered (SCS); the Clarabel tries before
    # it are named in failed_solvers and counted (fast and plain), not reported as SCS's.
    h = step.history
    assert h.fast_failure.eq("").all()
    expected = "CLARABEL: error: SolverError (fast: clarabel: NumericalError)"
    assert (h.failed_solvers == expected).all() and (h.failed_attempts == 2).all()
    assert step.scp.failed_solves == 2 * len(h)
    # ... and a closed loop keeps the count per step.
    run = sd.simulate(sc, steps=2, planner=planner)
    assert run.steps["failed_solves"].iloc[0] == 0  # the initial state: nothing solved
    assert (run.steps["failed_solves"].iloc[1:] >= 2).all()
    assert (run.steps["solver"].iloc[1:] == "SCS").all()
    assert run.summary()["failed_solves"] == run.steps["failed_solves"].sum() >= 4
    assert f"failed convex solve attempts: {run.failed_solves}" in run.summary_text()


def test_an_interrupt_is_not_taken_for_a_solver_failure():
    sc = sd.load_scenario("paper-sensing-1")
    planner = sd.Planner(sc)
    _break_fast_path(planner.model, _failing(exc=KeyboardInterrupt()))
    with pytest.raises(KeyboardInterrupt):
        planner.plan(*_args(sc))


@pytest.mark.parametrize("name", ["paper-mixed", "paper-comm-1"])
def test_strict_twin_is_the_elastic_problem_where_no_row_is_violated(name):
    """Loaded at a feasible iterate, the model's strict twin (no slacks) and the problem with
    slacks have the same optimal value, the twin is the one solved, and it is smaller."""
    sc = sd.load_scenario(name)
    planner = sd.Planner(sc)
    step = planner.plan(*_args(sc))  # leaves the model loaded at its last, feasible iterate
    model = planner.model
    assert step.violation == 0 and not model.needs_slacks
    problem, slack = model.active()
    assert problem is model.strict and slack is None
    values = {}
    for p in (model.problem, model.strict):
        p.solve(solver=cp.CLARABEL)
        assert p.status == cp.OPTIMAL
        values[p is model.strict] = p.value
    # two Clarabel solves of one optimum (tests/tolerances.py); the slacks are all bounded
    # by 0, so they add nothing to the elastic value
    rtol, atol = clarabel_value_tol()
    assert values[True] == pytest.approx(values[False], rel=rtol, abs=atol)
    assert np.sum(np.abs(model.slack.value)) <= atol
    # the twin has every variable but the slacks
    only_elastic = {v.name() for v in model.problem.variables()} - {
        v.name() for v in model.strict.variables()
    }
    assert model.slack.name() in only_elastic and all("slack" in n for n in only_elastic)


def test_resolver_that_cannot_be_built_falls_back_to_problem_solve(monkeypatch):
    import scp_dzone.engine.fastsolve as fastsolve

    def broken(problem, variables):
        raise RuntimeError("internals changed")

    monkeypatch.setattr(fastsolve, "make_resolver", broken)
    sc = sd.load_scenario("paper-sensing-1")
    planner = sd.Planner(sc)
    step = planner.plan(*_args(sc))
    assert planner.model.data["resolver_strict"] is None  # the iterates violate no row
    assert step.status == "optimal" and step.solvers == ["CLARABEL"]


def test_assign_checks_shape_and_sign_after_the_first_assignment():
    p = cp.Parameter(3, nonneg=True, name="sel")
    model.assign(p, [0.0, 1.0, 2.0])
    model.assign(p, [0.0, 0.5, 0.0])  # later assignments take the cheap path
    np.testing.assert_array_equal(p.value, [0.0, 0.5, 0.0])
    with pytest.raises(ValueError, match=r"sel is nonneg; got min -1e-12"):
        model.assign(p, [0.0, -1e-12, 1.0])
    with pytest.raises(ValueError, match="sel is nonneg"):
        model.assign(p, [0.0, np.nan, 1.0])
    with pytest.raises(ValueError, match=r"expects shape \(3,\), got \(2,\)"):
        model.assign(p, [1.0, 2.0])
    np.testing.assert_array_equal(p.value, [0.0, 0.5, 0.0])  # a refused value is not stored
    q = cp.Parameter((2, 2), nonpos=True, name="q")
    model.assign(q, -np.ones((2, 2)))
    with pytest.raises(ValueError, match=r"q is nonpos; got max 0\.5"):
        model.assign(q, [[-1.0, 0.5], [0.0, 0.0]])
    free = cp.Parameter(2, name="free")
    model.assign(free, [1.0, 1.0])
    model.assign(free, [-3.0, np.inf])  # no sign attribute: nothing to check
    np.testing.assert_array_equal(free.value, [-3.0, np.inf])


def test_assign_stays_cheap_after_the_first_assignment(monkeypatch):
    """After the first assignment, no cvxpy validation (projection, ``allclose``, symmetry)
    runs per call: only the shape and one min/max pass."""
    p = cp.Parameter((4, 4), nonneg=True, name="A")
    model.assign(p, np.ones((4, 4)))

    def forbidden(*args, **kwargs):
        raise AssertionError("a full validation ran")

    monkeypatch.setattr(cp.Parameter, "_validate_value", forbidden)
    monkeypatch.setattr(np, "allclose", forbidden)
    monkeypatch.setattr(np.linalg, "eigvalsh", forbidden)
    model.assign(p, 2 * np.ones((4, 4)))
    assert p.value[0, 0] == 2.0


def test_negative_selector_in_a_planner_model_is_refused():
    """A negative comm-row selector would make the norm term concave (not conservative):
    the engine's assignment refuses it instead of solving a different problem."""
    sc = sd.load_scenario("paper-comm-1")
    planner = sd.Planner(sc)
    planner.plan(*_args(sc))  # assigns every parameter once
    sel = planner.model.block(DangerRows).sel
    with pytest.raises(ValueError, match="sel is nonneg"):
        model.assign(sel, -np.ones(sel.shape))


def test_unknown_solvers_name_their_setting():
    with pytest.raises(
        sd.SettingsError,
        match=r"^fallback_solvers = \['NOPE'\]: 'NOPE' is not installed \(installed: .*CLARABEL",
    ):
        scp.SCPSettings(fallback_solvers=["NOPE"])
    with pytest.raises(sd.SettingsError, match=r"^fallback_solvers = \('SCS', 'nope'\)"):
        scp.SCPSettings(fallback_solvers=("SCS", "nope"))
    with pytest.raises(
        sd.SettingsError, match=r"^solver = 'NOPE': must be 'auto' or an installed solver \(.*SCS"
    ):
        scp.SCPSettings(solver="NOPE")
    for bad in ("SCS", 3, ("SCS", None)):
        with pytest.raises(sd.SettingsError, match=r"^fallback_solvers = .*: must be a list"):
            scp.SCPSettings(fallback_solvers=bad)
    with pytest.raises(sd.SettingsError, match=r"^solver = None: must be 'auto'"):
        scp.SCPSettings(solver=None)
    sc = sd.load_scenario("paper-sensing-1")
    with pytest.raises(sd.SettingsError, match=r"^fallback_solvers = \['NOPE'\]"):
        sd.Planner(sc, fallback_solvers=["NOPE"])
    assert scp.SCPSettings(solver="clarabel", fallback_solvers=("scs",)).solver == "clarabel"
