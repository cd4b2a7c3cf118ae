"""The tracking kit: the paper's objective, its linearisation and its model blocks, shared
by every SCP formulation of this package.

The objective is eq. opt_approx_objective over H stages, Σ_h c_h·w1·Tr(P_{t+h}) +
c'_h·w2·effort(u_h), with the information recursion of :mod:`~scp_dzone.formulations.horizon`. Its
convex model at iterate u^k (step Δu = u − u^k, ``docs/maths/scp.md``):

* trace, ``surrogate="linear"`` (default): first-order Taylor w1·(F^k + ∇Fᵀ B Δu);
* trace, ``surrogate="information"``: the information matrices Y_h(x) linearised at the
  iterate, Tr(Y_h⁻¹) kept exact (:class:`scp_dzone.engine.blocks.InformationTrace`, an SDP, or
  its exact second-order-cone form); it has curvature of its own, 2·Tr(P G_a P G_b P)
  (a Gauss–Newton term: what it lacks is the curvature of Y(x) itself);
* curvature (``curvature="hessian"``, default): the proximal term ½‖LΔu‖² with LᵀL the PSD
  part of (true Hessian of the trace term − the trace model's own Hessian at Δu = 0): all
  of the true Hessian's PSD part for the linear model, the missing part for the
  information model. The true Hessian is analytic for one stage and for the per-stage
  blocks, else a central difference of the analytic gradient.
  Any PSD term keeps the model convex and the ratio test honest; this one makes SCP take
  Newton-like steps where the trace is convex and trust-region steps where it is not.
  ``curvature="stage"`` takes, over a horizon, the PSD part of each stage's diagonal block
  of that Hessian w.r.t. the positions, Σ_h ½‖L_h Δx_h‖²
  (:class:`scp_dzone.engine.blocks.StageCurvature`):
  the stages' cross terms, which come only through the covariance recursion, are left out,
  so the cone program holds H blocks of (2M)² instead of a dense (2HM)² one (one stage: it
  is ``"hessian"``). ``curvature="none"`` leaves it out;
* effort kept exact (second-order cone), or squared (``effort="squared"``), which makes the
  subproblem a QP that OSQP takes when no other block needs a cone.

:func:`evaluate_objective`, :func:`linearize_trace` and :func:`add_tracking_blocks` are the three
pieces a formulation calls from its :meth:`~scp_dzone.problem.formulation.Formulation.evaluate`,
:meth:`~scp_dzone.problem.formulation.Formulation.linearize` and
:meth:`~scp_dzone.problem.formulation.Formulation.build`; :class:`TrackingEvaluation` and
:class:`TrackingLinearization` are the typed values they pass.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scp_dzone.engine.blocks import (
    Curvature,
    Dynamics,
    Effort,
    InformationTrace,
    LinearTrace,
    ModelBuilder,
    StageCurvature,
    TraceLinearization,
    TrustRegion,
)
from scp_dzone.engine.decrement import BOX_TOL
from scp_dzone.engine.iterate import Evaluation, Linearization
from scp_dzone.errors import SettingsError
from scp_dzone.maths import sensing
from scp_dzone.problem.guards import GuardRows, GuardValues, guard_layout
from scp_dzone.problem.restriction import RowLayout, Rows, linearize_rows
from scp_dzone.problem.step import EFFORTS, StepState, tracking_objective

from .curvature import gradient_and_hessian, psd_factor, split_psd_factor
from .horizon import (
    Horizon,
    information_linearization,
    information_model_hessian,
    path_gradient,
    propagate,
    stage_hessians,
    trace_gradient,
)

__all__ = [
    "TrackingEvaluation",
    "TrackingLinearization",
    "TrackingSettings",
    "add_tracking_blocks",
    "evaluate_objective",
    "linearize_trace",
    "stage_rows",
]


#: Values of ``TrackingSettings.curvature``.
CURVATURES = ("hessian", "stage", "none")


@dataclass(frozen=True, kw_only=True)
class TrackingSettings:
    """Settings of the paper's objective model (every SCP formulation here has them).

    Parameters
    ----------
    effort : {"norm", "squared"}
        w2·Σ‖u_i‖₂ as in the paper, or w2·Σ‖u_i‖₂² (a QP when no block needs a cone).
    surrogate : {"linear", "information"}
        Trace model: first-order Taylor of Tr(P), or the linearised information matrices
        inside an exact Tr(Y⁻¹) (SDP).
    curvature : {"hessian", "stage", "none"}
        Proximal term with the PSD part of the curvature the trace model lacks, the same
        per stage of a horizon w.r.t. the positions (sparse; one stage: ``"hessian"``), or
        none.
    information_cone : {"psd", "soc"}
        How the information model's Tr(Y⁻¹) enters the cone program: cvxpy ``tr_inv``
        (PSD cones) or the exact second-order-cone form; the same model.
    fd_step : float
        Step of the central differences of the analytic gradient for the whole Hessian
        over a horizon (``curvature="hessian"``, H > 1); one stage and the per-stage
        blocks are analytic.
    second_start : bool
        Where the SCP ends on an active danger row, run it again from the escape start
        and keep the better feasible result (:class:`~scp_dzone.problem.restart.SecondStart`).
    """

    effort: str = "norm"
    surrogate: str = "linear"
    curvature: str = "hessian"
    information_cone: str = "psd"
    fd_step: float = 1e-5
    second_start: bool = False

    def __post_init__(self) -> None:
        if self.effort not in EFFORTS:
            raise SettingsError("effort", self.effort, "must be 'norm' or 'squared'")
        if self.surrogate not in ("linear", "information"):
            raise SettingsError("surrogate", self.surrogate, "must be 'linear' or 'information'")
        if self.information_cone not in ("psd", "soc"):
            raise SettingsError("information_cone", self.information_cone, "must be 'psd' or 'soc'")
        if self.curvature not in CURVATURES:
            raise SettingsError("curvature", self.curvature, "must be 'hessian', 'stage' or 'none'")
        if not (isinstance(self.fd_step, float) and 0 < self.fd_step < 1e-2):
            raise SettingsError("fd_step", self.fd_step, "must be a float in (0, 0.01)")
        if not isinstance(self.second_start, bool):
            raise SettingsError("second_start", self.second_start, "must be true or false")


@dataclass(kw_only=True)
class TrackingEvaluation(Evaluation):
    """True values at an iterate and what they were computed from.

    Attributes
    ----------
    X : ndarray (H, M, 2)
        Positions of every stage.
    horizon : Horizon
        The information recursion along X.
    rows : Rows or None
        The danger rows at X (stage-major), None without danger rows.
    guards : GuardValues or None
        The separation and workspace rows at X (:mod:`scp_dzone.problem.guards`), None without.
    """

    X: np.ndarray
    horizon: Horizon
    rows: Rows | None = None
    guards: GuardValues | None = None


@dataclass(frozen=True, kw_only=True)
class TrackingLinearization(Linearization):
    """What the tracking blocks and :class:`~scp_dzone.problem.restriction.DangerRows` read.

    Attributes
    ----------
    trace : TraceLinearization
    rows : Rows or None
        Rows loaded into the danger block.
    directions : ndarray (H·n, 2) or None
        Half-space directions kept for the next evaluation (the kept-direction rule of
        :func:`~scp_dzone.problem.restriction.linearize_rows`).
    guards : GuardValues or None
        Rows loaded into the separation and workspace block.
    """

    trace: TraceLinearization
    rows: Rows | None = None
    directions: np.ndarray | None = None
    guards: GuardValues | None = None


def stage_rows(layout: RowLayout, X: np.ndarray, keep: np.ndarray | None) -> Rows | None:
    """The half-space restriction of every stage's rows at X (H, M, 2), stage-major."""
    if not layout.n:
        return None
    H, M = X.shape[0], X.shape[1]
    return linearize_rows(layout.stages(H, M), X.reshape(H * M, 2), keep)


def evaluate_objective(
    form, state: StepState, iterate: np.ndarray, c_trace=None, c_effort=None
) -> tuple[np.ndarray, Horizon, float]:
    """Positions X (H, M, 2), the recursion along them and the true objective at ``iterate``
    (``form`` gives the scenario, the effort setting and the dynamics)."""
    sc = form.scenario
    X = form.path(state, iterate)
    hz = propagate(X, state.z_hat, state.P_prior, sc.estimator.process_noise, sc.sensor)
    objective = tracking_objective(
        sc,
        hz.trace,
        form.stages(iterate),
        c_trace=c_trace,
        c_effort=c_effort,
        effort=form.settings.effort,
    )
    return X, hz, objective


def linearize_trace(
    form,
    state: StepState,
    hz: Horizon,
    B: np.ndarray,
    c_trace: np.ndarray,
    iterate: np.ndarray | None = None,
) -> TraceLinearization:
    """The trace model's data at the path ``hz.X`` (module docstring), for the settings of
    ``form``; ``B`` the control map of the dynamics
    (:func:`~scp_dzone.formulations.horizon.control_map`).

    With ``iterate`` (u^k, (H·M, 2)) the linear model's curvature is split between the
    controls on the box ‖u‖∞ ≤ u_max and the free ones
    (:func:`~scp_dzone.formulations.curvature.split_psd_factor`); per stage (``curvature="stage"``,
    H > 1) it is not, since every position of a stage moves with the controls of every
    stage before it."""
    sc, s, w1 = form.scenario, form.settings, form.scenario.weights.trace
    n_u = B.shape[0] // 2
    per_stage = s.curvature == "stage" and hz.H > 1
    gX = Hx = None
    if s.curvature != "none" and hz.H == 1:
        # One stage: the analytic Hessian at the evaluation's posterior (no differences).
        g1, H1 = sensing.posterior_trace_hessian(hz.X[0], state.z_hat, hz.P[0], sc.sensor, hz.pairs)
        gX, Hx = c_trace[0] * g1[None], c_trace[0] * H1
    elif per_stage:
        # Per stage only the diagonal blocks are read: analytic, by the second-order
        # adjoint (off-diagonal blocks left zero).
        gX, diag = stage_hessians(hz, state.z_hat, sc.sensor, c_trace)
        k, idx = 2 * sc.M, np.arange(hz.H)
        Hx = np.zeros((hz.H, k, hz.H, k))
        Hx[idx, :, idx, :] = diag
        Hx = Hx.reshape(hz.H * k, hz.H * k)
    elif s.curvature != "none":
        gX, Hx = gradient_and_hessian(
            lambda X: path_gradient(
                X, state.z_hat, state.P_prior, sc.estimator.process_noise, sc.sensor, c_trace
            ),
            hz.X,
            s.fd_step,
        )

    def factors(own=None):
        """(L, L_stages) for the Hessian the model lacks (``own``: the model's own, a
        function of the coordinates, "x" for the positions or "u" for the controls)."""
        if Hx is None:
            return None, None
        if per_stage:
            hx = w1 * Hx if own is None else w1 * Hx - own("x")
            k = 2 * sc.M
            blocks = [hx[h * k : (h + 1) * k, h * k : (h + 1) * k] for h in range(hz.H)]
            return None, np.stack([psd_factor(b) for b in blocks])
        hess = w1 * (B.T @ Hx @ B)
        if own is not None:
            hess = hess - own("u")
        if iterate is None or s.surrogate != "linear":
            # measured on the linear model only (benchmarks/NOTES.md); the information
            # model's missing curvature keeps the whole-matrix PSD part
            return psd_factor(hess), None
        on_box = np.abs(np.asarray(iterate).reshape(-1)) >= sc.robots.u_max - BOX_TOL
        return split_psd_factor(hess, ~on_box), None

    if s.surrogate == "linear":
        if gX is None:
            gX = trace_gradient(hz, state.z_hat, sc.sensor, c_trace)
        f, g = w1 * float(c_trace @ hz.trace), w1 * (gX.reshape(-1) @ B).reshape(n_u, 2)
        L, L_stages = factors()
        return TraceLinearization(f=f, g=g, L=L, L_stages=L_stages)
    Yk, Gx = information_linearization(hz, state.z_hat, sc.sensor, None)
    G = Gx @ B

    def own(coords):  # the information model's own Hessian (only what it lacks is added)
        return w1 * information_model_hessian(hz, Gx if coords == "x" else G, c_trace)

    L, L_stages = factors(own)
    return TraceLinearization(Yk=Yk, G=G, L=L, L_stages=L_stages)


def add_tracking_blocks(mb: ModelBuilder, form, c_trace, c_effort) -> Dynamics:
    """Dynamics, trust region, trace model, effort, curvature and, when the scenario has
    them, the separation and workspace rows (:mod:`scp_dzone.problem.guards`; the linearisation
    must then carry ``guards``) for ``form``'s settings and horizon; returns the dynamics
    block (its ``x`` are the planned positions)."""
    sc, s, H, M = form.scenario, form.settings, form.horizon, form.scenario.M
    dyn = Dynamics(mb, H=H, M=M, Phi=sc.dynamics.Phi, Lam=sc.dynamics.Lambda)
    TrustRegion(mb, u_max=sc.robots.u_max)
    if s.surrogate == "linear":
        LinearTrace(mb)
    else:
        InformationTrace(
            mb, H=H, M=M, N=sc.N, c=c_trace, w1=sc.weights.trace, cone=s.information_cone
        )
    Effort(mb, dyn.u, w2=sc.weights.effort, c=c_effort, M=M, kind=s.effort)
    if s.curvature == "stage" and H > 1:
        StageCurvature(mb, dyn.x, H=H, M=M, B=form.B)
    elif s.curvature != "none":
        Curvature(mb)
    guards = guard_layout(sc)  # the scenario's, whatever the formulation
    if guards is not None:
        GuardRows(mb, dyn.x, layout=guards, H=H)
    return dyn
