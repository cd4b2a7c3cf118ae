"""``exact-integral``: eq. opt_approx with the exact chance constraints, solved by SCP.

The danger constraints are the probabilities themselves (eqs. integral_prob_typeI,
comm_prob_integrate), not the tangent half-spaces of eq. type_I_determin / type_II_determin:

    P(‖x_S,l − x_i‖ ≤ r_l) ≤ ε₁            (sensing zone l, robot i)
    P(‖x_C,k − x_i‖ < δ_k·c*_i) ≤ ε₂       (comm zone k, robot i, eq. max_dist)

evaluated by :func:`scp_dzone.risk.disk_probability` (DESIGN §2). The rows are those of
:func:`scp_dzone.restriction.row_layout`; a comm constraint is one row per teammate j with radius
ρ_ij = δ·min(‖x_i − x_j‖, c_max): P is increasing in the radius, so P(jammed) with c*_i is the
largest pair probability, and "every pair row ≤ ε" is the constraint. For M = 1, c* = 0 and the
row is void (P = 0); it is kept inert.

What is linearised. Each row is written in probit units, q(x) = Φ⁻¹(P(x)) ≤ Φ⁻¹(ε), and q is
linearised at the iterate with the gradients of :func:`~scp_dzone.risk.disk_probability`
(∇q = ∇P / φ(q); through the mean m = μ − x_i, so ∂/∂x_i = −∂/∂m, and for comm pairs through the
radius). Why probit rather than P or log P: outside a zone P decays like a Gaussian tail, so P
and log P are strongly curved in x (log P ~ −d²/2σ²) while Φ⁻¹(P) is close to affine,
≈ (r − d)/σ — it is exactly affine for the tangent bound the paper uses — so the first-order
model stays accurate over a whole trust region, and every row is well scaled whatever ε or Σ
(1 unit ≈ one standard deviation). Measured along a ray out of isotropic zones (σ² = 0.01–0.1,
r = 0.5–1), over one full step (0.32): the slope of Φ⁻¹(P) changes by 0.3–5 %, that of log P
by 60–170 %, that of P by −50 to −99.6 %; and Φ⁻¹(P) bends below its tangent (conservative).
The dependence of a comm pair on its radius enters as (∂q/∂ρ)·δ·‖x_i − x_j‖ with ∂q/∂ρ ≥ 0:
the same second-order cone as the baseline, so the convex model IS :class:`PaperBaseline`'s
(same cvxpy problem, other parameter values), and the violation at the iterate equals the
merit's, max(0, q − Φ⁻¹(ε)).

These rows are not restrictions: the ratio test of the engine runs on the true merit (objective
+ W·Σ max(0, Φ⁻¹(P) − Φ⁻¹(ε))), and :meth:`ExactIntegral.finalize` checks exact P ≤ ε + 1e-9
at the final iterate; a step that fails falls back to paper-baseline's (status
``"fallback-baseline"``).

Three cases keep the tangent half-space (the baseline's row, in probit units) instead:

* screened rows: where the half-space already proves P ≤ Φ(Φ⁻¹(ε) − SCREEN) the integral is not
  evaluated (it costs ~0.1 ms a call); the violation there is exactly 0 and the half-space is a
  restriction, so a row can only be screened far from binding; binding rows are always exact;
* P below P_FLOOR (or a zero comm radius, coincident robots): Φ⁻¹(P) is −inf or meaningless;
* P above Φ(Q_MAX), deep inside a zone: P's absolute accuracy (1e-10) leaves no gradient, so
  the half-space direction pushes out and the merit's probit is capped at Q_MAX.

Warm start (setting ``start``). By default a plan first runs paper-baseline's SCP on the same
convex model (restriction: feasible by construction from a feasible start), then this SCP from
the baseline's solution. Accepted steps never raise the merit, so the result's objective is
≤ the baseline's whenever it is feasible, and the fallback covers the rest: never worse than
paper-baseline, by construction. If the baseline ends strictly inside every half-space (no row
within ACTIVE_TOL) and converged, the exact model has the same optimum there and the second
phase is skipped. ``start="iterate"`` runs only this SCP from the planner's iterate (u = 0) and
runs the baseline only if the fallback needs it. The history concatenates both phases
(iterations numbered on), so ``iterations`` counts every convex solve of the plan; the baseline
phase's merit is in its own (distance) units, the exact phase's and ``PlanStep.violation`` in
probit units. :meth:`ExactIntegral.solve` keeps the baseline's result for the
:meth:`~ExactIntegral.finalize` of the same state (one planner, one plan at a time).
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np
from scipy.special import ndtr, ndtri

from scp_dzone import risk
from scp_dzone.errors import SettingsError
from scp_dzone.planner import StepState
from scp_dzone.restriction import RowLayout, linearize_rows
from scp_dzone.scenario import Scenario
from scp_dzone.scp import ConvexModel, Evaluation, SCPResult, SCPSettings, solve_scp

from .paper_baseline import FEASIBILITY_TOL, PaperBaseline, PaperBaselineSettings

__all__ = [
    "ACTIVE_TOL",
    "EXACT_TOL",
    "ExactIntegral",
    "ExactIntegralSettings",
    "certified_risk",
    "exact_rows",
]

#: An executed step must satisfy exact P ≤ ε + EXACT_TOL on every row.
EXACT_TOL = 1e-9
#: Rows whose half-space margin exceeds this many tangent standard deviations are screened.
SCREEN = 8.0
#: Below this P the probit linearisation is not used (Φ⁻¹(1e-250) ≈ −33.8).
P_FLOOR = 1e-250
#: Probit cap inside a zone: Φ(5) = 1 − 2.9e-7, where ∇P is still far above P's error.
Q_MAX = 5.0
#: A baseline row with half-space margin (distance) below this counts as active.
ACTIVE_TOL = 1e-3

_INV_SQRT_2PI = 1.0 / np.sqrt(2.0 * np.pi)


@dataclass(frozen=True, kw_only=True)
class ExactIntegralSettings(PaperBaselineSettings):
    """Settings of ``exact-integral``: paper-baseline's trace/effort model, and the start.

    Parameters
    ----------
    effort, curvature, fd_step, ...
        Every setting of :class:`~formulations.paper_baseline.PaperBaselineSettings`, with
        its meaning there (shared by the baseline phase and the fallback).
    start : {"baseline", "iterate"}
        Start the exact SCP from paper-baseline's solution (default; never worse than the
        baseline by construction), or from the planner's iterate (u = 0).
    """

    start: str = "baseline"

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.start not in ("baseline", "iterate"):
            raise SettingsError("start", self.start, "must be 'baseline' or 'iterate'")


def _screen(layout: RowLayout, X: np.ndarray, halfspace, screen: float = SCREEN):
    """Per row: the half-space margin in probit units h, the radius ρ, the pair distance, the
    tangent bound on P, and which rows need the integral (``live``)."""
    a, _, _, margin = halfspace
    sigma_a = np.sqrt(np.einsum("ni,nij,nj->n", a, layout.Sigma, a))
    h = margin / sigma_a
    dist = np.linalg.norm(X[layout.robot] - X[layout.mate], axis=1)
    radius = np.where(layout.is_comm, layout.delta * np.minimum(dist, layout.c_max), layout.offset)
    # Tangent bound Φ((ρ − aᵀm)/σ_a) = Φ(Φ⁻¹(ε) − h); a zero radius (M = 1) holds nothing.
    bound = np.where(radius > 0, ndtr(-layout.quantile - h), 0.0)
    live = (h < screen) & (radius > 0)
    return sigma_a, h, dist, radius, bound, live


def certified_risk(layout: RowLayout, X: np.ndarray, screen: float = 0.0) -> np.ndarray:
    """An upper bound on the risk of every row at positions ``X`` (M, 2), exact where it
    matters: the exact P, except on rows whose half-space margin is ≥ ``screen`` tangent
    standard deviations, where the tangent bound (≤ ε) is returned. Independent of the SCP's
    model: it is what :meth:`ExactIntegral.finalize` checks."""
    X = np.asarray(X, dtype=float)
    _, _, _, radius, P, live = _screen(layout, X, linearize_rows(layout, X), screen)
    if live.any():
        i = np.flatnonzero(live)
        P[i] = risk.disk_probability(layout.mu[i] - X[layout.robot[i]], layout.Sigma[i], radius[i])
    return P


def exact_rows(layout: RowLayout, X: np.ndarray, halfspace):
    """Exact rows at positions ``X`` (M, 2) in probit units, in paper-baseline's row format.

    Parameters
    ----------
    layout : RowLayout
    X : ndarray (M, 2)
        Positions x_{t+1} at the iterate.
    halfspace : tuple
        :func:`~scp_dzone.restriction.linearize_rows` at ``X`` (the screening and the
        fallback rows).

    Returns
    -------
    rows : tuple (A, b, sel, margin)
        Row i of the model reads ``A_i·x_{robot} + sel_i·‖x_{robot} − x_{mate}‖ ≤ b_i``, with
        ``margin = b − lhs(X)``: Φ⁻¹(ε) − Φ⁻¹(P) on exact rows (negative = violated).
    violation : ndarray (n,)
        max(0, Φ⁻¹(P) − Φ⁻¹(ε)) beyond FEASIBILITY_TOL (the merit's units).
    P : ndarray (n,)
        Exact P on live rows, the tangent bound on screened rows.
    """
    sigma_a, h, dist, radius, P, live = _screen(layout, X, halfspace)
    a, _, sel_h, _ = halfspace
    c = -layout.quantile  # Φ⁻¹(ε)
    # Default: the baseline's half-space row scaled to probit units, relaxed to hold at X.
    A, sel, margin = a / sigma_a[:, None], sel_h / sigma_a, np.maximum(h, 0.0)
    inert = layout.is_comm & (layout.robot == layout.mate)  # M = 1: c* = 0, P ≡ 0
    A[inert], sel[inert], margin[inert] = 0.0, 0.0, 1.0
    if live.any():
        i = np.flatnonzero(live)
        Pl, dPdm, dPdr = risk.disk_probability(
            layout.mu[i] - X[layout.robot[i]], layout.Sigma[i], radius[i], grad=True
        )
        P[i] = Pl
        ok = Pl > P_FLOOR
        q = ndtri(np.clip(Pl, P_FLOOR, ndtr(Q_MAX)))
        sat = ok & (q >= Q_MAX)  # deep inside: keep the half-space direction, cap the value
        margin[i[sat]] = c[i[sat]] - Q_MAX
        e = ok & ~sat
        j, q = i[e], q[e]
        inv_phi = 1.0 / (_INV_SQRT_2PI * np.exp(-0.5 * q * q))  # dΦ⁻¹(P)/dP
        A[j] = -dPdm[e] * inv_phi[:, None]  # m = μ − x_i
        capped = ~layout.is_comm[j] | (dist[j] >= layout.c_max)  # radius fixed on this piece
        sel[j] = np.where(capped, 0.0, layout.delta[j] * dPdr[e] * inv_phi)
        margin[j] = c[j] - q
    lhs = np.einsum("ni,ni->n", A, X[layout.robot]) + sel * dist
    violation = np.where(margin < -FEASIBILITY_TOL, -margin, 0.0)
    return (A, lhs + margin, sel, margin), violation, P


def _chain(first: SCPResult, second: SCPResult, **changes: Any) -> SCPResult:
    """One record of two consecutive SCP runs (iterations numbered on), then ``changes``."""
    k = len(first.records)
    records = [*first.records, *({**r, "iteration": r["iteration"] + k} for r in second.records)]
    merged = replace(
        second,
        iterations=len(records),
        solve_ms=first.solve_ms + second.solve_ms,
        records=records,
        solvers_used=list(dict.fromkeys(first.solvers_used + second.solvers_used)),
    )
    return replace(merged, **changes)


class ExactIntegral(PaperBaseline):
    """One-step SCP with the exact chance constraints P(in zone) ≤ ε (disk probability)."""

    name = "exact-integral"
    Settings = ExactIntegralSettings

    def __init__(self, scenario: Scenario, settings: ExactIntegralSettings):
        super().__init__(scenario, settings)
        self.eps = ndtr(-self.layout.quantile)  # ε per row
        # The baseline phase and the fallback use the same trace and effort model.
        shared = {f.name: getattr(settings, f.name) for f in fields(PaperBaselineSettings)}
        self.baseline = PaperBaseline(scenario, PaperBaselineSettings(**shared))
        self._model: ConvexModel | None = None
        self._engine: SCPSettings | None = None
        self._last: tuple[StepState, SCPResult] | None = None

    # -- build once: the baseline phase shares the very same cvxpy problem -----------
    def build(self, scenario: Scenario) -> ConvexModel:
        self._model = super().build(scenario)
        return self._model

    def evaluate(self, state: StepState, iterate: np.ndarray) -> Evaluation:
        ev = super().evaluate(state, iterate)
        if self.layout.n:
            x1 = self.next_positions(state, self.control(iterate))
            rows, ev.violation, P = exact_rows(self.layout, x1, ev.aux["rows"])
            ev.aux.update(halfspace=ev.aux["rows"], rows=rows, P=P)
        return ev

    # -- the two phases ------------------------------------------------------------
    def _run_baseline(self, state: StepState, iterate0: np.ndarray) -> SCPResult:
        result = solve_scp(
            self.baseline,
            self._model,
            state,
            iterate0,
            self._engine,
            u_max=self.scenario.robots.u_max,
        )
        self._last = (state, result)
        return result

    def solve(
        self, model: ConvexModel, state: StepState, iterate0: np.ndarray, settings: SCPSettings
    ) -> SCPResult:
        self._model, self._engine, self._last = model, settings, None
        if self.settings.start == "iterate":
            return super().solve(model, state, iterate0, settings)
        base = self._run_baseline(state, iterate0)
        if not self.layout.n:  # no danger rows: the two formulations are one
            return base
        if base.status == "solver_failed":  # nothing to warm-start from
            return super().solve(model, state, iterate0, settings)
        # The start's exact violation (for the "elastic" status): the half-space implies it.
        initial = base.initial
        if initial.total_violation > 0:
            initial = self.evaluate(state, iterate0)
        if base.status == "converged" and np.all(base.evaluation.aux["rows"][3] > ACTIVE_TOL):
            # No danger row near binding: at the baseline's optimum the exact model's rows are
            # slack too (exact P < bound ≤ ε), so its convex model has the same minimiser.
            return replace(base, initial=initial)
        exact = super().solve(model, state, base.iterate, settings)
        if exact.status == "solver_failed":  # the exact phase never moved: keep the baseline
            return self._fallback(state, _chain(base, exact, initial=initial), base)
        return _chain(base, exact, initial=initial)

    def finalize(self, state: StepState, result: SCPResult) -> SCPResult:
        """Keep the result if exact P ≤ ε + EXACT_TOL on every row at x_{t+1}; otherwise
        replace it by paper-baseline's plan from the same state (``"fallback-baseline"``)."""
        if result.status.startswith("fallback") or self.exact_feasible(state, result.iterate):
            return result
        if self._last is not None and self._last[0] is state:
            base = self._last[1]
            return self._fallback(state, result, base)
        base = self._run_baseline(state, self.initial_iterate(state, None))
        return self._fallback(state, _chain(result, base), base)

    def exact_feasible(self, state: StepState, iterate: np.ndarray) -> bool:
        """Whether exact P ≤ ε + EXACT_TOL on every row after ``iterate``."""
        if not self.layout.n:
            return True
        x1 = self.next_positions(state, self.control(iterate))
        return bool(np.all(certified_risk(self.layout, x1) <= self.eps + EXACT_TOL))

    def _fallback(self, state: StepState, result: SCPResult, base: SCPResult) -> SCPResult:
        return replace(
            result,
            iterate=base.iterate,
            evaluation=self.evaluate(state, base.iterate),
            status="fallback-baseline",
        )
