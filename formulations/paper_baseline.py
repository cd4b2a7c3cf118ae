"""``paper-baseline``: the paper's one-step problem, eq. opt_approx, solved by SCP.

    min_u  w1·Tr(P_{t+1}(x_{t+1})) + w2·Σ_i ‖u_i‖₂
    s.t.   x_{t+1} = Φ x_t + Λ u_t,  |u|∞ ≤ u_max,
           g_{S_l}(x_{i,t+1}) ≥ 0 (eq. type_I_determin),
           h_{C_k}(x_{i,t+1}) ≥ 0 (eq. type_II_determin).

Convex model at iterate u^k (step Δu = u − u^k, DESIGN §3):

* trace, ``surrogate="linear"`` (default): first-order Taylor w1·(f^k + ∇fᵀΛΔu);
* trace, ``surrogate="information"``: the information matrices Y_j(x) linearised at the
  iterate, Tr(Y_j⁻¹) kept exact (cvxpy ``tr_inv``, an SDP for Clarabel, or its exact
  second-order-cone form; :mod:`formulations.surrogate`). Convex, DPP, and equal to the
  true trace at Δu = 0; it has curvature of its own, 2·Tr(P G_a P G_b P) (a Gauss–Newton
  term: what it lacks is the curvature of Y(x) itself).
* curvature (``curvature="hessian"``, default): the proximal term ½‖LΔu‖² with LᵀL the
  positive semidefinite part of (true Hessian of w1·Tr(P) − the trace model's own Hessian
  at Δu = 0): all of the true Hessian's PSD part for the linear model, the missing part for
  the information model. The true Hessian is a finite difference of the analytic gradient.
  Any PSD term keeps the model convex and the ratio test honest; this one makes SCP take
  Newton-like steps where the trace is convex and trust-region steps where it is not.
  ``curvature="none"`` leaves it out. (Measured on the benchmark states: with the
  information model the correction cuts the median iterations from 4 to 3 at 3×3 and from
  16 to 8 at 6×6; adding the full PSD Hessian instead double-counts and was slower.)
* danger rows: the frozen-direction restriction of :mod:`scp_dzone.restriction`, with
  elastic slacks on the rows the iterate violates;
* effort kept exact (second-order cone), or squared (``effort="squared"``), which makes the
  subproblem a QP that OSQP takes when there are no comm-zone cones (linear surrogate).

The class is written for a horizon of H stages (:mod:`formulations.multi_step` sets H and
the stage weights); here H = 1. The iterate the engine steps is the stage-major stack of
the controls, shape (H·M, 2): (M, 2) here.
"""

from __future__ import annotations

from dataclasses import dataclass

import cvxpy as cp
import numpy as np

from scp_dzone.errors import SettingsError
from scp_dzone.planner import StepState, next_positions
from scp_dzone.restriction import linearize_rows, row_layout
from scp_dzone.scenario import Scenario
from scp_dzone.scp import ConvexModel, Evaluation, assign

from .base import Formulation
from .curvature import gradient_and_hessian, psd_factor
from .surrogate import (
    control_map,
    information_linearization,
    information_model_hessian,
    information_trace_model,
    path_gradient,
    propagate,
    trace_gradient,
)

__all__ = ["PaperBaseline", "PaperBaselineSettings"]

#: Rows violated by less than this at the iterate count as satisfied (solver noise).
FEASIBILITY_TOL = 1e-9
#: Upper bound of an active elastic slack (a finite stand-in for +inf that solvers accept).
SLACK_CAP = 1e6


@dataclass(frozen=True, kw_only=True)
class PaperBaselineSettings:
    """Settings of ``paper-baseline``.

    Parameters
    ----------
    effort : {"norm", "squared"}
        w2·Σ‖u_i‖₂ as in the paper, or w2·Σ‖u_i‖₂² (a QP when there are no comm zones).
    surrogate : {"linear", "information"}
        Trace model: first-order Taylor of Tr(P), or the linearised information matrices
        inside an exact Tr(Y⁻¹) (SDP).
    curvature : {"hessian", "none"}
        Proximal term with the PSD part of the curvature the trace model lacks, or none.
    information_cone : {"psd", "soc"}
        How the information surrogate's Tr(Y⁻¹) enters the cone program: cvxpy ``tr_inv``
        (PSD cones), or the exact second-order-cone form of the 2×2 trace inverse
        (:func:`formulations.surrogate.information_trace_model`); the same model.
    fd_step : float
        Step of the central differences of the analytic gradient for the Hessian.
    """

    effort: str = "norm"
    surrogate: str = "linear"
    curvature: str = "hessian"
    information_cone: str = "psd"
    fd_step: float = 1e-5

    def __post_init__(self) -> None:
        if self.effort not in ("norm", "squared"):
            raise SettingsError("effort", self.effort, "must be 'norm' or 'squared'")
        if self.surrogate not in ("linear", "information"):
            raise SettingsError("surrogate", self.surrogate, "must be 'linear' or 'information'")
        if self.information_cone not in ("psd", "soc"):
            raise SettingsError("information_cone", self.information_cone, "must be 'psd' or 'soc'")
        if self.curvature not in ("hessian", "none"):
            raise SettingsError("curvature", self.curvature, "must be 'hessian' or 'none'")
        if not (isinstance(self.fd_step, float) and 0 < self.fd_step < 1e-2):
            raise SettingsError("fd_step", self.fd_step, "must be a float in (0, 0.01)")


class PaperBaseline(Formulation):
    """The paper's one-step formulation (eq. opt_approx) with the frozen-direction restriction."""

    name = "paper-baseline"
    Settings = PaperBaselineSettings

    def __init__(self, scenario: Scenario, settings: PaperBaselineSettings):
        super().__init__(scenario, settings)
        self.layout = row_layout(scenario)
        # (state, row directions) of the current linearisation: kept within that state's plan
        self._keep: tuple[StepState, np.ndarray] | None = None

    # -- the horizon (H = 1 here; multi-step overrides) -------------------------------
    @property
    def horizon(self) -> int:
        return 1

    def stage_weights(self) -> tuple[np.ndarray, np.ndarray]:
        """Weights (H,) of each stage's trace and effort in the objective."""
        return np.ones(1), np.ones(1)

    def _stages(self, iterate: np.ndarray) -> np.ndarray:
        """The controls of every stage, (H, M, 2), from an iterate of any compatible shape."""
        return np.asarray(iterate, dtype=float).reshape(self.horizon, self.scenario.M, 2)

    def _path(self, state: StepState, U: np.ndarray) -> np.ndarray:
        """Positions x_{t+1} … x_{t+H}, (H, M, 2), under the dynamics."""
        X, x = np.empty(U.shape), state.x
        for h in range(U.shape[0]):
            x = X[h] = next_positions(self.scenario, x, U[h])
        return X

    def _rows(self, X: np.ndarray, keep: np.ndarray | None):
        """Restriction (a, b, sel, margin) of every stage's rows at X, stage-major.

        With ``keep`` (the directions of the current linearisation), a row whose paper
        direction a(x) does not certify x but whose kept one does takes the kept one
        (:func:`~scp_dzone.restriction.linearize_rows`): a candidate the restriction admits is
        then feasible for the merit too (either direction certifies P ≤ ε).
        """
        n = self.layout.n
        stages = [
            linearize_rows(self.layout, X[h], None if keep is None else keep[h * n : (h + 1) * n])
            for h in range(X.shape[0])
        ]
        if len(stages) == 1:
            return stages[0]
        return tuple(np.concatenate(parts) for parts in zip(*stages, strict=True))

    # -- build once ----------------------------------------------------------------
    def build(self, scenario: Scenario) -> ConvexModel:
        H, M, N, lay, s = self.horizon, scenario.M, scenario.N, self.layout, self.settings
        c_trace, c_effort = self.stage_weights()
        w1, w2 = scenario.weights.trace, scenario.weights.effort
        Phi, Lam = scenario.dynamics.Phi, scenario.dynamics.Lambda
        n_u = H * M
        du = cp.Variable((n_u, 2), name="du")
        x = cp.Variable((n_u, 2), name="x_plan")
        p = {
            "u_k": cp.Parameter((n_u, 2), name="u_k"),
            "x_base": cp.Parameter((n_u, 2), name="x_base"),  # the path at u^k, from numpy
            # Box |u| <= u_max and trust region |du| <= radius merged into one bound pair.
            "lo": cp.Parameter((n_u, 2), name="du_lo"),
            "hi": cp.Parameter((n_u, 2), name="du_hi"),
        }
        penalty = cp.Parameter(nonneg=True, name="penalty", value=1e3)
        u = p["u_k"] + du
        cons, dx = [], None
        for h in range(H):  # x_h − x_h^k = Φ(x_{h−1} − x_{h−1}^k) + Λ Δu_h
            rows = slice(h * M, (h + 1) * M)
            dx = du[rows] @ Lam.T if dx is None else dx @ Phi.T + du[rows] @ Lam.T
            cons.append(x[rows] == p["x_base"][rows] + dx)
        cons += [du >= p["lo"], du <= p["hi"]]
        w_e = np.repeat(c_effort, M)
        if s.effort == "norm":
            norms = cp.norm(u, 2, axis=1)
            effort = cp.sum(norms) if np.all(w_e == 1) else w_e @ norms
        else:
            effort = cp.sum_squares(
                u if np.all(w_e == 1) else cp.multiply(np.sqrt(w_e)[:, None], u)
            )
        if s.surrogate == "linear":
            p["f"] = cp.Parameter(name="f")
            p["g"] = cp.Parameter((n_u, 2), name="g")  # w1·∂F/∂u at u^k
            trace = p["f"] + cp.sum(cp.multiply(p["g"], du))
        else:
            model, info_cons, info = information_trace_model(
                du, H, M, N, c_trace, s.information_cone
            )
            cons += info_cons
            p.update(info)
            trace = w1 * model
        obj = trace + w2 * effort
        if s.curvature == "hessian":
            p["L"] = cp.Parameter((2 * n_u, 2 * n_u), name="L")
            obj = obj + 0.5 * cp.sum_squares(p["L"] @ cp.reshape(du, (2 * n_u,), order="C"))
        slack = None
        if lay.n:
            n_r = H * lay.n
            # Stage h's rows use the robots of stage h: row r of stage h is h·n + r.
            offset = (M * np.arange(H))[:, None]
            robot = (offset + lay.robot).ravel()
            mate = (offset + lay.mate).ravel()
            p["A"] = cp.Parameter((n_r, 2), name="A")
            p["b"] = cp.Parameter(n_r, name="b")
            p["slack_ub"] = cp.Parameter(n_r, nonneg=True, name="slack_ub")
            # Plain variable with explicit bounds (not nonneg=True): cvxpy would otherwise
            # substitute it, and the fast re-solve reads variables by their columns.
            slack = cp.Variable(n_r, name="slack")
            lhs = cp.sum(cp.multiply(p["A"], x[robot, :]), axis=1)
            comm = np.flatnonzero(np.tile(lay.is_comm, H))
            if comm.size and M > 1:
                p["sel"] = cp.Parameter(comm.size, nonneg=True, name="sel")
                # One cone per unordered pair: rows (i, j), (j, i) and every comm zone of a
                # stage share ‖x_i − x_j‖ (measured: half the cones, a faster solve).
                pairs, row_pair = np.unique(
                    np.sort(np.stack([robot[comm], mate[comm]], axis=1), axis=1),
                    axis=0,
                    return_inverse=True,
                )
                gap = cp.norm(x[pairs[:, 0], :] - x[pairs[:, 1], :], 2, axis=1)
                spread = np.zeros((comm.size, pairs.shape[0]))
                spread[np.arange(comm.size), row_pair.ravel()] = 1.0
                pick = np.zeros((n_r, comm.size))
                pick[comm, np.arange(comm.size)] = 1.0
                lhs = lhs + pick @ cp.multiply(p["sel"], spread @ gap)
            cons += [lhs <= p["b"] + slack, slack >= 0, slack <= p["slack_ub"]]
            obj = obj + penalty * cp.sum(slack)
        problem = cp.Problem(cp.Minimize(obj), cons)
        qp = s.effort == "squared" and s.surrogate == "linear" and not (lay.is_comm.any() and M > 1)
        return ConvexModel(
            problem=problem,
            du=du,
            radius=None,
            penalty=penalty,
            slack=slack,
            solvers=("OSQP", "CLARABEL") if qp else ("CLARABEL",),
            data={"params": p, "control_map": control_map(H, M, Phi, Lam)},
        )

    # -- every iterate -------------------------------------------------------------
    def set_parameters(
        self, model: ConvexModel, state: StepState, iterate: np.ndarray, evaluation: Evaluation
    ) -> None:
        sc, s, p, aux = self.scenario, self.settings, model.data["params"], evaluation.aux
        B, hz, w1 = model.data["control_map"], aux["horizon"], sc.weights.trace
        c_trace = self.stage_weights()[0]
        n_u = self.horizon * sc.M
        it = np.asarray(iterate, dtype=float).reshape(n_u, 2)
        assign(p["u_k"], it)
        u_max = sc.robots.u_max
        self._box = (-u_max - it, u_max - it)
        assign(p["x_base"], hz.X.reshape(n_u, 2))
        gX = hess = None
        if s.curvature == "hessian":
            gX, Hx = gradient_and_hessian(
                lambda X: path_gradient(
                    X, state.z_hat, state.P_prior, sc.estimator.process_noise, sc.sensor, c_trace
                ),
                hz.X,
                s.fd_step,
            )
            hess = w1 * (B.T @ Hx @ B)
        if s.surrogate == "linear":
            if gX is None:
                gX = trace_gradient(hz, state.z_hat, sc.sensor, c_trace)
            assign(p["f"], w1 * float(c_trace @ hz.trace))
            assign(p["g"], w1 * (gX.reshape(-1) @ B).reshape(n_u, 2))
        else:
            Yk, G = information_linearization(hz, state.z_hat, sc.sensor, B)
            assign(p["Yk"], Yk)
            for h, Gh in p["G"]:
                assign(Gh, G[h][:, : Gh.shape[1]])
            if hess is not None:  # only the curvature the model lacks
                hess = hess - w1 * information_model_hessian(hz, G, c_trace)
        if hess is not None:
            assign(p["L"], psd_factor(hess))
        if "A" in p:
            self._keep = (state, aux["directions"])
            a, b, sel, margin = aux["rows"]
            violated = margin < -FEASIBILITY_TOL
            assign(p["A"], a)
            # Rows satisfied up to the tolerance are nudged so the iterate is feasible.
            assign(p["b"], np.where(violated, b, b + np.maximum(0.0, -margin)))
            assign(p["slack_ub"], np.where(violated, SLACK_CAP, 0.0))
            if "sel" in p:
                assign(p["sel"], sel[np.tile(self.layout.is_comm, self.horizon)])

    def set_radius(self, model: ConvexModel, radius: float) -> None:
        # |u^k + du| <= u_max and |du| <= η as one pair of bounds on du.
        p, lo, hi = model.data["params"], *self._box
        assign(p["lo"], np.maximum(lo, -radius))
        assign(p["hi"], np.minimum(hi, radius))

    def evaluate(self, state: StepState, iterate: np.ndarray) -> Evaluation:
        sc = self.scenario
        U = self._stages(iterate)
        X = self._path(state, U)
        hz = propagate(X, state.z_hat, state.P_prior, sc.estimator.process_noise, sc.sensor)
        c_trace, c_effort = self.stage_weights()
        per_stage = (
            np.linalg.norm(U, axis=-1).sum(axis=-1)
            if self.settings.effort == "norm"
            else np.sum(U * U, axis=(-2, -1))
        )
        objective = sc.weights.trace * float(c_trace @ hz.trace) + sc.weights.effort * float(
            c_effort @ per_stage
        )
        aux = {"horizon": hz}
        if self.layout.n:
            kept = self._keep[1] if self._keep is not None and self._keep[0] is state else None
            rows = self._rows(X, kept)
            margin = rows[3]
            violation = np.where(margin < -FEASIBILITY_TOL, -margin, 0.0)
            aux["rows"], aux["directions"] = rows, rows[0]
        else:
            violation = np.zeros(0)
        return Evaluation(objective=objective, violation=violation, aux=aux)
