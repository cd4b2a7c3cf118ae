"""Sequential convex programming: the trust-region loop that drives a formulation.

A formulation builds a convex model once per shape (a DPP cvxpy problem made of blocks,
:mod:`scp_dzone.engine.blocks`); at iterate u^k it evaluates its true objective and
violations and linearises, the model's blocks load their parameters from that
linearisation, and the engine solves the model inside a trust region ‖u − u^k‖∞ ≤ η and
accepts or rejects the candidate by the ratio

    ρ = (merit(u^k) − merit(u)) / (merit(u^k) − model(u)),   merit = objective + W·violation,

(SCvx): ρ < ρ₀ reject and shrink, ρ < ρ₁ accept and shrink, ρ ≥ ρ₂ accept and grow. The
merit is the formulation's *true* non-convex objective plus an exact L1 penalty on the true
constraint violation, so a step the model over-promises is caught, whatever the model
(``docs/maths/scp.md`` states the engine with its equations).

Where the iterate violates a danger constraint (a robot starts inside a zone, noise pushed
it in), the formulation lets that row take a non-negative slack priced by the same W
(elastic mode), so the step moves it out as fast as the bounds allow. Solver trouble
shrinks the region and retries, then falls back to the next solver; the engine itself
never raises for it: it returns what it has, with the status and a record of every try.

:func:`solve_scp` is the loop; each of its steps is one function below: the Newton test
(``_newton_converged``), one convex solve with its fallbacks (``_solve``), the
ratio test of a candidate with backtracking (``_try_step``) and the radius update
(``_next_radius``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from scp_dzone.engine.convex import ConvexSolution, solve_once, solver_order
from scp_dzone.engine.decrement import newton_decrement
from scp_dzone.engine.iterate import Evaluation, Linearization, SCPResult
from scp_dzone.engine.model import ConvexModel
from scp_dzone.engine.settings import SCPSettings

__all__ = ["solve_scp"]


@dataclass(kw_only=True)
class _Iterate:
    """The accepted iterate u^k and what the engine knows at it."""

    u: np.ndarray
    ev: Evaluation
    merit: float
    lin: Linearization | None = None
    #: Whether ``lin`` is the linearisation at ``u`` (loaded into the model).
    linearised: bool = False
    #: Predicted decrease of the last accepted step (the Newton test's gate).
    last_predicted: float = math.inf


@dataclass(kw_only=True)
class _Trial:
    """A convex solve's candidate after the ratio test."""

    accepted: bool
    cand: np.ndarray
    ev: Evaluation
    merit: float
    actual: float
    rho: float
    step: float
    #: α when a rejected candidate was shortened to α·Δu and taken, else None.
    alpha: float | None = None
    record: dict[str, Any] = field(default_factory=dict)


def _newton_converged(
    model: ConvexModel, it: _Iterate, settings: SCPSettings, u_max: float
) -> bool:
    """Whether the model's Newton decrement at Δu = 0 already passes the stopping test.

    Only after a step whose own predicted decrease was below √tol: at the (at best
    quadratic) local rate no larger one is followed by one below tol, and the test then
    costs more than the solves it saves.
    """
    scale = max(1.0, abs(it.merit))
    if not (
        settings.newton_test
        and it.last_predicted <= math.sqrt(settings.tol_decrease) * scale
        and it.ev.total_violation == 0
    ):
        return False
    delta = newton_decrement(model.blocks, it.lin, u_max)
    return delta is not None and delta <= settings.tol_decrease * scale


def _solve(
    model: ConvexModel, solvers: list[str], fast: bool
) -> tuple[ConvexSolution, str, list[str], int, float]:
    """Try each solver in turn; the first usable answer wins.

    Returns the solution, its solver, the failures before it (``"NAME: status"``, with a
    failed fast re-solve in parentheses; the last attempt's own failure is the record's
    status, not listed), the number of attempts without a usable answer (fast re-solves
    counted) and the milliseconds of every attempt.
    """
    failed: list[str] = []
    n_failed, ms = 0, 0.0
    for solver in solvers:
        sol = solve_once(model, solver, fast)
        ms += sol.ms
        n_failed += bool(sol.fast_failure) + (not sol.usable)
        if sol.usable:
            break
        note = f" (fast: {sol.fast_failure})" if sol.fast_failure else ""
        failed.append(f"{solver}: {sol.status}{note}")
    if not sol.usable:
        failed.pop()
    return sol, solver, failed, n_failed, ms


def _backtrack(formulation, state, it: _Iterate, du, predicted, W, settings):
    """Shorter steps along a rejected Δu (``SCPSettings.backtracks``).

    The model is convex and, at a feasible iterate, exact at Δu = 0, so its decrease at
    α·Δu is at least α·predicted; the first α with an actual decrease of at least
    ``rho1``·α·predicted is taken. Returns ``(candidate, evaluation, merit, α)`` or None.
    """
    alpha = 1.0
    for _ in range(settings.backtracks):
        alpha *= settings.shrink
        cand = it.u + alpha * du
        ev_c = formulation.evaluate(state, cand, it.lin)
        merit_c = ev_c.merit(W)
        if math.isfinite(merit_c) and it.merit - merit_c >= settings.rho1 * alpha * predicted:
            return cand, ev_c, merit_c, alpha
    return None


def _try_step(formulation, state, it: _Iterate, du, predicted, step, W, settings) -> _Trial:
    """The ratio test of the candidate u^k + Δu, then backtracking if it is rejected."""
    cand = it.u + du
    ev_c = formulation.evaluate(state, cand, it.lin)
    merit_c = ev_c.merit(W)
    actual = it.merit - merit_c
    rho = actual / predicted
    accepted = rho >= settings.rho0 and math.isfinite(merit_c)
    trial = _Trial(
        accepted=accepted, cand=cand, ev=ev_c, merit=merit_c, actual=actual, rho=rho, step=step
    )
    if not accepted and settings.backtracks and it.ev.total_violation == 0:
        back = _backtrack(formulation, state, it, du, predicted, W, settings)
        if back is not None:
            cand, ev_c, merit_c, alpha = back
            actual = it.merit - merit_c
            # The ratio against α·predicted, the model's least decrease at α·Δu.
            trial = _Trial(
                accepted=True,
                cand=cand,
                ev=ev_c,
                merit=merit_c,
                actual=actual,
                rho=actual / (alpha * predicted),
                step=step * alpha,
                alpha=alpha,
            )
    trial.record = {
        "actual": trial.actual,
        "rho": trial.rho,
        "objective": trial.ev.objective,
        "violation": trial.ev.total_violation,
        "accepted": trial.accepted,
    }
    if trial.alpha is not None:
        trial.record.update(backtrack=trial.alpha, step=trial.step)
    return trial


def _next_radius(eta: float, trial: _Trial, settings: SCPSettings, eta_max: float) -> float:
    """The trust-region update after a ratio test (a backtracked step restarts from the
    length that worked, then grows or shrinks by its ratio)."""
    if trial.alpha is not None:
        eta = trial.step
    if not trial.accepted or trial.rho < settings.rho1:
        return eta * settings.shrink
    if trial.rho >= settings.rho2:
        return min(eta * settings.grow, eta_max)
    return eta


def solve_scp(
    formulation: Any,
    model: ConvexModel,
    state: Any,
    iterate0: np.ndarray,
    settings: SCPSettings,
    *,
    u_max: float,
) -> SCPResult:
    """Run trust-region SCP from ``iterate0``.

    ``formulation`` is a :class:`~scp_dzone.problem.formulation.Formulation` (the engine calls its
    ``evaluate`` and ``linearize`` only). At each accepted iterate the formulation linearises and
    the model's blocks load the linearisation (:meth:`~scp_dzone.engine.model.ConvexModel.load`); a
    candidate is evaluated with that linearisation as ``at``, so what the formulation keeps between
    iterates travels in it.

    The record of each convex solve has the columns ``iteration, radius, solver, solver_status,
    fast_failure`` (see :class:`~scp_dzone.engine.convex.ConvexSolution`), ``failed_solvers`` (the
    solvers tried before ``solver`` in this iteration, each ``"NAME: status"``, with the failed fast
    re-solve in parentheses), ``failed_attempts`` (how many attempts gave no usable answer, fast
    re-solves counted), ``elastic`` (whether the iterate violated a row, so that the model with
    slacks was solved, not its strict twin: :meth:`~scp_dzone.engine.model.ConvexModel.active`),
    ``solve_ms`` (of ``solver``'s attempt; the time of every attempt is in the result's
    ``solve_ms``), ``merit`` (true merit at the iterate), ``model_value`` (model merit at the
    candidate), ``predicted, actual, rho, objective`` (true objective at the candidate), ``slack``
    (sum of model slacks), ``violation`` (true, at the candidate), ``accepted``, ``backtrack`` (α
    when a rejected candidate was shortened to α·Δu and taken, see ``SCPSettings.backtracks``;
    ``rho`` is then against α·predicted) and ``step`` (‖Δu‖∞ of what was taken).

    Returns
    -------
    SCPResult
        ``status`` is ``"converged"`` (small predicted decrease, Newton decrement or step),
        ``"max_iterations"``, ``"radius_min"`` (the region collapsed), or
        ``"solver_failed"`` (no convex solve succeeded; the iterate is ``iterate0``).
    """
    W = settings.slack_penalty
    eta_max = settings.radius_max if settings.radius_max is not None else 2.0 * u_max
    eta = min(settings.radius_init if settings.radius_init is not None else u_max, eta_max)
    if model.penalty.value != W:  # cvxpy's checked assignment: 0.1 ms, 4 % of a 3x3 plan
        model.penalty.value = W
    solvers = solver_order(model, settings)

    u0 = np.array(iterate0, dtype=float)
    initial = formulation.evaluate(state, u0)
    it = _Iterate(u=u0, ev=initial, merit=initial.merit(W))
    path = [u0]
    records: list[dict[str, Any]] = []
    used: list[str] = []
    status, total_ms, any_success = "max_iterations", 0.0, False

    for k in range(settings.max_iterations):
        if not it.linearised:
            it.lin = formulation.linearize(state, it.u, it.ev)
            model.load(it.lin)
            it.linearised = True
            if _newton_converged(model, it, settings, u_max):
                status = "converged"
                break
        model.set_radius(eta)
        sol, solver, failed, n_failed, ms = _solve(model, solvers, settings.fast_resolve)
        total_ms += ms
        rec: dict[str, Any] = {
            "iteration": k,
            "radius": eta,
            "solver": solver,
            "solver_status": sol.status,
            "fast_failure": sol.fast_failure,
            "failed_solvers": "; ".join(failed),
            "failed_attempts": n_failed,
            "elastic": model.needs_slacks,
            "solve_ms": sol.ms,
            "merit": it.merit,
        }
        records.append(rec)
        if not sol.usable:
            rec.update(accepted=False)
            eta *= settings.shrink
            if eta < settings.radius_min:
                status = "radius_min" if any_success else "solver_failed"
                break
            continue
        any_success = True
        if solver not in used:
            used.append(solver)
        predicted = it.merit - sol.value
        step = float(np.max(np.abs(sol.du))) if sol.du.size else 0.0
        rec.update(model_value=sol.value, predicted=predicted, slack=sol.slack, step=step)
        if predicted <= settings.tol_decrease * max(1.0, abs(it.merit)):
            rec.update(accepted=False, objective=it.ev.objective, violation=it.ev.total_violation)
            status = "converged"
            break
        trial = _try_step(formulation, state, it, sol.du, predicted, step, W, settings)
        rec.update(trial.record)
        eta = _next_radius(eta, trial, settings, eta_max)
        if trial.accepted:
            it = _Iterate(
                u=trial.cand, ev=trial.ev, merit=trial.merit, lin=it.lin, last_predicted=predicted
            )
            path.append(it.u)
            # A step that changed the merit by less than the tolerance, and that the
            # model predicted well, is the last: another solve would only confirm it.
            if trial.step < settings.tol_step or (
                trial.rho >= settings.rho2
                and trial.actual <= settings.tol_decrease * max(1.0, abs(it.merit))
            ):
                status = "converged"
                break
        if eta < settings.radius_min:
            status = "radius_min"
            break

    return SCPResult(
        iterate=it.u,
        evaluation=it.ev,
        status=status,
        iterations=len(records),
        solve_ms=total_ms,
        records=records,
        solvers_used=used,
        initial=initial,
        path=path,
    )
