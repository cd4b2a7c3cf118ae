"""Sequential convex programming: the trust-region engine and the protocol it drives.

DESIGN §3. A formulation builds a convex model once per shape (a DPP cvxpy problem made of
blocks, :mod:`scp_dzone.blocks`); at iterate u^k it evaluates its true objective and
violations and linearises, the model's blocks load their parameters from that
linearisation, and the engine solves the model inside a trust region ‖u − u^k‖∞ ≤ η and
accepts or rejects the candidate by the ratio

    ρ = (merit(u^k) − merit(u)) / (merit(u^k) − model(u)),   merit = objective + W·violation,

(SCvx): ρ < ρ₀ reject and shrink, ρ < ρ₁ accept and shrink, ρ ≥ ρ₂ accept and grow. The
merit is the formulation's *true* non-convex objective plus an exact L1 penalty on the true
constraint violation, so a step the model over-promises is caught, whatever the model.

Where the iterate violates a danger constraint (a robot starts inside a zone, noise pushed
it in), the formulation lets that row take a non-negative slack priced by the same W
(elastic mode), so the step moves it out as fast as the bounds allow. Solver trouble
shrinks the region and retries, then falls back to the next solver; the engine itself
never raises for it: it returns what it has, with the status and a record of every try.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any, Protocol, runtime_checkable

import cvxpy as cp
import numpy as np
import pandas as pd

from .convex import ConvexSolution, installed_solvers, solve_once, solver_order
from .decrement import newton_decrement
from .errors import SettingsError

__all__ = [
    "ConvexModel",
    "ConvexSolution",
    "Evaluation",
    "FormulationProtocol",
    "Linearization",
    "SCPResult",
    "SCPSettings",
    "assign",
    "solve_scp",
]


@dataclass(frozen=True, kw_only=True)
class SCPSettings:
    """Settings of the trust-region SCP engine (DESIGN §3 anchor defaults).

    Parameters
    ----------
    rho0, rho1, rho2 : float
        Ratio thresholds: reject below ``rho0``; accept and shrink below ``rho1``; accept
        and grow from ``rho2``.
    shrink, grow : float
        Trust-region factors (``shrink`` in (0, 1), ``grow`` > 1).
    radius_init : float, optional
        Initial η; default the scenario's ``u_max``.
    radius_min, radius_max : float, optional
        Clamp [η_lb, η_ub]; ``radius_max`` defaults to 2 ``u_max``. Stop when η < η_lb.
    max_iterations : int
        Cap on convex solves per planning step.
    tol_decrease : float
        Stop when the predicted decrease is below ``tol_decrease · max(1, |merit|)``.
    tol_step : float
        Stop after an accepted step with ‖Δu‖∞ below this.
    slack_penalty : float
        W of the exact L1 penalty (elastic mode); must exceed the constraint multipliers.
    solver : str
        First solver; ``"auto"`` lets the formulation choose (OSQP for a QP, else Clarabel).
    fallback_solvers : tuple of str
        Tried in order when the first fails (only the installed ones).
    infeasible : {"elastic", "escape"}
        What to do when the current position violates a danger constraint: the elastic
        step (default), or the paper's one-step escape control (its hardware fix).
    fast_resolve : bool
        Re-solve with Clarabel directly from cvxpy's compiled parameter map
        (:mod:`scp_dzone.fastsolve`, same answer, about 3x less overhead); ``False`` goes
        through ``Problem.solve`` every time.
    newton_test : bool
        After an accepted step whose predicted decrease was below √tol_decrease (relative),
        stop without a convex solve when the model's Newton decrement at the new iterate
        (:mod:`scp_dzone.decrement`) passes the ``tol_decrease`` test; ``False`` always
        confirms convergence by a solve.
    backtracks : int
        When a step from a feasible iterate is rejected (ρ < ``rho0``), try up to this many
        shorter steps α·Δu along it, α = ``shrink``, ``shrink``², …, before solving again
        with a smaller radius; accept the first whose actual decrease is at least
        ``rho1``·α·predicted. Each such point is a convex combination of the iterate and the
        rejected candidate, both in the convex restriction, so it is in the restriction too
        and satisfies the true constraints; it costs an evaluation instead of a solve.
        0 disables it.
    """

    rho0: float = 0.0
    rho1: float = 0.1
    rho2: float = 0.7
    shrink: float = 0.5
    grow: float = 2.0
    radius_init: float | None = None
    radius_min: float = 1e-6
    radius_max: float | None = None
    max_iterations: int = 30
    tol_decrease: float = 1e-5
    tol_step: float = 1e-7
    slack_penalty: float = 1e3
    solver: str = "auto"
    fallback_solvers: tuple[str, ...] = ("CLARABEL", "SCS")
    infeasible: str = "elastic"
    fast_resolve: bool = True
    newton_test: bool = True
    backtracks: int = 2

    def __post_init__(self) -> None:
        if not (self.rho0 <= self.rho1 <= self.rho2 < 1):
            raise SettingsError(
                "rho0/rho1/rho2", (self.rho0, self.rho1, self.rho2), "need rho0 <= rho1 <= rho2 < 1"
            )
        if not 0 < self.shrink < 1:
            raise SettingsError("shrink", self.shrink, "must lie in (0, 1)")
        if not self.grow > 1:
            raise SettingsError("grow", self.grow, "must be > 1")
        for name in ("radius_init", "radius_max"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0):
                raise SettingsError(name, v, "must be a finite number > 0")
        if not self.radius_min > 0:
            raise SettingsError("radius_min", self.radius_min, "must be > 0")
        if not (isinstance(self.max_iterations, int) and self.max_iterations >= 1):
            raise SettingsError("max_iterations", self.max_iterations, "must be an integer >= 1")
        if isinstance(self.backtracks, bool) or not (
            isinstance(self.backtracks, int) and self.backtracks >= 0
        ):
            raise SettingsError("backtracks", self.backtracks, "must be an integer >= 0")
        if not self.slack_penalty > 0:
            raise SettingsError("slack_penalty", self.slack_penalty, "must be > 0")
        if self.infeasible not in ("elastic", "escape"):
            raise SettingsError("infeasible", self.infeasible, "must be 'elastic' or 'escape'")
        installed = ", ".join(sorted(installed_solvers()))
        if not (
            isinstance(self.solver, str) and self.solver.upper() in installed_solvers() | {"AUTO"}
        ):
            raise SettingsError(
                "solver", self.solver, f"must be 'auto' or an installed solver ({installed})"
            )
        names = self.fallback_solvers
        if not isinstance(names, list | tuple) or not all(isinstance(s, str) for s in names):
            raise SettingsError("fallback_solvers", names, "must be a list of solver names")
        for s in names:
            if s.upper() not in installed_solvers():
                raise SettingsError(
                    "fallback_solvers", names, f"{s!r} is not installed (installed: {installed})"
                )

    @classmethod
    def field_names(cls) -> set[str]:
        return {f.name for f in fields(cls)}


@dataclass(kw_only=True)
class ConvexModel:
    """A parametrised convex subproblem, built once per problem shape from blocks.

    Attributes
    ----------
    problem : cvxpy.Problem
        DPP problem; its value at the solution is the model merit (objective model plus
        W times the slacks).
    du : cvxpy.Variable
        The step from the iterate (shifted variable, so that products of parameters can
        be folded into one parameter; DESIGN §3). Its shape is the iterate's.
    penalty : cvxpy.Parameter
        Exact-penalty weight W, set by the engine.
    slack : cvxpy.Variable or None
        Elastic slacks, for the record.
    solvers : tuple of str
        Solver preference for ``solver="auto"``.
    blocks : tuple
        The building blocks (:mod:`scp_dzone.blocks`); each loads its own parameters.
    trust : TrustRegion
        The block that owns the trust region (:meth:`set_radius`).
    strict : cvxpy.Problem or None
        The same problem without the elastic slacks (None when the model has no elastic
        block). Where the iterate violates no row every slack is bounded by 0, so both
        problems have the same solutions, and the strict one is smaller: at 12 robots it
        has half the variables and 40 % fewer rows, and Clarabel solves it in about half
        the time (the zero-width slack boxes also slow an interior-point method down).
    elastic : tuple
        The elastic blocks (:class:`~scp_dzone.restriction.ElasticRows`); each knows after
        :meth:`load` whether the iterate violates one of its rows.
    data : dict
        The engine's cache for this model (the fast re-solvers of both problems).
    """

    problem: cp.Problem
    du: cp.Variable
    penalty: cp.Parameter
    slack: cp.Variable | None = None
    solvers: tuple[str, ...] = ("CLARABEL",)
    blocks: tuple[Any, ...] = ()
    trust: Any = None
    strict: cp.Problem | None = None
    elastic: tuple[Any, ...] = ()
    data: dict[str, Any] = field(default_factory=dict)

    @property
    def needs_slacks(self) -> bool:
        """Whether the loaded iterate violates a row of an elastic block, so that only the
        problem with slacks admits it (:meth:`active`)."""
        return any(b.active for b in self.elastic)

    def active(self) -> tuple[cp.Problem, cp.Variable | None]:
        """The problem to solve at the loaded iterate and its slack variable: the strict
        twin when no row is violated, else the problem with slacks."""
        if self.strict is None or self.needs_slacks:
            return self.problem, self.slack
        return self.strict, None

    def block(self, kind: type) -> Any:
        """The first block of type ``kind`` (None if the model has none)."""
        return next((b for b in self.blocks if isinstance(b, kind)), None)

    def load(self, linearization: Linearization) -> None:
        """Set every parameter at the linearisation's iterate (each block its own)."""
        for b in self.blocks:
            b.load(linearization)

    def set_radius(self, radius: float) -> None:
        """Set the trust-region radius η (after :meth:`load` at this iterate)."""
        self.trust.set_radius(radius)


@dataclass(kw_only=True)
class Evaluation:
    """True (non-convex) values at a candidate: the objective and the violations.

    ``violation`` holds one non-negative entry per constraint row, in the units the model's
    slacks use, so that ``objective + W·sum(violation)`` at the iterate equals the model's
    value at Δu = 0. A formulation returns a subclass with typed fields for what it
    computed on the way (positions, rows) and reuses in :meth:`FormulationProtocol.linearize`.
    """

    objective: float
    violation: np.ndarray

    @property
    def total_violation(self) -> float:
        return float(np.sum(self.violation))

    def merit(self, penalty: float) -> float:
        return self.objective + penalty * self.total_violation


@dataclass(frozen=True, kw_only=True)
class Linearization:
    """What the convex model's blocks read at an iterate; a formulation subclasses it with
    the fields its blocks document (:mod:`scp_dzone.blocks`).

    Attributes
    ----------
    iterate : ndarray (H·M, 2)
        u^k, stage-major.
    positions : ndarray (H·M, 2)
        x^k of every stage under the dynamics.
    """

    iterate: np.ndarray
    positions: np.ndarray


@runtime_checkable
class FormulationProtocol(Protocol):
    """What the engine needs of a formulation (:class:`scp_dzone.formulation.Formulation`
    documents the contract and implements the defaults).

    ``state`` is the planner's :class:`~scp_dzone.problem.StepState`; an iterate is a float
    array of the shape of :attr:`ConvexModel.du`.
    """

    name: str

    def build(self, scenario: Any) -> ConvexModel: ...

    def evaluate(
        self, state: Any, iterate: np.ndarray, at: Linearization | None = None
    ) -> Evaluation: ...

    def linearize(
        self, state: Any, iterate: np.ndarray, evaluation: Evaluation
    ) -> Linearization: ...


@dataclass(kw_only=True)
class SCPResult:
    """Outcome of one SCP solve: the final iterate, its evaluation and the full record
    (``path`` holds the start and every accepted iterate, in order)."""

    iterate: np.ndarray
    evaluation: Evaluation
    status: str
    iterations: int
    solve_ms: float
    records: list[dict[str, Any]]
    solvers_used: list[str]
    initial: Evaluation
    path: list[np.ndarray] = field(default_factory=list)

    @property
    def failed_solves(self) -> int:
        """Convex solve attempts without a usable answer (the fast re-solve's included):
        those a retry or another solver recovered, and iterations that none answered."""
        return sum(r.get("failed_attempts", 0) for r in self.records)

    @property
    def history(self) -> pd.DataFrame:
        """One row per convex solve (see :func:`solve_scp` for the columns)."""
        return pd.DataFrame.from_records(self.records, columns=_HISTORY_COLUMNS)


_HISTORY_COLUMNS = [
    "iteration",
    "radius",
    "solver",
    "solver_status",
    "fast_failure",
    "failed_solvers",
    "failed_attempts",
    "elastic",
    "solve_ms",
    "merit",
    "model_value",
    "predicted",
    "actual",
    "rho",
    "objective",
    "slack",
    "violation",
    "accepted",
    "backtrack",
    "step",
]


def assign(param: cp.Parameter, value: Any) -> None:
    """Set a parameter's value inside the SCP loop.

    cvxpy validates every assignment (shape, sign, symmetry: a few ``allclose`` calls),
    about 0.1 ms per parameter — more than a fast re-solve costs in total. The first
    assignment of each parameter goes through that validation; later ones, made by the same
    formulation code with arrays of the same shape, keep only the checks that cost one pass
    over the array: the shape, and the sign of a ``nonneg``/``nonpos`` parameter (a negative
    value in a ``nonneg`` one, e.g. a comm row's selector, would make the model's rows
    non-conservative, or the problem no longer DPP-convex, without any error).

    Raises
    ------
    ValueError
        The shape differs from the parameter's, or the sign breaks its attribute.
    """
    if param.value is None:
        param.value = value
        return
    arr = np.asarray(value, dtype=float)
    if arr.shape != param.shape:
        raise ValueError(f"parameter {param.name()} expects shape {param.shape}, got {arr.shape}")
    sign = _sign_of(param)
    # ``not (min >= 0)`` also rejects NaN, which cvxpy's own sign check lets through.
    if sign > 0 and arr.size and not arr.min() >= 0:
        raise ValueError(f"parameter {param.name()} is nonneg; got min {float(arr.min())!r}")
    if sign < 0 and arr.size and not arr.max() <= 0:
        raise ValueError(f"parameter {param.name()} is nonpos; got max {float(arr.max())!r}")
    param._value = arr


def _sign_of(param: cp.Parameter) -> int:
    """+1 for a ``nonneg``/``pos`` parameter, -1 for ``nonpos``/``neg``, 0 otherwise."""
    attrs = param.attributes
    if attrs.get("nonneg") or attrs.get("pos"):
        return 1
    if attrs.get("nonpos") or attrs.get("neg"):
        return -1
    return 0


def _backtrack(formulation, state, lin, u, du, merit, predicted, W, settings):
    """Shorter steps along a rejected Δu (``SCPSettings.backtracks``).

    The model is convex and, at a feasible iterate, exact at Δu = 0, so its decrease at
    α·Δu is at least α·predicted; the first α with an actual decrease of at least
    ``rho1``·α·predicted is taken. Returns ``(candidate, evaluation, merit, α)`` or None.
    """
    alpha = 1.0
    for _ in range(settings.backtracks):
        alpha *= settings.shrink
        cand = u + alpha * du
        ev_c = formulation.evaluate(state, cand, lin)
        merit_c = ev_c.merit(W)
        if math.isfinite(merit_c) and merit - merit_c >= settings.rho1 * alpha * predicted:
            return cand, ev_c, merit_c, alpha
    return None


def solve_scp(
    formulation: FormulationProtocol,
    model: ConvexModel,
    state: Any,
    iterate0: np.ndarray,
    settings: SCPSettings,
    *,
    u_max: float,
) -> SCPResult:
    """Run trust-region SCP from ``iterate0``.

    At each accepted iterate the formulation linearises and the model's blocks load the
    linearisation (:meth:`ConvexModel.load`); a candidate is evaluated with that
    linearisation as ``at``, so what the formulation keeps between iterates travels in it.

    The record of each convex solve has the columns ``iteration, radius, solver,
    solver_status, fast_failure`` (see :class:`ConvexSolution`), ``failed_solvers`` (the
    solvers tried before ``solver`` in this iteration, each ``"NAME: status"``, with the
    failed fast re-solve in parentheses), ``failed_attempts`` (how many attempts gave no
    usable answer, fast re-solves counted), ``elastic`` (whether the iterate violated a
    row, so that the model with slacks was solved, not its strict twin:
    :meth:`ConvexModel.active`), ``solve_ms`` (of ``solver``'s attempt; the
    time of every attempt is in the result's ``solve_ms``), ``merit`` (true
    merit at the iterate), ``model_value`` (model merit at the candidate), ``predicted,
    actual, rho, objective`` (true objective at the candidate), ``slack`` (sum of model
    slacks), ``violation`` (true, at the candidate), ``accepted``, ``backtrack`` (α when a
    rejected candidate was shortened to α·Δu and taken, see ``SCPSettings.backtracks``;
    ``rho`` is then against α·predicted) and ``step`` (‖Δu‖∞ of what was taken).

    Returns
    -------
    SCPResult
        ``status`` is ``"converged"`` (small predicted decrease, Newton decrement or step),
        ``"max_iterations"``,
        ``"radius_min"`` (the region collapsed), or ``"solver_failed"`` (no convex solve
        succeeded; the iterate is ``iterate0``).
    """
    W = settings.slack_penalty
    eta_max = settings.radius_max if settings.radius_max is not None else 2.0 * u_max
    eta = min(settings.radius_init if settings.radius_init is not None else u_max, eta_max)
    if model.penalty.value != W:  # cvxpy's checked assignment: 0.1 ms, 4 % of a 3x3 plan
        model.penalty.value = W
    solvers = solver_order(model, settings)

    u = np.array(iterate0, dtype=float)
    ev = initial = formulation.evaluate(state, u)
    lin: Linearization | None = None
    path = [u]
    merit = ev.merit(W)
    records: list[dict[str, Any]] = []
    used: list[str] = []
    status, total_ms, linearised = "max_iterations", 0.0, False
    last_predicted = math.inf  # of the last accepted step (the Newton test's gate)
    any_success = False

    for k in range(settings.max_iterations):
        if not linearised:
            lin = formulation.linearize(state, u, ev)
            model.load(lin)
            linearised = True
            # Only after a step whose own predicted decrease was below √tol: at the
            # (at best quadratic) local rate no larger one is followed by one below tol,
            # and the test then costs more than the solves it saves.
            scale = max(1.0, abs(merit))
            if (
                settings.newton_test
                and last_predicted <= math.sqrt(settings.tol_decrease) * scale
                and ev.total_violation == 0
            ):
                delta = newton_decrement(model.blocks, lin, u_max)
                if delta is not None and delta <= settings.tol_decrease * scale:
                    status = "converged"
                    break
        model.set_radius(eta)
        # Try each solver in turn; the first usable answer wins. The attempts before it
        # are recorded, so a failure that a fallback solver recovered is never lost.
        failed: list[str] = []
        n_failed = 0  # attempts without a usable answer, the fast re-solves included
        for solver in solvers:
            sol = solve_once(model, solver, settings.fast_resolve)
            total_ms += sol.ms
            n_failed += bool(sol.fast_failure) + (not sol.usable)
            if sol.usable:
                break
            fast = f" (fast: {sol.fast_failure})" if sol.fast_failure else ""
            failed.append(f"{solver}: {sol.status}{fast}")
        if not sol.usable:
            failed.pop()  # the last attempt's failure is this record's own status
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
            "merit": merit,
        }
        if not sol.usable:
            rec.update(accepted=False)
            records.append(rec)
            eta *= settings.shrink
            if eta < settings.radius_min:
                status = "radius_min" if any_success else "solver_failed"
                break
            continue
        any_success = True
        if solver not in used:
            used.append(solver)
        du, model_value = sol.du, sol.value
        predicted = merit - model_value
        step = float(np.max(np.abs(du))) if du.size else 0.0
        rec.update(model_value=model_value, predicted=predicted, slack=sol.slack, step=step)
        if predicted <= settings.tol_decrease * max(1.0, abs(merit)):
            rec.update(accepted=False, objective=ev.objective, violation=ev.total_violation)
            records.append(rec)
            status = "converged"
            break
        cand = u + du
        ev_c = formulation.evaluate(state, cand, lin)
        merit_c = ev_c.merit(W)
        actual = merit - merit_c
        rho = actual / predicted
        accepted = rho >= settings.rho0 and math.isfinite(merit_c)
        rec.update(
            actual=actual,
            rho=rho,
            objective=ev_c.objective,
            violation=ev_c.total_violation,
            accepted=accepted,
        )
        if not accepted and settings.backtracks and ev.total_violation == 0:
            back = _backtrack(formulation, state, lin, u, du, merit, predicted, W, settings)
            if back is not None:
                cand, ev_c, merit_c, alpha = back
                actual = merit - merit_c
                # The ratio against α·predicted, the model's least decrease at α·Δu.
                rho = actual / (alpha * predicted)
                step *= alpha
                accepted = True
                rec.update(backtrack=alpha, actual=actual, rho=rho, objective=ev_c.objective,
                           violation=ev_c.total_violation, accepted=True, step=step)  # fmt: skip
                eta = step  # the length that worked, grown or shrunk below by its ratio
        records.append(rec)
        if not accepted:
            eta *= settings.shrink
        else:
            u, ev, merit, linearised = cand, ev_c, merit_c, False
            last_predicted = predicted
            path.append(u)
            if rho < settings.rho1:
                eta *= settings.shrink
            elif rho >= settings.rho2:
                eta = min(eta * settings.grow, eta_max)
            # A step that changed the merit by less than the tolerance, and that the
            # model predicted well, is the last: another solve would only confirm it.
            if step < settings.tol_step or (
                rho >= settings.rho2 and actual <= settings.tol_decrease * max(1.0, abs(merit))
            ):
                status = "converged"
                break
        if eta < settings.radius_min:
            status = "radius_min"
            break
    else:
        status = "max_iterations"

    return SCPResult(
        iterate=u,
        evaluation=ev,
        status=status,
        iterations=len(records),
        solve_ms=total_ms,
        records=records,
        solvers_used=used,
        initial=initial,
        path=path,
    )
