"""``reference-nlp``: the original one-step NLP (eq. opt_approx) handed to CasADi + IPOPT.

The peer every SCP formulation is compared against (``docs/maths/scp.md``): the same problem as
``paper-baseline``, but with nothing convexified,

::

    min_u  w1·Σ_j Tr(Y_j(x_{t+1})⁻¹) + w2·Σ_i ‖u_i‖₂
    s.t.   x_{t+1} = Φ x_t + Λ u_t,  |u|∞ ≤ u_max                       (variable bounds)
           ‖μ_l − x_i‖ − r_l − Φ⁻¹(1−ε₁)·√(a(x_i)ᵀΣ_l a(x_i)) ≥ 0    (eq. type_I_determin)
           ‖μ_k − x_i‖ − Φ⁻¹(1−ε₂)·√(aᵀΣ_k a) − δ_k·min(‖x_i − x_j‖, c_max) ≥ 0
                                                   (eqs. max_dist, type_II_determin, j ≠ i)
           ‖x_i − x_j‖ ≥ d (i < j), x_{t+1} in the workspace        (when the scenario asks)

with a(x) = (μ − x)/‖μ − x‖ evaluated at the *candidate* (not frozen), so aᵀ(μ − x) = ‖μ − x‖.
The rows follow :func:`scp_dzone.problem.restriction.row_layout` (for M = 1 the single comm row has
j = i, c* = 0), so :meth:`ReferenceNLP.evaluate` reuses
:func:`~scp_dzone.problem.restriction.row_margins`.

Details that keep the NLP the paper's problem:

* Tr(Y_j⁻¹) = Tr(Y_j)/det(Y_j) (2×2), with the information of :mod:`scp_dzone.maths.sensing`
  written out symbolically, min-range guard d = √(‖p‖² + m²) included: it agrees with
  :func:`~scp_dzone.maths.sensing.trace.posterior_trace` to rounding.
* The effort norm is non-smooth at u_i = 0, so it enters through its exact epigraph
  (t_i ≥ 0, t_i² ≥ ‖u_i‖², minimise w2·Σ t_i): same optimum, no smoothing
  (``effort_model="smooth"`` instead hands IPOPT √(‖u_i‖² + η²) − η, as a user would). With
  ``effort="squared"`` the term is w2·Σ‖u_i‖² and there are no t. Where an optimal u_i is 0
  (a robot held at a zone boundary) the epigraph row has a zero gradient there (no constraint
  qualification), so IPOPT converges slowly on such steps (u_i ends ~1e-8; see
  ``benchmarks/NOTES.md``).
* The authors' cap min(‖x_i − x_j‖, c_max) (CasADi ``fmin``) is non-smooth where a pair is at
  exactly c_max; IPOPT treats it as piecewise smooth, which is what the cap is. It is the
  non-convexity the SCP restriction removes; here it stays.
* Two distances get a guard ``sqrt(s + DISTANCE_GUARD²)`` so no derivative is NaN: the
  robot–zone-mean distance (singular only on the mean, which no feasible point reaches) and
  the robot–robot distance (singular when two robots coincide). The guard moves a margin by
  at most DISTANCE_GUARD²/(2·distance) (~5e-19 at distance 1); on the pair distance it errs
  on the conservative side. Inside √(aᵀΣa) the same guard adds DISTANCE_GUARD²·Tr(Σ)/2 to
  vᵀΣv, so γ stays smooth on the mean too.

It is a formulation whose engine is not SCP: :class:`ReferenceNLP` supplies the true values
(:meth:`ReferenceNLP.evaluate`) and, as its model, the IPOPT solver (:class:`NLPModel`, built
once per scenario shape in :meth:`ReferenceNLP.build`, every per-step datum (x, ẑ, P⁻) being an
NLP parameter), and its :meth:`~ReferenceNLP.engine` is :func:`ipopt_engine`, which only calls
that solver; nothing is linearised. The planner treats it like any other formulation (same
``PlanStep``, ``settings_in_force``, recovery: a failed IPOPT solve falls back to the escape or
zero control). CasADi is an optional extra (``pip install 'scp_dzone[reference]'``), imported
when the model is built.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from scp_dzone import sensing
from scp_dzone.engine.iterate import Evaluation, SCPResult
from scp_dzone.engine.settings import SCPSettings
from scp_dzone.errors import MissingExtraError, SettingsError
from scp_dzone.problem.formulation import Engine, Formulation
from scp_dzone.problem.guards import GuardLayout, guard_layout, guard_violation
from scp_dzone.problem.restriction import RowLayout, row_layout, row_margins, violation
from scp_dzone.problem.risk_model import Promise
from scp_dzone.problem.step import StepState, paper_objective
from scp_dzone.scenario import Scenario

__all__ = [
    "DISTANCE_GUARD",
    "NLPModel",
    "ReferenceNLP",
    "ReferenceNLPSettings",
    "ipopt_engine",
]

#: Guard ε of the distances ``sqrt(‖v‖² + ε²)`` in the danger rows (module docstring).
DISTANCE_GUARD = 1e-9
#: IPOPT return statuses taken as a solution.
_SUCCESS = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
#: IPOPT's linear solvers (``linear_solver`` option); only MUMPS ships with the CasADi wheels.
_LINEAR_SOLVERS = (
    "mumps",
    "ma27",
    "ma57",
    "ma77",
    "ma86",
    "ma97",
    "pardiso",
    "pardisomkl",
    "spral",
    "wsmp",
)


@dataclass(frozen=True, kw_only=True)
class ReferenceNLPSettings:
    """Settings of ``reference-nlp``.

    Parameters
    ----------
    effort : {"norm", "squared"}
        w2·Σ‖u_i‖₂ as in the paper, or w2·Σ‖u_i‖₂².
    tol : float
        IPOPT's convergence tolerance ``tol`` (also its ``constr_viol_tol``), in (0, 1e-2).
    max_iter : int
        IPOPT iteration cap.
    linear_solver : str
        IPOPT's ``linear_solver`` (MUMPS is the one bundled with CasADi).
    bound_relax : float
        IPOPT's ``bound_relax_factor`` in [0, 1e-2): 0 (the default here) keeps every row
        at ≥ −``tol``; IPOPT's own default is 1e-8.
    effort_model : {"epigraph", "smooth"}
        How the norm effort reaches IPOPT (``effort="norm"`` only): its exact epigraph
        (t_i ≥ 0, t_i² ≥ ‖u_i‖²), or the smooth w2·Σ(√(‖u_i‖² + η²) − η), η =
        ``smooth_eta``, which is below ‖u_i‖ by at most η per robot. Either way
        :meth:`ReferenceNLP.evaluate` reports the paper's objective.
    smooth_eta : float
        η of the smooth effort, in (0, 1e-2).
    """

    effort: str = "norm"
    tol: float = 1e-10
    max_iter: int = 500
    linear_solver: str = "mumps"
    bound_relax: float = 0.0
    effort_model: str = "epigraph"
    smooth_eta: float = 1e-6

    def __post_init__(self) -> None:
        if self.effort not in ("norm", "squared"):
            raise SettingsError("effort", self.effort, "must be 'norm' or 'squared'")
        if (
            isinstance(self.tol, bool)
            or not isinstance(self.tol, float | int)
            or not 0 < self.tol < 1e-2
        ):
            raise SettingsError("tol", self.tol, "must be a number in (0, 0.01)")
        if (
            isinstance(self.max_iter, bool)
            or not isinstance(self.max_iter, int)
            or self.max_iter < 1
        ):
            raise SettingsError("max_iter", self.max_iter, "must be an integer >= 1")
        if (
            isinstance(self.bound_relax, bool)
            or not isinstance(self.bound_relax, float | int)
            or not 0 <= self.bound_relax < 1e-2
        ):
            raise SettingsError("bound_relax", self.bound_relax, "must be a number in [0, 0.01)")
        if self.effort_model not in ("epigraph", "smooth"):
            raise SettingsError("effort_model", self.effort_model, "must be 'epigraph' or 'smooth'")
        if (
            isinstance(self.smooth_eta, bool)
            or not isinstance(self.smooth_eta, float | int)
            or not 0 < self.smooth_eta < 1e-2
        ):
            raise SettingsError("smooth_eta", self.smooth_eta, "must be a number in (0, 0.01)")
        if self.linear_solver not in _LINEAR_SOLVERS:
            raise SettingsError(
                "linear_solver",
                self.linear_solver,
                f"must be one of IPOPT's: {', '.join(_LINEAR_SOLVERS)}",
            )


@dataclass(kw_only=True)
class NLPModel:
    """The NLP built once per shape: the IPOPT solver and its fixed bounds.

    Decision ``w = [u (C order: u_1x, u_1y, u_2x, …), t (M, the norm effort's epigraph
    only)]``; parameter
    ``p = [x (C order), ẑ (C order), P⁻ entries (00, 01, 11) per target]``; constraints
    ``g = [danger-row margins (row_layout order), separation ‖x_i − x_j‖² − d² and workspace
    margins (:mod:`scp_dzone.problem.guards` order), t_i² − ‖u_i‖² (epigraph only)]``, all ≥ 0.

    Attributes
    ----------
    solver : casadi.Function
        ``nlpsol`` with IPOPT.
    lbx, ubx, lbg, ubg : ndarray
        Bounds of ``w`` and ``g``.
    objective, constraints : casadi.Function
        ``(w, p) -> f`` and ``(w, p) -> g``, the exact expressions IPOPT sees (for tests).
    n_u, n_t : int
        Sizes of the u and t parts of ``w``.
    """

    solver: Any
    lbx: np.ndarray
    ubx: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    objective: Any
    constraints: Any
    n_u: int
    n_t: int
    data: dict[str, Any] = field(default_factory=dict)


def _casadi():
    try:
        import casadi
    except ImportError:
        raise MissingExtraError("reference-nlp", "reference", "casadi") from None
    return casadi


def _trace_expr(ca, x1: list, z_hat, P_entries, sensor: sensing.SensorModel):
    """Σ_j Tr(Y_j(x1)⁻¹) symbolically, term by term as :mod:`scp_dzone.maths.sensing` computes
    it."""
    m2 = sensor.min_range**2
    total = 0
    for j in range(z_hat.shape[0] // 2):
        P00, P01, P11 = P_entries[3 * j], P_entries[3 * j + 1], P_entries[3 * j + 2]
        det = P00 * P11 - P01 * P01
        Y00, Y01, Y11 = P11 / det, -P01 / det, P00 / det  # (P⁻)⁻¹, closed form
        for xi, yi in x1:
            px, py = xi - z_hat[2 * j], yi - z_hat[2 * j + 1]
            d2 = px * px + py * py + m2  # min-range guard d = √(‖p‖² + m²)
            d = ca.sqrt(d2)
            f = sensor.range_peak * ca.exp(-sensor.range_decay * d) / d2
            g = sensor.bearing_peak * ca.exp(-sensor.bearing_decay * d) / (d2 * d2)
            Y00 = Y00 + f * px * px + g * py * py
            Y01 = Y01 + (f - g) * px * py
            Y11 = Y11 + f * py * py + g * px * px
        total = total + (Y00 + Y11) / (Y00 * Y11 - Y01 * Y01)
    return total


def _row_exprs(ca, x1: list, lay: RowLayout) -> list:
    """True margins of the danger rows at x1, direction a = a(x1) (not frozen)."""
    eps2 = DISTANCE_GUARD**2
    rows = []
    for r in range(lay.n):
        i, j = int(lay.robot[r]), int(lay.mate[r])
        vx, vy = lay.mu[r, 0] - x1[i][0], lay.mu[r, 1] - x1[i][1]
        vv = vx * vx + vy * vy
        S = lay.Sigma[r]
        vSv = S[0, 0] * vx * vx + (S[0, 1] + S[1, 0]) * vx * vy + S[1, 1] * vy * vy
        # aᵀ(μ − x) = ‖v‖ and aᵀΣa = vᵀΣv/‖v‖² with a = v/‖v‖, guarded (module docstring).
        gamma = lay.quantile[r] * ca.sqrt((vSv + eps2 * 0.5 * np.trace(S)) / (vv + eps2))
        margin = ca.sqrt(vv + eps2) - lay.offset[r] - gamma
        if lay.is_comm[r] and i != j:
            dx, dy = x1[i][0] - x1[j][0], x1[i][1] - x1[j][1]
            dist = ca.sqrt(dx * dx + dy * dy + eps2)
            # The authors' cap c* = min(‖x_i − x_j‖, c_max), non-smooth at c_max: the
            # symbolic twin of scp_dzone.maths.kernels.capped_distance.
            margin = margin - lay.delta[r] * ca.fmin(dist, lay.c_max)
        rows.append(margin)
    return rows


def _guard_exprs(x1: list, guards: GuardLayout | None) -> list:
    """Separation ‖x_i − x_j‖² − d² ≥ 0 (unfrozen, smooth: the same set as ‖x_i − x_j‖ ≥ d)
    and the workspace margins ≥ 0 at x1 (:mod:`scp_dzone.problem.guards`)."""
    if guards is None:
        return []
    rows = []
    for i, j in zip(guards.first, guards.second, strict=True):
        dx, dy = x1[i][0] - x1[j][0], x1[i][1] - x1[j][1]
        rows.append(dx * dx + dy * dy - guards.d**2)
    if guards.bounds is not None:
        xmax, nxmin, ymax, nymin = guards.bounds
        rows += [xmax - xi for xi, _ in x1] + [xi + nxmin for xi, _ in x1]
        rows += [ymax - yi for _, yi in x1] + [yi + nymin for _, yi in x1]
    return rows


class ReferenceNLP(Formulation):
    """The original one-step NLP of eq. opt_approx solved by IPOPT (module docstring).

    The decision is the controls u (M, 2) (the
    :class:`~scp_dzone.problem.formulation.Formulation` defaults with H = 1); the model is
    an :class:`NLPModel` and the engine :func:`ipopt_engine`. Of the engine settings only
    ``infeasible`` acts (the planner's escape control before the solve).
    """

    name = "reference-nlp"
    Settings = ReferenceNLPSettings
    #: Every executed step satisfies the deterministic rows with a = a(x), which imply the
    #: chance constraints (``docs/maths/halfspace.md``).
    risk_aware = True
    #: Its IPOPT model holds the zones' means, covariances and ε as constants, so it serves
    #: one scenario only: a group of robots (failure-aware planning,
    #: :mod:`scp_dzone.problem.team`) whose comm bound changes every step cannot reuse it.
    splittable = False

    def __init__(self, scenario: Scenario, settings: ReferenceNLPSettings):
        super().__init__(scenario, settings)
        self.layout = row_layout(scenario)
        self.guards = guard_layout(scenario)

    def promise(self) -> Promise | None:
        """The paper's rows at the scenario's ε (the NLP's constraints are these, unfrozen)."""
        return Promise(rows=self.layout) if self.layout.n else None

    def engine(self) -> Engine:
        """:func:`ipopt_engine`: IPOPT on the model of :meth:`build`, in place of SCP."""
        return ipopt_engine

    def build(self, scenario: Scenario) -> NLPModel:
        """Build the IPOPT solver for the scenario's shape (all step data are parameters).

        Raises
        ------
        MissingExtraError
            If CasADi is not installed.
        """
        ca = _casadi()
        M, N, lay, s = scenario.M, scenario.N, self.layout, self.settings
        u_max, w = scenario.robots.u_max, scenario.weights
        Phi, Lam = scenario.dynamics.Phi, scenario.dynamics.Lambda
        u = ca.SX.sym("u", 2 * M)
        x = ca.SX.sym("x", 2 * M)
        z_hat = ca.SX.sym("z_hat", 2 * N)
        P_entries = ca.SX.sym("P_prior", 3 * N)
        p = ca.vertcat(x, z_hat, P_entries)
        # x_{t+1} = Φ x_t + Λ u_t per robot (eq. opt_approx_dynamics).
        x1 = [
            tuple(
                sum(Phi[a, b] * x[2 * i + b] + Lam[a, b] * u[2 * i + b] for b in range(2))
                for a in range(2)
            )
            for i in range(M)
        ]
        f = w.trace * _trace_expr(ca, x1, z_hat, P_entries, scenario.sensor)
        g = _row_exprs(ca, x1, lay) + _guard_exprs(x1, self.guards)
        if s.effort == "norm" and s.effort_model == "smooth":
            dec = u
            eta = float(s.smooth_eta)
            f = f + w.effort * sum(
                ca.sqrt(u[2 * i] ** 2 + u[2 * i + 1] ** 2 + eta * eta) - eta for i in range(M)
            )
            n_t = 0
        elif s.effort == "norm":
            t = ca.SX.sym("t", M)
            dec = ca.vertcat(u, t)
            f = f + w.effort * ca.sum1(t)
            # Exact epigraph of ‖u_i‖₂: t_i ≥ 0 (bound), t_i² − ‖u_i‖² ≥ 0.
            g += [t[i] ** 2 - u[2 * i] ** 2 - u[2 * i + 1] ** 2 for i in range(M)]
            n_t = M
        else:
            dec = u
            f = f + w.effort * ca.sumsqr(u)
            n_t = 0
        g_vec = ca.vertcat(*g) if g else ca.SX(0, 1)
        opts = {
            "print_time": False,
            "error_on_fail": False,
            "ipopt": {
                "print_level": 0,
                "sb": "yes",
                "tol": float(s.tol),
                # IPOPT's default 1e-4 would let rows end up visibly violated.
                "constr_viol_tol": float(s.tol),
                # Default no bound relaxation: rows end ≥ −constr_viol_tol, inside
                # FEASIBILITY_TOL.
                "bound_relax_factor": float(s.bound_relax),
                "max_iter": s.max_iter,
                "linear_solver": s.linear_solver,
                "hessian_approximation": "exact",
            },
        }
        nlp = {"x": dec, "p": p, "f": f, "g": g_vec}
        solver = ca.nlpsol("reference_nlp", "ipopt", nlp, opts)
        t_max = math.sqrt(2.0) * u_max  # ‖u_i‖₂ ≤ √2·u_max under the box
        lbx = np.concatenate([np.full(2 * M, -u_max), np.zeros(n_t)])
        ubx = np.concatenate([np.full(2 * M, u_max), np.full(n_t, t_max)])
        n_g = g_vec.shape[0]
        return NLPModel(
            solver=solver,
            lbx=lbx,
            ubx=ubx,
            lbg=np.zeros(n_g),
            ubg=np.full(n_g, np.inf),
            objective=ca.Function("objective", [dec, p], [f]),
            constraints=ca.Function("constraints", [dec, p], [g_vec]),
            n_u=2 * M,
            n_t=n_t,
        )

    def parameters(self, state: StepState) -> np.ndarray:
        """The NLP parameter vector ``p`` of a step (layout in :class:`NLPModel`)."""
        Pp = state.P_prior
        return np.concatenate(
            [
                state.x.ravel(),
                state.z_hat.ravel(),
                np.stack([Pp[:, 0, 0], Pp[:, 0, 1], Pp[:, 1, 1]], axis=1).ravel(),
            ]
        )

    def decision(self, u: np.ndarray) -> np.ndarray:
        """The NLP decision ``w`` for controls ``u`` (t_i = ‖u_i‖ for the norm effort)."""
        u = np.asarray(u, dtype=float).reshape(self.scenario.M, 2)
        if self.settings.effort == "norm" and self.settings.effort_model == "epigraph":
            return np.concatenate([u.ravel(), np.linalg.norm(u, axis=1)])
        return u.ravel().copy()

    def evaluate(self, state: StepState, iterate: np.ndarray, at: Any = None) -> Evaluation:
        """True objective (effort per the settings) and row violations at ``iterate`` = u."""
        u = self.control(iterate)
        objective = paper_objective(self.scenario, state, u, effort=self.settings.effort)
        x1 = self.next_positions(state, u)
        g_viol = guard_violation(self.guards, x1[None])[1]
        if not self.layout.n:
            return Evaluation(objective=objective, violation=g_viol)
        margin = row_margins(self.layout, x1)
        return Evaluation(
            objective=objective, violation=np.concatenate([violation(margin), g_viol])
        )


def ipopt_engine(
    problem: ReferenceNLP,
    model: NLPModel,
    state: StepState,
    iterate0: np.ndarray,
    settings: SCPSettings,
) -> SCPResult:
    """Run IPOPT from ``iterate0``; never raises for solver trouble.

    ``settings`` (the SCP engine's) does not apply. Status ``"converged"`` when IPOPT
    reports Solve_Succeeded or Solved_To_Acceptable_Level, else ``"solver_failed"`` (the
    planner then falls back to the escape or zero control) with ``iterate0`` returned.
    """
    M, u_max = problem.scenario.M, problem.scenario.robots.u_max
    initial = problem.evaluate(state, iterate0)
    u0 = np.clip(np.asarray(iterate0, dtype=float).reshape(M, 2), -u_max, u_max)
    t0 = time.perf_counter()
    try:
        sol = model.solver(
            x0=problem.decision(u0),
            p=problem.parameters(state),
            lbx=model.lbx,
            ubx=model.ubx,
            lbg=model.lbg,
            ubg=model.ubg,
        )
        stats = model.solver.stats()
        ipopt_status = str(stats.get("return_status", "unknown"))
        iterations = int(stats.get("iter_count", 0))
        u = np.asarray(sol["x"], dtype=float).ravel()[: model.n_u].reshape(M, 2)
        ok = ipopt_status in _SUCCESS and bool(np.all(np.isfinite(u)))
    except RuntimeError as exc:  # CasADi evaluation errors surface as RuntimeError
        ipopt_status, iterations, u, ok = f"error: {exc}".splitlines()[0], 0, u0, False
    ms = 1e3 * (time.perf_counter() - t0)
    if ok:
        # IPOPT honours the box up to rounding; clip so |u|∞ ≤ u_max holds exactly.
        u = np.clip(u, -u_max, u_max)
        ev = problem.evaluate(state, u)
    else:
        u, ev = u0, problem.evaluate(state, u0)
    record = {
        "iteration": 0,
        "solver": "IPOPT",
        "solver_status": ipopt_status,
        "solve_ms": ms,
        "merit": initial.objective,
        "objective": ev.objective,
        "violation": ev.total_violation,
        "accepted": ok,
        "ipopt_iterations": iterations,
        "step": float(np.max(np.abs(u - u0))) if u.size else 0.0,
    }
    return SCPResult(
        iterate=u,
        evaluation=ev,
        status="converged" if ok else "solver_failed",
        iterations=iterations,
        solve_ms=ms,
        records=[record],
        solvers_used=["IPOPT"] if ok else [],
        initial=initial,
    )
