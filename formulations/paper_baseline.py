"""``paper-baseline``: the paper's one-step problem, eq. opt_approx, solved by SCP.

    min_u  w1·Tr(P_{t+1}(x_{t+1})) + w2·Σ_i ‖u_i‖₂
    s.t.   x_{t+1} = Φ x_t + Λ u_t,  |u|∞ ≤ u_max,
           g_{S_l}(x_{i,t+1}) ≥ 0 (eq. type_I_determin),
           h_{C_k}(x_{i,t+1}) ≥ 0 (eq. type_II_determin).

Convex model at iterate u^k (step Δu = u − u^k, DESIGN §3):

* trace: first-order Taylor w1·(f^k + ∇fᵀΛΔu), plus — by default — the proximal term
  ½‖LΔu‖² with LᵀL the positive semidefinite part of the true Hessian of w1·f (a finite
  difference of the analytic gradient). Any PSD term keeps the model convex and the ratio
  test honest; this one makes SCP take Newton-like steps where the trace is convex and
  trust-region steps where it is not. ``curvature="none"`` is the pure first-order model.
* danger rows: the frozen-direction restriction of :mod:`scp_dzone.restriction`, with
  elastic slacks on the rows the iterate violates;
* effort kept exact (second-order cone), or squared (``effort="squared"``), which makes the
  subproblem a QP that OSQP takes when there are no comm-zone cones.
"""

from __future__ import annotations

from dataclasses import dataclass

import cvxpy as cp
import numpy as np

from scp_dzone import sensing
from scp_dzone.errors import SettingsError
from scp_dzone.planner import StepState
from scp_dzone.restriction import linearize_rows, row_layout
from scp_dzone.scenario import Scenario
from scp_dzone.scp import ConvexModel, Evaluation, assign

from .base import Formulation
from .curvature import psd_factor, trace_hessian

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
    curvature : {"hessian", "none"}
        Proximal PSD-Hessian term in the trace model, or the pure first-order model.
    fd_step : float
        Step of the central differences of the analytic gradient for the Hessian.
    """

    effort: str = "norm"
    curvature: str = "hessian"
    fd_step: float = 1e-5

    def __post_init__(self) -> None:
        if self.effort not in ("norm", "squared"):
            raise SettingsError("effort", self.effort, "must be 'norm' or 'squared'")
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

    # -- build once ----------------------------------------------------------------
    def build(self, scenario: Scenario) -> ConvexModel:
        M, lay, s = scenario.M, self.layout, self.settings
        w2 = scenario.weights.effort
        du = cp.Variable((M, 2), name="du")
        x1 = cp.Variable((M, 2), name="x_next")
        p = {
            "u_k": cp.Parameter((M, 2), name="u_k"),
            "x_base": cp.Parameter((M, 2), name="x_base"),  # Φx + Λu^k, folded in numpy
            "g": cp.Parameter((M, 2), name="g"),  # w1·Λᵀ∇f per robot
            "f": cp.Parameter(name="f"),
            # Box |u| <= u_max and trust region |du| <= radius merged into one bound pair.
            "lo": cp.Parameter((M, 2), name="du_lo"),
            "hi": cp.Parameter((M, 2), name="du_hi"),
        }
        penalty = cp.Parameter(nonneg=True, name="penalty", value=1e3)
        u = p["u_k"] + du
        cons = [x1 == p["x_base"] + du @ scenario.dynamics.Lambda.T, du >= p["lo"], du <= p["hi"]]
        effort = cp.sum(cp.norm(u, 2, axis=1)) if s.effort == "norm" else cp.sum_squares(u)
        obj = p["f"] + cp.sum(cp.multiply(p["g"], du)) + w2 * effort
        if s.curvature == "hessian":
            p["L"] = cp.Parameter((2 * M, 2 * M), name="L")
            obj = obj + 0.5 * cp.sum_squares(p["L"] @ cp.reshape(du, (2 * M,), order="C"))
        slack = None
        if lay.n:
            p["A"] = cp.Parameter((lay.n, 2), name="A")
            p["b"] = cp.Parameter(lay.n, name="b")
            p["slack_ub"] = cp.Parameter(lay.n, nonneg=True, name="slack_ub")
            # Plain variable with explicit bounds (not nonneg=True): cvxpy would otherwise
            # substitute it, and the fast re-solve reads variables by their columns.
            slack = cp.Variable(lay.n, name="slack")
            lhs = cp.sum(cp.multiply(p["A"], x1[lay.robot, :]), axis=1)
            comm = np.flatnonzero(lay.is_comm)
            if comm.size and M > 1:
                p["sel"] = cp.Parameter(comm.size, nonneg=True, name="sel")
                gap = cp.norm(x1[lay.robot[comm], :] - x1[lay.mate[comm], :], 2, axis=1)
                pick = np.zeros((lay.n, comm.size))
                pick[comm, np.arange(comm.size)] = 1.0
                lhs = lhs + pick @ cp.multiply(p["sel"], gap)
            cons += [lhs <= p["b"] + slack, slack >= 0, slack <= p["slack_ub"]]
            obj = obj + penalty * cp.sum(slack)
        problem = cp.Problem(cp.Minimize(obj), cons)
        qp = s.effort == "squared" and not (lay.is_comm.any() and M > 1)
        return ConvexModel(
            problem=problem,
            du=du,
            radius=None,
            penalty=penalty,
            slack=slack,
            solvers=("OSQP", "CLARABEL") if qp else ("CLARABEL",),
            data={"params": p},
        )

    # -- every iterate -------------------------------------------------------------
    def set_parameters(
        self, model: ConvexModel, state: StepState, iterate: np.ndarray, evaluation: Evaluation
    ) -> None:
        sc, p, aux = self.scenario, model.data["params"], evaluation.aux
        Lam, w1 = sc.dynamics.Lambda, sc.weights.trace
        assign(p["u_k"], iterate)
        u_max = sc.robots.u_max
        self._box = (-u_max - iterate, u_max - iterate)
        assign(p["x_base"], aux["x_next"])
        assign(p["f"], w1 * aux["trace"])
        assign(p["g"], w1 * aux["grad"] @ Lam)
        if "L" in p:
            H = w1 * trace_hessian(aux["x_next"], state, sc.sensor, self.settings.fd_step)
            Lam_blk = np.kron(np.eye(sc.M), Lam)
            assign(p["L"], psd_factor(Lam_blk.T @ H @ Lam_blk))
        if "A" in p:
            a, b, sel, margin = aux["rows"]
            violated = margin < -FEASIBILITY_TOL
            assign(p["A"], a)
            # Rows satisfied up to the tolerance are nudged so the iterate is feasible.
            assign(p["b"], np.where(violated, b, b + np.maximum(0.0, -margin)))
            assign(p["slack_ub"], np.where(violated, SLACK_CAP, 0.0))
            if "sel" in p:
                assign(p["sel"], sel[self.layout.is_comm])

    def set_radius(self, model: ConvexModel, radius: float) -> None:
        # |u^k + du| <= u_max and |du| <= η as one pair of bounds on du.
        p, lo, hi = model.data["params"], *self._box
        assign(p["lo"], np.maximum(lo, -radius))
        assign(p["hi"], np.minimum(hi, radius))

    def evaluate(self, state: StepState, iterate: np.ndarray) -> Evaluation:
        sc = self.scenario
        u = np.asarray(iterate, dtype=float)
        x1 = self.next_positions(state, u)
        trace, grad = sensing.posterior_trace_and_grad(x1, state.z_hat, state.P_prior, sc.sensor)
        effort = (
            np.sum(np.linalg.norm(u, axis=1))
            if self.settings.effort == "norm"
            else float(np.sum(u * u))
        )
        objective = sc.weights.trace * trace + sc.weights.effort * effort
        aux = {"x_next": x1, "trace": trace, "grad": grad}
        if self.layout.n:
            rows = linearize_rows(self.layout, x1)
            margin = rows[3]
            violation = np.where(margin < -FEASIBILITY_TOL, -margin, 0.0)
            aux["rows"] = rows
        else:
            violation = np.zeros(0)
        return Evaluation(objective=float(objective), violation=violation, aux=aux)
