"""``exact-integral``: eq. opt_approx with the exact chance constraints, solved by SCP.

The danger constraints are the probabilities themselves (eqs. integral_prob_typeI,
comm_prob_integrate), not the tangent half-spaces of eq. type_I_determin / type_II_determin:

    P(‖x_S,l − x_i‖ ≤ r_l) ≤ ε₁            (sensing zone l, robot i)
    P(‖x_C,k − x_i‖ < δ_k·c*_i) ≤ ε₂       (comm zone k, robot i, eq. max_dist)

evaluated by :func:`~scp_dzone.maths.disk.disk_probability` (``docs/maths/disk.md``). The rows are
those of
:func:`scp_dzone.problem.restriction.row_layout`; a comm constraint is one row per teammate j with
radius
ρ_ij = δ·min(‖x_i − x_j‖, c_max): P is increasing in the radius, so P(jammed) with c*_i is the
largest pair probability, and "every pair row ≤ ε" is the constraint. For M = 1, c* = 0 and the
row is void (P = 0); it is kept inert.

What is linearised. Each row is written in probit units, q(x) = Φ⁻¹(P(x)) ≤ Φ⁻¹(ε), and q is
linearised at the iterate with the gradients of :func:`~scp_dzone.maths.disk.disk_probability` (∇q =
∇P / φ(q); through the mean m = μ − x_i, so ∂/∂x_i = −∂/∂m, and for comm pairs through the radius).
Why probit rather than P or log P: outside a zone P decays like a Gaussian tail, so P and log P are
strongly curved in x (log P ~ −d²/2σ²) while Φ⁻¹(P) is close to affine, ≈ (r − d)/σ — it is exactly
affine for the tangent bound the paper uses — so the first-order model stays accurate over a whole
trust region, and every row is well scaled whatever ε or Σ (1 unit ≈ one standard deviation); Φ⁻¹(P)
bends below its tangent (conservative). The measurements behind this choice are in
``benchmarks/NOTES.md``. The dependence of a comm pair on its radius enters as (∂q/∂ρ)·δ·‖x_i − x_j‖
with ∂q/∂ρ ≥ 0: the same second-order cone as the baseline, so the convex model IS
:class:`~scp_dzone.formulations.paper_baseline.PaperBaseline`'s (same cvxpy problem and blocks,
other row values), and the violation at the iterate equals the merit's, max(0, q − Φ⁻¹(ε)).

These rows are not restrictions: the ratio test of the engine runs on the true merit (objective
+ W·Σ max(0, Φ⁻¹(P) − Φ⁻¹(ε))), and the certificate :meth:`ExactIntegral.exact_feasible`
checks exact P ≤ ε + EXACT_TOL (4e-8) at the final iterate; a step that fails falls back to
paper-baseline's (status ``"fallback-baseline"``). Both phases and the fallback are the
engine wrapper :class:`scp_dzone.problem.certify.CertifyOrFallback`; this module only supplies the
rows, the certificate and when the baseline's result is already settled.

Three cases keep the tangent half-space (the baseline's row, in probit units) instead:

* screened rows: where the half-space already proves P ≤ Φ(Φ⁻¹(ε) − SCREEN) the integral (the
  costly part of an evaluation) is not evaluated; the violation there is exactly 0 and the
  half-space is a restriction, so a row can only be screened far from binding; binding rows
  are always exact;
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
probit units.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
from scipy.special import ndtr, ndtri

from scp_dzone import risk
from scp_dzone.engine.iterate import SCPResult
from scp_dzone.errors import SettingsError
from scp_dzone.maths import kernels
from scp_dzone.problem.certify import CertifyOrFallback
from scp_dzone.problem.formulation import Engine
from scp_dzone.problem.restriction import (
    FEASIBILITY_TOL,
    RowLayout,
    Rows,
    linearize_rows,
    violation,
)
from scp_dzone.problem.step import StepState
from scp_dzone.scenario import Scenario

from .paper_baseline import PaperBaseline
from .tracking import TrackingEvaluation, TrackingLinearization, TrackingSettings

__all__ = [
    "ACTIVE_TOL",
    "EXACT_TOL",
    "ExactEvaluation",
    "ExactIntegral",
    "ExactIntegralSettings",
    "certified_risk",
    "exact_rows",
]

#: An executed step must satisfy exact P ≤ ε + EXACT_TOL on every row. The engine counts a
#: row violated by less than FEASIBILITY_TOL as satisfied (solver noise); on these probit
#: rows that is a probability excess of at most FEASIBILITY_TOL·φ(0) < 0.4·FEASIBILITY_TOL,
#: so the certificate admits what the engine does. A tighter one (it was 1e-9) rejected the
#: interior-point solutions that land on P = ε: 1.3e-9 to 4.6e-9 above it in 13 of 480
#: steps of `paper-sensing-1` with σ² ∈ {0.2, 0.5}, whose executed step then fell back.
EXACT_TOL = 0.4 * FEASIBILITY_TOL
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
class ExactIntegralSettings(TrackingSettings):
    """Settings of ``exact-integral``: paper-baseline's trace/effort model, and the start.

    Parameters
    ----------
    effort, curvature, fd_step, ...
        Every setting of :class:`~scp_dzone.formulations.tracking.TrackingSettings`, with its
        meaning there (shared by the baseline phase and the fallback).
    start : {"baseline", "iterate"}
        Start the exact SCP from paper-baseline's solution (default; never worse than the
        baseline by construction), or from the planner's iterate (u = 0).
    """

    start: str = "baseline"

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.start not in ("baseline", "iterate"):
            raise SettingsError("start", self.start, "must be 'baseline' or 'iterate'")


def _screen(layout: RowLayout, X: np.ndarray, halfspace: Rows, screen: float = SCREEN):
    """Per row: the half-space margin in probit units h, the radius ρ, the pair distance, the
    tangent bound on P, and which rows need the integral (``live``)."""
    sigma_a = np.sqrt(kernels.quadratic_form(halfspace.a, layout.Sigma))
    h = halfspace.margin / sigma_a
    dist = np.linalg.norm(X[layout.robot] - X[layout.mate], axis=1)
    c_star = kernels.capped_distance(dist, layout.c_max)
    radius = np.where(layout.is_comm, layout.delta * c_star, layout.offset)
    # Tangent bound Φ((ρ − aᵀm)/σ_a) = Φ(Φ⁻¹(ε) − h); a zero radius (M = 1) holds nothing.
    bound = np.where(radius > 0, ndtr(-layout.quantile - h), 0.0)
    live = (h < screen) & (radius > 0)
    return sigma_a, h, dist, radius, bound, live


def certified_risk(layout: RowLayout, X: np.ndarray, screen: float = 0.0) -> np.ndarray:
    """An upper bound on the risk of every row at positions ``X`` (M, 2), exact where it
    matters: the exact P, except on rows whose half-space margin is ≥ ``screen`` tangent
    standard deviations, where the tangent bound (≤ ε) is returned. Independent of the SCP's
    model: it is what the certificate of :class:`ExactIntegral` checks."""
    X = np.asarray(X, dtype=float)
    _, _, _, radius, P, live = _screen(layout, X, linearize_rows(layout, X), screen)
    if live.any():
        i = np.flatnonzero(live)
        P[i] = risk.disk_probability(layout.mu[i] - X[layout.robot[i]], layout.Sigma[i], radius[i])
    return P


def exact_rows(layout: RowLayout, X: np.ndarray, halfspace: Rows):
    """Exact rows at positions ``X`` (M, 2) in probit units, in paper-baseline's row format.

    Parameters
    ----------
    layout : RowLayout
    X : ndarray (M, 2)
        Positions x_{t+1} at the iterate.
    halfspace : Rows
        :func:`~scp_dzone.problem.restriction.linearize_rows` at ``X`` (the screening and the
        fallback rows).

    Returns
    -------
    rows : Rows
        Row i of the model reads ``a_i·x_{robot} + sel_i·‖x_{robot} − x_{mate}‖ ≤ b_i``, with
        ``margin = b − lhs(X)``: Φ⁻¹(ε) − Φ⁻¹(P) on exact rows (negative = violated).
    violation : ndarray (n,)
        max(0, Φ⁻¹(P) − Φ⁻¹(ε)) beyond FEASIBILITY_TOL (the merit's units).
    P : ndarray (n,)
        Exact P on live rows, the tangent bound on screened rows.
    """
    sigma_a, h, dist, radius, P, live = _screen(layout, X, halfspace)
    c = -layout.quantile  # Φ⁻¹(ε)
    # Default: the baseline's half-space row scaled to probit units, relaxed to hold at X.
    A, sel = halfspace.a / sigma_a[:, None], halfspace.sel / sigma_a
    margin = np.maximum(h, 0.0)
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
    return Rows(a=A, b=lhs + margin, sel=sel, margin=margin), violation(margin), P


@dataclass(kw_only=True)
class ExactEvaluation(TrackingEvaluation):
    """The tracking evaluation with exact rows; ``halfspace`` are the restriction's rows
    (their directions are the ones kept), ``P`` the exact or certified probabilities."""

    halfspace: Rows | None = None
    P: np.ndarray | None = None


class ExactIntegral(PaperBaseline):
    """One-step SCP with the exact chance constraints P(in zone) ≤ ε (disk probability)."""

    name = "exact-integral"
    Settings = ExactIntegralSettings
    risk_aware = True

    def __init__(self, scenario: Scenario, settings: ExactIntegralSettings):
        super().__init__(scenario, settings)
        self.eps = ndtr(-self.layout.quantile)  # ε per row
        # The baseline phase and the fallback use the same trace and effort model.
        shared = {f.name: getattr(settings, f.name) for f in fields(TrackingSettings)}
        self.baseline = PaperBaseline(scenario, TrackingSettings(**shared))

    def evaluate(self, state: StepState, iterate: np.ndarray, at=None) -> ExactEvaluation:
        ev = super().evaluate(state, iterate, at)
        if not self.layout.n:
            return ExactEvaluation(**vars(ev))
        rows, viol, P = exact_rows(self.layout, ev.X[0], ev.rows)
        # The guard rows (distance units) follow the danger rows, as in the baseline.
        g_viol = ev.violation[ev.rows.margin.shape[0] :]
        return ExactEvaluation(
            objective=ev.objective,
            violation=np.concatenate([viol, g_viol]),
            X=ev.X,
            horizon=ev.horizon,
            rows=rows,
            guards=ev.guards,
            halfspace=ev.rows,
            P=P,
        )

    def linearize(self, state: StepState, iterate: np.ndarray, evaluation: ExactEvaluation):
        lin: TrackingLinearization = super().linearize(state, iterate, evaluation)
        if evaluation.halfspace is None:
            return lin
        return TrackingLinearization(
            iterate=lin.iterate,
            positions=lin.positions,
            trace=lin.trace,
            rows=evaluation.rows,
            directions=evaluation.halfspace.a,
            guards=lin.guards,
        )

    def engine(self) -> Engine:
        return CertifyOrFallback(
            baseline=self.baseline,
            certify=self.exact_feasible,
            settled=self._settled,
            start=self.settings.start,
            engine=super().engine(),
        )

    def _settled(self, base: SCPResult) -> bool:
        """No danger row near binding at the baseline's converged optimum: the exact rows
        are slack there too (exact P < bound ≤ ε), so the exact model has the same minimiser."""
        rows = base.evaluation.rows
        return rows is None or (
            base.status == "converged" and bool(np.all(rows.margin > ACTIVE_TOL))
        )

    def exact_feasible(self, state: StepState, iterate: np.ndarray) -> bool:
        """Whether exact P ≤ ε + EXACT_TOL on every row after ``iterate``."""
        if not self.layout.n:
            return True
        x1 = self.next_positions(state, self.control(iterate))
        return bool(np.all(certified_risk(self.layout, x1) <= self.eps + EXACT_TOL))
