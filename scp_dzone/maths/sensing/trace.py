"""The predicted information and the tracking objective Tr(P_{t+1}) (eq. opt_approx_objective),
with its analytic gradients, on the measurement model of
:mod:`scp_dzone.maths.sensing.measurement`.

Per target (the team covariance is block diagonal) the information-form update (eq.
cov_inv_update) gives

    Y_j(x) = (P⁻_j)⁻¹ + Σ_i H_ijᵀ R_ij⁻¹ H_ij,   Tr(P_{t+1}) = Σ_j Tr(Y_j(x)⁻¹),

the first term of eq. opt_approx_objective, with ``H`` at the estimate.

Information of one pair, written without cancellation (q = J p)::

    I_ij = f ppᵀ + g qqᵀ,   f = R_d⁻¹(d)/d²,   g = R_θ⁻¹(d)/d⁴,

and since ``∂d/∂p = p/d``, ``f' = -f(λ_d + 2/d)``, ``g' = -g(λ_θ + 4/d)``::

    ∂I/∂p_k = (f'/d) p_k ppᵀ + f (e_k pᵀ + p e_kᵀ) + (g'/d) p_k qqᵀ + g (J e_k qᵀ + q (J e_k)ᵀ).

``∂Y_j/∂x_i = ∂I_ij/∂p``. The coefficients are written once, in ``_coefficients``. A trace
against this derivative needs no (..., M, N, 2, 2, 2) tensor (:func:`information_gradient`):
for a symmetric weight W, with v = W p and w = W q::

    Tr(W ∂I/∂p_k) = c p_k + 2f v_k + 2g (Jᵀ w)_k,   c = (f'/d) pᵀ v + (g'/d) qᵀ w,

evaluated in closed form by :func:`weighted_information_gradient` (W = Y⁻² gives the gradient
of :func:`posterior_trace_and_grad`, other W the chain rule through a horizon of updates).

Array arguments: ``x`` (M, 2) robot positions, or (..., M, 2), a batch of candidate teams, where the
result shape starts with ``...``; ``z_hat`` (N, 2) target estimates; ``P_prior`` (N, 2, 2) the
*predicted* covariance ``P⁻`` (:func:`predict_covariance`); ``sensor`` a
:class:`~scp_dzone.maths.sensing.measurement.SensorModel`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scp_dzone.errors import SettingsError
from scp_dzone.maths.sensing.measurement import (
    J,
    SensorModel,
    as_points,
    noise_information,
    offsets,
)

__all__ = [
    "PairTerms",
    "information_gradient",
    "information_matrices",
    "measurement_information",
    "pair_terms",
    "posterior_covariance",
    "posterior_terms",
    "posterior_trace",
    "posterior_trace_and_grad",
    "posterior_trace_hessian",
    "predict_covariance",
    "weighted_information_gradient",
    "weighted_trace_hessian",
]

_EYE = np.eye(2)
_J = J
_JT = J.T.copy()


def _inv2_entries(P: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Entries ``(00, 01, 11)`` of the inverse of 2×2 SPD matrices (np.linalg.inv is slower)."""
    P = np.asarray(P, dtype=float)
    det = P[..., 0, 0] * P[..., 1, 1] - P[..., 0, 1] * P[..., 1, 0]
    if not np.minimum(det, P[..., 0, 0]).min() > 0:  # also rejects NaN
        raise SettingsError("P", "not positive definite", "covariance must be SPD")
    inv_det = 1.0 / det
    return P[..., 1, 1] * inv_det, -P[..., 0, 1] * inv_det, P[..., 0, 0] * inv_det


def _sym(a00, a01, a11) -> np.ndarray:
    out = np.empty((*a00.shape, 2, 2))
    out[..., 0, 0], out[..., 0, 1], out[..., 1, 0], out[..., 1, 1] = a00, a01, a01, a11
    return out


def _moved(a: np.ndarray, source: int, destination: int) -> np.ndarray:
    """``np.moveaxis`` for one axis, without its argument checks (µs on small arrays)."""
    order = list(range(a.ndim))
    order.insert(destination % a.ndim, order.pop(source % a.ndim))
    return a.transpose(order)


def _pair_offsets(x: np.ndarray, z_hat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(p_x, p_y)`` pair-major: shape (M, N, ...), the batch axes of ``x`` last, C order.

    Sums over robots and targets then run over outer axes, with the batch as the long inner
    loop (the (..., M, N) layout sums over short inner loops: ~10× slower on large batches),
    and per-target weights (N, ...) broadcast over robots without a short inner loop. The
    entries are those of :func:`~scp_dzone.maths.sensing.measurement.offsets`, so the sums over
    robots agree exactly.
    """
    x, z_hat = as_points("x", x), as_points("z_hat", z_hat)
    if x.ndim == 2:  # one team: (M, N) either way
        return offsets(x, z_hat)
    xm = _moved(x, -2, 0)[:, None]  # (M, 1, ..., 2)
    zt = z_hat.reshape(z_hat.shape[0], *(1,) * (x.ndim - 2), 2)  # (N, 1 …, 2)
    return (
        np.subtract(xm[..., 0], zt[..., 0], order="C"),
        np.subtract(xm[..., 1], zt[..., 1], order="C"),
    )


# The helpers below work in place where they can. On a finite-difference batch (~10⁴-10⁵
# pairs) a temporary is a large block that the allocator hands back to the OS when freed, so
# every live temporary is fresh memory on the next call and its page faults cost several times
# the arithmetic (measured: 16 live temporaries of 174 kB, 0.74 ms against 0.12 ms).


def _coefficients(px, py, sensor: SensorModel, derivative: bool):
    """``f, g`` of ``I = f ppᵀ + g qqᵀ`` and, if asked, ``φ = f'/d``, ``γ = g'/d``."""
    d = px * px
    d += py * py
    d += sensor.min_range**2
    np.sqrt(d, out=d)
    f, g = noise_information(d, sensor)  # R_d⁻¹, R_θ⁻¹, scaled in place below
    inv_d = np.divide(1.0, d, out=d)
    inv_d2 = inv_d * inv_d
    f *= inv_d2  # R_d⁻¹/d²
    g *= inv_d2
    g *= inv_d2  # R_θ⁻¹/d⁴
    if not derivative:
        return f, g
    # -λ from the exp weight, -2/d (-4/d) from 1/d² (1/d⁴), the last 1/d from ∂d/∂p = p/d:
    # φ = -f (λ_d + 2/d)/d, γ = -g (λ_θ + 4/d)/d.
    phi = np.multiply(inv_d, 2.0)
    gamma = np.multiply(inv_d, 4.0, out=inv_d2)
    for c, coef, decay in ((phi, f, sensor.range_decay), (gamma, g, sensor.bearing_decay)):
        c += decay
        c *= coef
        c *= inv_d
        np.negative(c, out=c)
    return f, g, phi, gamma


def _summed_information(px, py, f, g, axis=-2):
    """Entries ``(I00, I01, I11)`` of ``Σ_i (f ppᵀ + g qqᵀ)``, summed over the robot ``axis``.

    ``I00 = f p_x² + g p_y²``, ``I01 = (f - g) p_x p_y``, ``I11 = f p_y² + g p_x²`` per pair.
    """
    # ndarray methods, not np.sum/np.any: the wrappers cost µs on tiny arrays (SCP inner loop).
    a, b = f * px, g * py
    a *= px
    b *= py
    a += b
    I00 = a.sum(axis=axis)
    gx = np.multiply(g, px, out=b)
    np.subtract(f * px, gx, out=a)
    a *= py
    I01 = a.sum(axis=axis)
    gx *= px
    np.multiply(f, py, out=a)
    a *= py
    a += gx
    return I00, I01, a.sum(axis=axis)


def measurement_information(x: np.ndarray, z_hat: np.ndarray, sensor: SensorModel) -> np.ndarray:
    """Team information ``Σ_i H_ijᵀ R_ij⁻¹ H_ij`` (eq. cov_inv_update): (..., N, 2, 2)."""
    x = as_points("x", x)
    px, py = _pair_offsets(x, z_hat)
    info = _summed_information(px, py, *_coefficients(px, py, sensor, False), axis=0)  # (N, ...)
    return _sym(*(_moved(e, 0, -1) for e in info) if x.ndim > 2 else info)


def predict_covariance(P: np.ndarray, Q, A: np.ndarray | None = None) -> np.ndarray:
    """EKF prediction ``P⁻ = A P Aᵀ + Q`` per target (random walk: A = I), shape (N, 2, 2).

    Parameters
    ----------
    P : ndarray, shape (N, 2, 2)
    Q : float or ndarray, shape (2, 2) or (N, 2, 2)
        Process noise; a scalar ``q`` means ``q·I``.
    A : ndarray, shape (2, 2) or (N, 2, 2), optional
        Target process matrix, identity when omitted.
    """
    P = np.asarray(P, dtype=float)
    Q = np.asarray(Q, dtype=float)
    if Q.ndim == 0:
        if not (Q >= 0 and np.isfinite(Q)):
            raise SettingsError("Q", float(Q), "process noise q must be finite and >= 0")
        Q = Q * _EYE
    if A is not None:
        A = np.asarray(A, dtype=float)
        P = A @ P @ np.swapaxes(A, -1, -2)
    return P + Q


def information_matrices(
    x: np.ndarray, z_hat: np.ndarray, P_prior: np.ndarray, sensor: SensorModel
) -> np.ndarray:
    """``Y_j(x) = (P⁻_j)⁻¹ + Σ_i H_ijᵀ R_ij⁻¹ H_ij`` (eq. cov_inv_update): (..., N, 2, 2)."""
    return _sym(*_inv2_entries(P_prior)) + measurement_information(x, z_hat, sensor)


def posterior_covariance(
    x: np.ndarray, z_hat: np.ndarray, P_prior: np.ndarray, sensor: SensorModel
) -> np.ndarray:
    """Updated covariance ``P_{t+1} = Y(x)⁻¹`` per target, shape (..., N, 2, 2)."""
    return _sym(*_inv2_entries(information_matrices(x, z_hat, P_prior, sensor)))


def _information_entries(x, z_hat, P_prior, sensor, derivative):
    """Offsets, coefficients and the entries ``Y00, Y01, Y11`` (..., N) of ``Y``."""
    px, py = offsets(x, z_hat)
    coeffs = _coefficients(px, py, sensor, derivative)
    I00, I01, I11 = _summed_information(px, py, coeffs[0], coeffs[1])
    Y00, Y01, Y11 = _inv2_entries(P_prior)
    return px, py, coeffs, Y00 + I00, Y01 + I01, Y11 + I11


def posterior_trace(
    x: np.ndarray, z_hat: np.ndarray, P_prior: np.ndarray, sensor: SensorModel
) -> float | np.ndarray:
    """Tracking objective ``Tr(P_{t+1}) = Σ_j Tr(Y_j(x)⁻¹)`` (eq. opt_approx_objective).

    Parameters
    ----------
    x : ndarray, shape (M, 2) or (..., M, 2)
        Robot positions; leading axes evaluate a batch of candidate team positions.
    z_hat, P_prior, sensor
        Target estimates (N, 2), predicted covariance ``P⁻`` (N, 2, 2),
        :class:`~scp_dzone.maths.sensing.measurement.SensorModel`.

    Returns
    -------
    float or ndarray, shape (...)
    """
    *_, Y00, Y01, Y11 = _information_entries(x, z_hat, P_prior, sensor, False)
    value = ((Y00 + Y11) / (Y00 * Y11 - Y01 * Y01)).sum(axis=-1)  # Tr(Y⁻¹) = Tr(Y)/det(Y)
    return float(value) if value.ndim == 0 else value


def posterior_trace_and_grad(
    x: np.ndarray, z_hat: np.ndarray, P_prior: np.ndarray, sensor: SensorModel
) -> tuple[float | np.ndarray, np.ndarray]:
    """Objective ``Σ_j Tr(Y_j⁻¹)`` and its analytic gradient w.r.t. the robot positions.

    ``∂/∂x_{ik} Tr(Y_j⁻¹) = -Tr(W_j ∂I_ij/∂p_k)``, ``W_j = Y_j⁻²``, with ``∂I/∂p`` of the module
    docstring (exp weights and sensor height included) contracted in closed form. Arguments
    as :func:`posterior_trace`.

    Returns
    -------
    value : float or ndarray, shape (...)
    grad : ndarray, shape (..., M, 2)
    """
    px, py, coeffs, Y00, Y01, Y11 = _information_entries(x, z_hat, P_prior, sensor, True)
    inv_det = 1.0 / (Y00 * Y11 - Y01 * Y01)
    value = ((Y00 + Y11) * inv_det).sum(axis=-1)
    # W = Y⁻¹Y⁻¹ = adj(Y)²/det².
    inv_det2 = inv_det * inv_det
    W00 = (Y11 * Y11 + Y01 * Y01) * inv_det2
    W01 = -Y01 * (Y00 + Y11) * inv_det2
    W11 = (Y00 * Y00 + Y01 * Y01) * inv_det2
    W00, W01, W11 = W00[..., None, :], W01[..., None, :], W11[..., None, :]  # over robots
    grad_x, grad_y = _weighted_contraction(px, py, coeffs, W00, W01, W11, -1)
    grad = np.empty((*grad_x.shape, 2))
    grad[..., 0], grad[..., 1] = grad_x, grad_y
    return (float(value) if value.ndim == 0 else value), np.negative(grad, out=grad)


def _weighted_contraction(px, py, coeffs, W00, W01, W11, axis):
    """``Σ_j Tr(W_j ∂I_ij/∂p_k)`` for k = x, y: the closed form of the module docstring,
    summed over the target ``axis`` of the pair arrays; the entries of symmetric ``W_j``
    broadcast against them. Overwrites ``coeffs``."""
    f, g, phi, gamma = coeffs
    # v = W p, w = W q with q = J p = (p_y, -p_x):
    # v = (W00 p_x + W01 p_y, W01 p_x + W11 p_y), w = (W00 p_y - W01 p_x, W01 p_y - W11 p_x).
    a, b = W01 * py, W01 * px
    v_x = W00 * px
    v_x += a
    w_y = W11 * px
    np.subtract(a, w_y, out=w_y)
    v_y = np.multiply(W11, py, out=a)
    v_y += b
    w_x = W00 * py
    w_x -= b
    # c = φ pᵀv + γ qᵀw, qᵀw = p_y w_x - p_x w_y.
    c = np.multiply(px, v_x, out=b)
    t = py * v_y
    c += t
    c *= phi
    np.multiply(py, w_x, out=t)
    t -= np.multiply(px, w_y, out=phi)
    t *= gamma
    c += t
    # Tr(W ∂I/∂p_k) = c p_k + 2f v_k + 2g (Jᵀ w)_k, with Jᵀ w = (-w_y, w_x).
    f *= 2.0
    g *= 2.0
    np.multiply(c, px, out=t)
    t += np.multiply(f, v_x, out=v_x)
    t -= np.multiply(g, w_y, out=w_y)
    grad_x = t.sum(axis=axis)
    np.multiply(c, py, out=t)
    t += np.multiply(f, v_y, out=v_y)
    t += np.multiply(g, w_x, out=w_x)
    return grad_x, t.sum(axis=axis)


def weighted_information_gradient(
    x: np.ndarray, z_hat: np.ndarray, W: np.ndarray, sensor: SensorModel
) -> np.ndarray:
    """Gradient ``Σ_j Tr(W_j ∂I_ij/∂x_i)`` of ``Σ_j Tr(W_j I_j(x))`` at fixed weights ``W``.

    ``I_j(x) = Σ_i H_ijᵀ R_ij⁻¹ H_ij`` (the prior term does not depend on ``x``). This is the
    contraction ``np.einsum("...jab,...ijabk->...ik", W, information_gradient(x, z_hat,
    sensor))`` in closed form (module docstring), without the (..., M, N, 2, 2, 2) tensor:
    chain rules through ``Y(x)`` reduce to it, e.g. ``W = Y⁻²`` gives minus the gradient of
    :func:`posterior_trace_and_grad`. Same sensor height and exp weights.

    Parameters
    ----------
    x : ndarray, shape (M, 2) or (..., M, 2)
        Robot positions; leading axes are a batch.
    z_hat : ndarray, shape (N, 2)
        Target estimates (the linearisation point).
    W : ndarray, shape (..., N, 2, 2)
        Weight of each target. Only its symmetric part enters (``∂I/∂x`` is symmetric), so
        ``W_j`` and ``W_jᵀ`` give the same result. Leading axes broadcast against those of
        ``x``.
    sensor : SensorModel

    Returns
    -------
    grad : ndarray, shape (..., M, 2)
        ``...`` the broadcast of the leading axes of ``x`` and ``W``.

    Raises
    ------
    SettingsError
        If ``W`` is not (..., N, 2, 2) for the N targets of ``z_hat``.
    """
    x, W = as_points("x", x), np.asarray(W, dtype=float)
    N = as_points("z_hat", z_hat).shape[0]
    if W.ndim < 3 or W.shape[-3:] != (N, 2, 2):
        raise SettingsError("W", W.shape, f"must have shape (..., {N}, 2, 2)")
    lead = x.shape[:-2]
    if W.shape[:-3] != lead:
        lead = np.broadcast_shapes(lead, W.shape[:-3])
    if x.shape[:-2] != lead:  # pairs of the full batch: the contraction works in their shape
        x = np.broadcast_to(x, (*lead, *x.shape[-2:]))
    px, py = _pair_offsets(x, z_hat)  # (M, N, ...)

    def entry(e):  # (..., N) -> (N, [1 …], ...), contiguous, right-aligned to the pairs
        e = np.ascontiguousarray(_moved(e, -1, 0))
        return e.reshape(N, *(1,) * (len(lead) - e.ndim + 1), *e.shape[1:])

    W00, W11 = entry(W[..., 0, 0]), entry(W[..., 1, 1])
    W01 = entry(0.5 * (W[..., 0, 1] + W[..., 1, 0]))  # the symmetric part: exact if W = Wᵀ
    sums = _weighted_contraction(px, py, _coefficients(px, py, sensor, True), W00, W01, W11, 1)
    M = x.shape[-2]
    grad = np.empty((*lead, M, 2))
    for k, total in enumerate(sums):  # (M, ...) -> (..., M)
        grad[..., k] = _moved(total, 0, -1)
    return grad


def information_gradient(x: np.ndarray, z_hat: np.ndarray, sensor: SensorModel) -> np.ndarray:
    """Derivative ``∂Y_j/∂x_{ik}`` of the information matrices, to linearise ``Y_j(x)``.

    ``Y_j(x) ≈ Y_j(x⁰) + Σ_{i,k} dY[i, j, :, :, k] (x - x⁰)_{ik}``; the prior term does not
    depend on ``x``. Same formula and sensor height as :func:`posterior_trace_and_grad`; ``x``
    may be (..., M, 2).

    Returns
    -------
    dY : ndarray, shape (..., M, N, 2, 2, 2)
        Axes: robot i, target j, matrix row, matrix column, coordinate k of ``x_i``.
    """
    px, py = offsets(x, z_hat)
    f, g, phi, gamma = (c[..., None, None, None] for c in _coefficients(px, py, sensor, True))
    p, q = np.stack([px, py], axis=-1), np.stack([py, -px], axis=-1)
    pa, pb, pk = p[..., :, None, None], p[..., None, :, None], p[..., None, None, :]
    qa, qb = q[..., :, None, None], q[..., None, :, None]
    # Index [a, b, k]: δ_ak is _EYE[:, None, :], δ_bk is _EYE[None, :, :]; J_ak, J_bk likewise.
    return (
        phi * pk * pa * pb
        + f * (_EYE[:, None, :] * pb + pa * _EYE[None, :, :])
        + gamma * pk * qa * qb
        + g * (J[:, None, :] * qb + qa * J[None, :, :])
    )


def posterior_trace_hessian(
    x: np.ndarray,
    z_hat: np.ndarray,
    P: np.ndarray,
    sensor: SensorModel,
    pairs: PairTerms | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Gradient and Hessian of ``F = Σ_j Tr(Y_j(x)⁻¹)`` at one team ``x`` (M, 2), analytic.

    ``P`` (N, 2, 2) is the posterior covariance Y(x)⁻¹ at ``x`` (what an evaluation at ``x``
    has already computed, :func:`posterior_covariance`). With D_a = ∂I_ij/∂x_a (a = (i, k))
    and W = P²,

        ∂²F/∂x_a∂x_b = Σ_j 2 Tr(P D_a P D_b P) − δ_{i(a) i(b)} Σ_j ∇²ψ_ij,

    where ψ(p) = Tr(W_j I_ij(p)) = f α + g β, α = pᵀWp, β = qᵀWq, has the pair Hessian

        ∇²ψ = 2f W + 2g W̃ + 2φ (v pᵀ + p vᵀ) + 2γ (ṽ pᵀ + p ṽᵀ) + c I + κ ppᵀ,

    v = Wp, W̃ = JᵀWJ, ṽ = W̃p, φ = f'/d, γ = g'/d, c = αφ + βγ (the gradient's), and
    κ = α (f'' − φ)/d² + β (g'' − γ)/d² from f'' = f (s_f² + 2/d²), s_f = λ_d + 2/d, and
    g'' = g (s_g² + 4/d²), s_g = λ_θ + 4/d (d the 3-D range, ∂d/∂p = p/d). One pass of
    array expressions over the pairs, no finite differences. ``pairs``: the terms an
    evaluation at the same ``x`` computed (:func:`posterior_terms`), else computed here.

    Returns
    -------
    grad : ndarray (M, 2)
    hess : ndarray (2M, 2M)
        Coordinates in C order (robot, coordinate); symmetric.
    """
    if pairs is None:
        pairs = pair_terms(np.asarray(x, dtype=float), z_hat, sensor)
    W = P @ P
    # 2 Tr(P D_a P D_b P) = vec(D_a)ᵀ 2 (P² ⊗ P) vec(D_b) (row-major vec).
    K = 2.0 * (W[:, :, None, :, None] * P[:, None, :, None, :]).reshape(-1, 4, 4)
    return weighted_trace_hessian(pairs, W, K, sensor)


def weighted_trace_hessian(
    pairs: PairTerms, W: np.ndarray, K: np.ndarray, sensor: SensorModel
) -> tuple[np.ndarray, np.ndarray]:
    """Gradient and Hessian at one team of a cost G(Y) of the information, from its
    derivatives in Y: −∂G/∂Y_j = ``W`` (N, 2, 2) and ∂²G/∂Y_j² = ``K`` (N, 4, 4), the
    quadratic form on row-major vec(dY_j).

    ∂G/∂x_a = −Σ_j Tr(W_j D_a), ∂²G/∂x_a∂x_b = Σ_j vec(D_a)ᵀ K_j vec(D_b) − δ_{i(a) i(b)}
    Σ_j ∇²ψ_ij (:func:`posterior_trace_hessian`: G = Tr(Y⁻¹) gives W = P², K = 2 P² ⊗ P).
    A leading axis of L teams (``pairs`` (L, M, N), ``W`` (L, N, 2, 2), ``K``
    (L, N, 4, 4)) gives L results at once: the stages of a horizon with their adjoint
    weights (:func:`scp_dzone.formulations.horizon.stage_hessians`).

    Returns
    -------
    grad : ndarray ([L,] M, 2)
    hess : ndarray ([L,] 2M, 2M)
    """
    px, py, d, f, g = pairs.px, pairs.py, pairs.d, pairs.f, pairs.g  # ([L,] M, N)
    one = px.ndim == 2
    if one:
        px, py, d, f, g = px[None], py[None], d[None], f[None], g[None]
        W, K = W[None], K[None]
    L, M, N = px.shape
    inv_d = 1.0 / d
    s_f, s_g = sensor.range_decay + 2.0 * inv_d, sensor.bearing_decay + 4.0 * inv_d
    phi, gamma = f * s_f, g * s_g
    phi *= -inv_d  # f'/d
    gamma *= -inv_d  # g'/d
    # Vectors and matrices with their components first: p (2, L, M, N), W and
    # W̃ = JᵀWJ (2, 2, L, 1, N) broadcast over robots, so each line is one array operation.
    p = np.stack((px, py))
    q = np.stack((py, -px))  # J p
    Wt = (_JT @ W @ _J).transpose(2, 3, 0, 1)[:, :, :, None]
    W = W.transpose(2, 3, 0, 1)[:, :, :, None]
    v, vt = (W * p).sum(axis=1), (Wt * p).sum(axis=1)  # W p, W̃ p
    alpha, beta = (p * v).sum(axis=0), (p * vt).sum(axis=0)
    c = alpha * phi + beta * gamma
    fg = f * v + g * vt
    grad = -(c * p + 2.0 * fg).sum(axis=-1).transpose(1, 2, 0)
    kappa = (
        alpha * f * (s_f * s_f + 2.0 * inv_d * inv_d + s_f * inv_d)
        + beta * g * (s_g * s_g + 4.0 * inv_d * inv_d + s_g * inv_d)
    ) * (inv_d * inv_d)
    # Pair Hessians of ψ (a, b, L, M, N), summed over targets per robot.
    pp = p[:, None] * p[None]
    u = phi * v + gamma * vt
    up = u[:, None] * p[None]
    pair = 2.0 * (f * W + g * Wt + up + up.swapaxes(0, 1)) + kappa * pp
    pair[0, 0] += c
    pair[1, 1] += c
    blocks = pair.sum(axis=-1)  # (2, 2, L, M)
    # D[k, a, b] = ∂I/∂p_k = p_k (φ ppᵀ + γ qqᵀ) + f (e_k pᵀ + p e_kᵀ) + g (J e_k qᵀ + q (J e_k)ᵀ).
    A = phi * pp + gamma * (q[:, None] * q[None])
    Ep = _EYE[:, :, None, None, None, None] * p[None, None]  # [k, a, b] = δ_ka p_b
    Jq = _J.T[:, :, None, None, None, None] * q[None, None]  # [k, a, b] = J_ak q_b
    D = p[:, None, None] * A[None] + f * (Ep + Ep.swapaxes(1, 2))
    D += g * (Jq + Jq.swapaxes(1, 2))
    D = D.transpose(3, 5, 4, 0, 1, 2).reshape(L, N, 2 * M, 4)  # ((robot, k), entry)
    # Σ_j vec(D_a)ᵀ K_j vec(D_b), summed over targets: one product per team.
    KD = K @ D.swapaxes(-1, -2)  # (L, N, 4, n)
    hess = D.transpose(0, 2, 1, 3).reshape(L, 2 * M, 4 * N) @ KD.reshape(L, 4 * N, 2 * M)
    idx = np.arange(M)
    hess = hess.reshape(L, M, 2, M, 2)
    hess[:, idx, :, idx, :] -= blocks.transpose(3, 2, 0, 1)
    hess = hess.reshape(L, 2 * M, 2 * M)
    hess = 0.5 * (hess + hess.swapaxes(-1, -2))
    return (grad[0], hess[0]) if one else (grad, hess)


@dataclass(frozen=True)
class PairTerms:
    """Per pair (robot i, target j), what :func:`posterior_terms` computed at ``x``, kept for
    :func:`posterior_trace_hessian` at the same ``x``: offsets ``px, py`` (M, N), the 3-D range
    ``d`` and the information coefficients ``f, g`` of I = f ppᵀ + g qqᵀ."""

    px: np.ndarray
    py: np.ndarray
    d: np.ndarray
    f: np.ndarray
    g: np.ndarray


def posterior_terms(
    x: np.ndarray, z_hat: np.ndarray, P_prior: np.ndarray, sensor: SensorModel
) -> tuple[np.ndarray, np.ndarray, PairTerms]:
    """``Y_j(x)`` and ``P_j = Y_j⁻¹`` (N, 2, 2) at one team ``x`` (M, 2), with the pair terms
    they were computed from (:class:`PairTerms`): one evaluation carries what the Hessian at
    the same point needs (:func:`posterior_trace_hessian`)."""
    pairs = pair_terms(x, z_hat, sensor)
    px, py, f, g = pairs.px, pairs.py, pairs.f, pairs.g
    fx, gx = f * px, g * px
    Y00, Y01, Y11 = _inv2_entries(P_prior)
    Y00 = Y00 + (fx * px + g * py * py).sum(axis=0)
    Y01 = Y01 + ((fx - gx) * py).sum(axis=0)
    Y11 = Y11 + (f * py * py + gx * px).sum(axis=0)
    inv_det = 1.0 / (Y00 * Y11 - Y01 * Y01)
    Y, P = _sym(Y00, Y01, Y11), _sym(Y11 * inv_det, -Y01 * inv_det, Y00 * inv_det)
    return Y, P, pairs


def pair_terms(x: np.ndarray, z_hat: np.ndarray, sensor: SensorModel) -> PairTerms:
    """:class:`PairTerms` at one team ``x`` (M, 2), or at L teams (L, M, 2): offsets, 3-D
    range and the information coefficients f, g of every pair."""
    z = np.asarray(z_hat, dtype=float)
    px, py = x[..., :, None, 0] - z[:, 0], x[..., :, None, 1] - z[:, 1]
    d = np.sqrt(px * px + py * py + sensor.min_range**2)
    f, g = noise_information(d, sensor)
    inv_d2 = 1.0 / (d * d)
    f *= inv_d2
    g *= inv_d2 * inv_d2
    return PairTerms(px, py, d, f, g)
