"""Tracking uncertainty along a planned path: the information recursion and its derivatives.

Over a horizon of H stages the targets are predicted with the estimator's random walk
(the mean stays, the covariance grows by Q = q·I each stage) and the information
accumulates along the planned positions x_1 … x_H (eq. cov_inv_update at every stage):

    P⁻_1 = P⁻ (the step's prediction),   Y_h(x_h) = (P⁻_h)⁻¹ + Σ_i H_iᵀ R_i⁻¹ H_i (x_h),
    P_h = Y_h⁻¹,                          P⁻_{h+1} = P_h + Q,

per target (the team matrices are block diagonal), and the tracking objective is
F = Σ_h c_h·Tr(P_h) with stage weights c (one stage, c = 1: the paper's Tr(P_{t+1})).

Derivatives w.r.t. the stage positions, by the chain rule through the recursion:

* gradient (adjoint): with S_h = (P⁻_{h+1})⁻¹, Λ_H = c_H·I, Λ_h = c_h·I + S_h W_{h+1} S_h
  and W_h = P_h Λ_h P_h, ∂F/∂x_h = −Tr(W_h ∂I_h/∂x_h) (for H = 1, W = Y⁻², the gradient of
  :func:`~scp_dzone.maths.sensing.trace.posterior_trace_and_grad`);
* information Jacobian: D[h, s] = ∂Y_h/∂x_s is ∂I_h/∂x_h for s = h and
  T_{h−1} D[h−1, s] T_{h−1}ᵀ, T = S P, for s < h (zero for s > h).

The convex trace models that use these derivatives are blocks of the model
(:class:`scp_dzone.engine.blocks.LinearTrace`, :class:`scp_dzone.engine.blocks.InformationTrace`),
affine
in the step of the controls through the control-to-position map of the dynamics
(:func:`control_map`). The information model's value and gradient at Δu = 0 are the true
ones; its Hessian there, 2·Tr(P G_a P G_b P) per target (:func:`information_model_hessian`),
is a Gauss–Newton term: the curvature of Y(x) itself is what it lacks.

Arrays: ``X`` is (..., H, M, 2), leading axes a batch of candidate paths; ``z_hat`` (N, 2);
``P_prior`` the step's predicted covariance (N, 2, 2); ``q`` the process noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scp_dzone import sensing
from scp_dzone.maths.kernels import inv2
from scp_dzone.maths.sensing import PairTerms, SensorModel, posterior_terms

__all__ = [
    "Horizon",
    "control_map",
    "information_jacobian",
    "information_linearization",
    "information_model_hessian",
    "path_gradient",
    "propagate",
    "stage_hessians",
    "trace_gradient",
]


@dataclass(frozen=True)
class Horizon:
    """The information recursion along candidate paths ``X`` (module docstring).

    Attributes
    ----------
    X : ndarray (..., H, M, 2)
    prior : ndarray (..., H, N, 2, 2)
        P⁻_h of each stage.
    Y, P : ndarray (..., H, N, 2, 2)
        Information and covariance after each stage's update.
    trace : ndarray (..., H)
        Σ_j Tr(P_hj) per stage.
    pairs : PairTerms or None
        For one stage of one path, the pair terms Y was computed from, for the analytic
        Hessian at the same path (:func:`~scp_dzone.maths.sensing.trace.posterior_terms`).
    """

    X: np.ndarray
    prior: np.ndarray
    Y: np.ndarray
    P: np.ndarray
    trace: np.ndarray
    pairs: PairTerms | None = None

    @property
    def H(self) -> int:
        return self.X.shape[-3]


def propagate(
    X: np.ndarray, z_hat: np.ndarray, P_prior: np.ndarray, q: float, sensor: SensorModel
) -> Horizon:
    """Run the random-walk prediction and the information update along the paths ``X``."""
    X = np.asarray(X, dtype=float)
    if X.shape[:-2] == (1,):  # one stage of one path: Y, P and the pair terms in one pass
        Y, P, pairs = posterior_terms(X[0], z_hat, P_prior, sensor)
        trace = np.array([P[:, 0, 0].sum() + P[:, 1, 1].sum()])
        prior = np.asarray(P_prior, dtype=float)[None]
        return Horizon(X=X, prior=prior, Y=Y[None], P=P[None], trace=trace, pairs=pairs)
    shape = (*X.shape[:-2], *np.shape(P_prior))  # (..., H, N, 2, 2)
    prior, Y, P = np.empty(shape), np.empty(shape), np.empty(shape)
    prior[..., 0, :, :, :] = P_prior
    # The information of every later stage in one call (it depends on x_h alone); the first
    # stage's call also checks the step's prior.
    Y[..., 0, :, :, :] = sensing.information_matrices(X[..., 0, :, :], z_hat, P_prior, sensor)
    if X.shape[-3] > 1:
        Y[..., 1:, :, :, :] = sensing.measurement_information(X[..., 1:, :, :], z_hat, sensor)
    P[..., 0, :, :, :] = inv2(Y[..., 0, :, :, :])
    for h in range(1, X.shape[-3]):  # a loop over stages: each depends on the previous one
        prior[..., h, :, :, :] = sensing.predict_covariance(P[..., h - 1, :, :, :], q)
        Y[..., h, :, :, :] += inv2(prior[..., h, :, :, :])
        P[..., h, :, :, :] = inv2(Y[..., h, :, :, :])
    return Horizon(X=X, prior=prior, Y=Y, P=P, trace=(P[..., 0, 0] + P[..., 1, 1]).sum(axis=-1))


def trace_gradient(hz: Horizon, z_hat: np.ndarray, sensor: SensorModel, c: np.ndarray):
    """Gradient of F = Σ_h c_h·Tr(P_h) w.r.t. the stage positions, (..., H, M, 2).

    Adjoint recursion of the module docstring in closed-form 2×2 entries (``_adjoint``), then one
    batched call of :func:`~scp_dzone.maths.sensing.trace.weighted_information_gradient` for every
    stage and candidate: ∂F/∂x_h = −Σ_j Tr(W_hj ∂I_hj/∂x_h), without forming ∂I/∂x. For one stage (W
    = c·Y⁻²) it is :func:`path_gradient`'s closed form, which is cheaper.
    """
    if hz.H == 1:
        return path_gradient(hz.X, z_hat, hz.prior[..., 0, :, :, :], 0.0, sensor, c)
    return -sensing.weighted_information_gradient(hz.X, z_hat, _adjoint(hz, c), sensor)


def _adjoint(hz: Horizon, c: np.ndarray) -> np.ndarray:
    """Weights W_h of the adjoint recursion, (..., H, N, 2, 2).

    W_h = P_h Λ_h P_h with Λ_h = c_h·I + S_h W_{h+1} S_h is, with T_h = P_h S_h,

        W_H = c_H P_H²,   W_h = c_h P_h² + T_h W_{h+1} T_hᵀ,

    so P² and T are formed for every stage at once and the stage loop is one congruence.
    All on the 2×2 entries, stage-major and contiguous (each stage's slice is one block):
    numpy's matmul on stacks of 2×2 matrices costs ~8× as much.
    """
    nd = hz.P.ndim  # (..., H, N, 2, 2)

    def entries(A):  # (..., H', N, 2, 2) -> the entries 00, 01, 11, each (H', ..., N)
        A = np.ascontiguousarray(A.transpose(nd - 4, *range(nd - 4), nd - 3, nd - 2, nd - 1))
        return A[..., 0, 0], A[..., 0, 1], A[..., 1, 1]

    p0, p1, p2 = entries(hz.P)
    q = np.empty((3, *p0.shape))  # P², (3, H, ..., N)
    np.add(p0 * p0, p1 * p1, out=q[0])
    np.multiply(p1, p0 + p2, out=q[1])
    np.add(p1 * p1, p2 * p2, out=q[2])
    r0, r1, r2 = entries(hz.prior[..., 1:, :, :, :])  # P_h + Q, h < H − 1
    inv_det = 1.0 / (r0 * r2 - r1 * r1)
    s0, s1, s2 = r2 * inv_det, -r1 * inv_det, r0 * inv_det  # S_h = (P_h + Q)⁻¹
    a0, a1, a2 = p0[:-1], p1[:-1], p2[:-1]
    T = (a0 * s0 + a1 * s1, a0 * s1 + a1 * s2, a1 * s0 + a2 * s1, a1 * s1 + a2 * s2)
    w = np.empty(q.shape)  # the entries of W, stage by stage from the last
    for h in reversed(range(hz.H)):
        np.multiply(c[h], q[:, h], out=w[:, h])
        if h < hz.H - 1:
            t00, t01, t10, t11 = (e[h] for e in T)
            b0, b1, b2 = w[:, h + 1]
            r00, r01 = t00 * b0 + t01 * b1, t00 * b1 + t01 * b2  # rows of T W
            r10, r11 = t10 * b0 + t11 * b1, t10 * b1 + t11 * b2
            w[0, h] += r00 * t00 + r01 * t01
            w[1, h] += r00 * t10 + r01 * t11
            w[2, h] += r10 * t10 + r11 * t11
    W = np.empty(hz.P.shape)
    w = w.transpose(0, *range(2, nd - 2), 1, nd - 2)  # (3, H, ..., N) -> (3, ..., H, N)
    W[..., 0, 0], W[..., 0, 1], W[..., 1, 0], W[..., 1, 1] = w[0], w[1], w[1], w[2]
    return W


def path_gradient(
    X: np.ndarray,
    z_hat: np.ndarray,
    P_prior: np.ndarray,
    q: float,
    sensor: SensorModel,
    c: np.ndarray,
) -> np.ndarray:
    """∂F/∂X at the paths ``X`` (batched), from the positions alone (for finite differences).

    One stage needs no recursion: c times the closed-form gradient of
    :func:`~scp_dzone.maths.sensing.trace.posterior_trace_and_grad` at the step's prior.
    """
    if X.shape[-3] == 1:
        grad = sensing.posterior_trace_and_grad(X[..., 0, :, :], z_hat, P_prior, sensor)[1]
        return c[0] * grad[..., None, :, :]
    return trace_gradient(propagate(X, z_hat, P_prior, q, sensor), z_hat, sensor, c)


def stage_hessians(
    hz: Horizon, z_hat: np.ndarray, sensor: SensorModel, c: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Gradient of F = Σ_h c_h·Tr(P_h) and the diagonal blocks ∂²F/∂x_h² of its Hessian
    w.r.t. the stage positions, at one path (``hz.X`` of shape (H, M, 2)), analytic.

    F depends on x_h only through Y_h, so with G_h(Y_h) the cost from stage h on
    (c_h Tr(Y_h⁻¹) plus the later stages through P⁻_{h+1} = Y_h⁻¹ + Q), the block is
    :func:`~scp_dzone.maths.sensing.trace.weighted_trace_hessian` with −∂G_h/∂Y_h = W_h (the
    adjoint weights of :func:`trace_gradient`) and ∂²G_h/∂Y_h² = 𝓗_h, backwards:

        𝓗_h = 2 c_h P_h² ⊗ P_h + (T_h ⊗ T_h)ᵀ 𝓗_{h+1} (T_h ⊗ T_h) + 2 (T_hᵀ W_{h+1} T_h) ⊗ R_h,

    T_h = S_h P_h, S_h = (P_h + Q)⁻¹, R_h = P_h − P_h S_h P_h (from dS = T dY Tᵀ and
    d²S = −2 T dY R dY Tᵀ); the last stage has the first term only.

    Returns
    -------
    grad : ndarray (H, M, 2)
    blocks : ndarray (H, 2M, 2M)
    """
    H = hz.H
    P = hz.P  # (H, N, 2, 2)
    W = _adjoint(hz, c)
    N = P.shape[1]

    def kron(A, B):  # per target, (N, 4, 4)
        return (A[:, :, None, :, None] * B[:, None, :, None, :]).reshape(N, 4, 4)

    Ks = np.empty((H, N, 4, 4))
    for h in reversed(range(H)):
        Ph = P[h]
        K = 2.0 * c[h] * kron(Ph @ Ph, Ph)
        if h < H - 1:
            S = inv2(hz.prior[h + 1])  # (P_h + Q)⁻¹
            T = S @ Ph
            TT = kron(T, T)
            K += TT.transpose(0, 2, 1) @ Ks[h + 1] @ TT
            K += 2.0 * kron(T.transpose(0, 2, 1) @ W[h + 1] @ T, Ph - Ph @ S @ Ph)
        Ks[h] = K
    pairs = sensing.pair_terms(hz.X, z_hat, sensor)  # every stage at once
    grad, blocks = sensing.weighted_trace_hessian(pairs, W, Ks, sensor)
    return grad, blocks


def information_jacobian(hz: Horizon, z_hat: np.ndarray, sensor: SensorModel) -> np.ndarray:
    """D[h, s] = ∂Y_h/∂x_s at one path (``hz.X`` of shape (H, M, 2)).

    Returns
    -------
    D : ndarray (H, H, M, N, 2, 2, 2)
        Axes: stage h of Y, stage s of the position, robot i, target j, matrix row, matrix
        column, coordinate k of x_{s,i}. Zero for s > h.
    """
    H = hz.H
    dI = sensing.information_gradient(hz.X, z_hat, sensor)  # (H, M, N, 2, 2, 2)
    D = np.zeros((H, *dI.shape))
    T = inv2(hz.prior[1:]) @ hz.P[:-1]  # T_h = S_h P_h, h < H − 1
    for h in range(H):
        D[h, h] = dI[h]
        if h:
            D[h, :h] = np.einsum("jab,sijbck,jdc->sijadk", T[h - 1], D[h - 1, :h], T[h - 1])
    return D


def information_linearization(
    hz: Horizon, z_hat: np.ndarray, sensor: SensorModel, B: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    """Entries of Y_h at one path and their Jacobian w.r.t. the controls.

    Parameters
    ----------
    B : ndarray (2HM, 2HM) or None
        :func:`control_map`; None gives the Jacobian w.r.t. the positions (H, M, 2) instead.

    Returns
    -------
    Yk : ndarray (H, 3N)
        (Y00, Y01, Y11) of every target, target-major.
    G : ndarray (H, 3N, 2HM)
        ∂Yk[h]/∂u, u in C order (stage, robot, coordinate); zero beyond the columns of
        stage h (block lower triangular).
    """
    H, N = hz.H, z_hat.shape[0]
    D = information_jacobian(hz, z_hat, sensor)  # (H, H, M, N, 2, 2, 2)
    Yk = np.stack([hz.Y[..., 0, 0], hz.Y[..., 0, 1], hz.Y[..., 1, 1]], axis=-1)
    dE = np.stack([D[..., 0, 0, :], D[..., 0, 1, :], D[..., 1, 1, :]], axis=-2)
    # (h, s, i, j, e, k) -> (h, j, e, s, i, k): rows (target, entry), columns C order.
    J = dE.transpose(0, 3, 4, 1, 2, 5).reshape(H, 3 * N, -1)
    return Yk.reshape(H, 3 * N), J if B is None else J @ B


def information_model_hessian(hz: Horizon, G: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Hessian at Δu = 0 of the information model Σ_h c_h Σ_j Tr((Y_hj^k + G_hj Δu)⁻¹).

    With P = (Y^k)⁻¹ and G_a the 2×2 matrix of column a, ∂²Tr(Y⁻¹)/∂u_a∂u_b =
    2 Tr(P G_a P G_b P) (the information's own curvature in x is what the model lacks).

    Parameters
    ----------
    G : ndarray (H, 3N, n)
        From :func:`information_linearization` (w.r.t. the controls or the positions: the
        Hessian is w.r.t. the same coordinates).
    """
    H, N = hz.H, hz.P.shape[-3]
    Ge = G.reshape(H, N, 3, -1)
    Gm = np.stack([Ge[:, :, 0], Ge[:, :, 1], Ge[:, :, 1], Ge[:, :, 2]], axis=2)
    Gm = Gm.reshape(H, N, 2, 2, -1)
    PG = np.einsum("hjxy,hjyza->hjxza", hz.P, Gm)  # P G_a
    PGP = np.einsum("hjxza,hjzw->hjxwa", PG, hz.P)  # P G_a P
    return 2.0 * np.einsum("h,hjxza,hjzxb->ab", c, PG, PGP)


def control_map(H: int, M: int, Phi: np.ndarray, Lam: np.ndarray) -> np.ndarray:
    """∂x/∂u of the dynamics over the horizon, (2HM, 2HM), both sides in C order (h, i, k).

    x_h = Φ x_{h−1} + Λ u_h gives ∂x_h/∂u_s = Φ^{h−s} Λ for s ≤ h, per robot.
    """
    B = np.zeros((H, M, 2, H, M, 2))
    idx = np.arange(M)
    block = Lam
    for lag in range(H):  # block = Φ^lag Λ
        for s in range(H - lag):
            B[s + lag, idx, :, s, idx, :] = block
        block = Phi @ block
    return B.reshape(2 * H * M, 2 * H * M)
