"""Range-bearing sensing, EKF and the tracking objective Tr(P_{t+1}) (DESIGN §1).

Robot i at ``x_i``, target j with estimate ``z_hat_j``; ``p = x_i - z_hat_j``, ``d = ‖p‖``.
Each robot measures range ``d`` and bearing ``θ = atan2(Δy, Δx)``, ``Δ = z - x`` (world frame:
the robot orientation φ_i of the paper is taken as 0). The measurement matrix of the pair is
``H_ij = [h_dᵀ; h_θᵀ]`` with ``h_d = -p/d`` and ``h_θ = J p/d²``, ``J = [[0, 1], [-1, 0]]``
(rotation by -π/2), and the inverse noise variances are ``R_d⁻¹ = a_d exp(-λ_d d)``,
``R_θ⁻¹ = a_θ exp(-λ_θ d)``. Per target (the team covariance is block diagonal) the
information-form EKF update (eq. cov_inv_update) gives

    Y_j(x) = (P⁻_j)⁻¹ + Σ_i H_ijᵀ R_ij⁻¹ H_ij,   Tr(P_{t+1}) = Σ_j Tr(Y_j(x)⁻¹),

the first term of eq. opt_approx_objective.

Min-range guard
---------------
``h_θ ~ 1/d`` is singular at ``d = 0``. In the Jacobians, noise weights, information and its
derivatives the distance is replaced by ``d = sqrt(‖p‖² + m²)``, ``m = MIN_RANGE`` (or
``SensorModel.min_range``): C∞ in ``p``, so analytic gradients match finite differences
everywhere and nothing is NaN/inf, even at ``p = 0``. For ``‖p‖ ≫ m`` it changes the information
by a relative ``≈ m²/‖p‖²`` (4e-4 at ‖p‖ = 0.05). Inside it, the range and bearing information
``R_d⁻¹ ‖p‖²/d²`` and ``R_θ⁻¹ ‖p‖²/d⁴`` vanish at ``p = 0``: a robot on the estimate adds nothing
(Tr(P_{t+1}) is the prior trace there), the lone-robot trace increases with distance only for
``‖p‖ ≳ (2m²/λ_d)^{1/3}`` (0.02 by default), and it rises back to the prior value within
``‖p‖ ~ m² sqrt(λ(Y⁻)/a_θ)`` (~3e-7): smooth, but steep. :func:`range_bearing` is unguarded.

Information of one pair, written without cancellation (q = J p)::

    I_ij = f ppᵀ + g qqᵀ,   f = R_d⁻¹(d)/d²,   g = R_θ⁻¹(d)/d⁴,

and since ``∂d/∂p = p/d``, ``f' = -f(λ_d + 2/d)``, ``g' = -g(λ_θ + 4/d)``::

    ∂I/∂p_k = (f'/d) p_k ppᵀ + f (e_k pᵀ + p e_kᵀ) + (g'/d) p_k qqᵀ + g (J e_k qᵀ + q (J e_k)ᵀ).

``∂Y_j/∂x_i = ∂I_ij/∂p``. The coefficients are written once, in ``_coefficients``; the
objective gradient contracts this formula directly instead of forming the tensor.

Array arguments: ``x`` (M, 2) robot positions, or (..., M, 2), a batch of candidate teams, where
the result shape starts with ``...``; ``z_hat`` (N, 2) target estimates; ``P_prior`` (N, 2, 2)
the *predicted* covariance ``P⁻`` (:func:`predict_covariance`); ``sensor`` a :class:`SensorModel`.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, fields

import numpy as np

from .errors import SettingsError

__all__ = [
    "MIN_RANGE",
    "SensorModel",
    "ekf_predict",
    "ekf_update",
    "ekf_update_information",
    "information_gradient",
    "information_matrices",
    "measure",
    "measurement_information",
    "measurement_jacobians",
    "noise_information",
    "posterior_covariance",
    "posterior_trace",
    "posterior_trace_and_grad",
    "predict_covariance",
    "range_bearing",
    "wrap_angle",
]

#: Minimum range m of the guard ``d = sqrt(‖p‖² + m²)`` (length units of the scenario).
MIN_RANGE = 1e-3

# Rotation by -π/2 (paper: "J is the rotational matrix applied at -π/2"); J p = (p_y, -p_x).
_J = np.array([[0.0, 1.0], [-1.0, 0.0]])
_EYE = np.eye(2)


@dataclass(frozen=True, kw_only=True)
class SensorModel:
    """Range and bearing sensor with distance-dependent noise, ``R⁻¹ = peak·exp(-decay·d)``.

    Parameters
    ----------
    range_peak, bearing_peak : float
        ``a_d``, ``a_θ``: inverse noise variance at zero distance, > 0.
    range_decay, bearing_decay : float
        ``λ_d``, ``λ_θ``: exponential decay rate of the information with distance, ≥ 0.
    min_range : float
        ``m`` of the min-range guard ``d = sqrt(‖p‖² + m²)`` (module docstring), > 0.

    Raises
    ------
    SettingsError
        If a field is not a finite real number in its range; the error names the field.
    """

    range_peak: float = 15.0
    range_decay: float = 0.2
    bearing_peak: float = 15.0
    bearing_decay: float = 0.2
    min_range: float = MIN_RANGE

    def __post_init__(self) -> None:
        for field in fields(self):
            value = getattr(self, field.name)
            name = f"SensorModel.{field.name}"
            if isinstance(value, bool) or not isinstance(value, numbers.Real):
                raise SettingsError(name, value, "must be a real number")
            if not math.isfinite(value):
                raise SettingsError(name, value, "must be finite")
            decay = field.name.endswith("decay")
            if (value < 0) if decay else (value <= 0):
                raise SettingsError(name, value, "must be >= 0" if decay else "must be > 0")


def _points(name: str, a: object) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    if a.ndim < 2 or a.shape[-1] != 2:
        raise SettingsError(name, a.shape, "must have shape (..., count, 2)")
    return a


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


def _offsets(x: np.ndarray, z_hat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Components ``(p_x, p_y)`` of ``p = x_i - z_hat_j``, each of shape (..., M, N)."""
    p = _points("x", x)[..., :, None, :] - _points("z_hat", z_hat)
    return p[..., 0], p[..., 1]


def noise_information(d: np.ndarray, sensor: SensorModel) -> tuple[np.ndarray, np.ndarray]:
    """Inverse noise variances ``(R_d⁻¹, R_θ⁻¹) = (a_d e^{-λ_d d}, a_θ e^{-λ_θ d})``, each (M, N).

    ``d`` (M, N) is normally the guarded distance returned by :func:`measurement_jacobians`.
    """
    d = np.asarray(d, dtype=float)
    return (
        sensor.range_peak * np.exp(-sensor.range_decay * d),
        sensor.bearing_peak * np.exp(-sensor.bearing_decay * d),
    )


def _coefficients(px, py, sensor: SensorModel, derivative: bool):
    """``f, g`` of ``I = f ppᵀ + g qqᵀ`` and, if asked, ``φ = f'/d``, ``γ = g'/d``."""
    d = np.sqrt(px * px + py * py + sensor.min_range**2)
    r_d, r_theta = noise_information(d, sensor)
    inv_d = 1.0 / d
    inv_d2 = inv_d * inv_d
    f = r_d * inv_d2
    g = r_theta * inv_d2 * inv_d2
    if not derivative:
        return f, g
    # -λ from the exp weight, -2/d (-4/d) from 1/d² (1/d⁴), the last 1/d from ∂d/∂p = p/d.
    phi = -f * (sensor.range_decay + 2.0 * inv_d) * inv_d
    gamma = -g * (sensor.bearing_decay + 4.0 * inv_d) * inv_d
    return f, g, phi, gamma


def _summed_information(px, py, f, g):
    """Entries ``(I00, I01, I11)`` of ``Σ_i (f ppᵀ + g qqᵀ)``, each (..., N)."""
    fx, fy, gx, gy = f * px, f * py, g * px, g * py
    I00, I01, I11 = fx * px + gy * py, (fx - gx) * py, fy * py + gx * px
    # ndarray methods, not np.sum/np.any: the wrappers cost µs on tiny arrays (SCP inner loop).
    return I00.sum(axis=-2), I01.sum(axis=-2), I11.sum(axis=-2)


def measurement_jacobians(
    x: np.ndarray, z_hat: np.ndarray, min_range: float = MIN_RANGE
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows of ``H_ij``: gradients of range and bearing w.r.t. the target position.

    Parameters
    ----------
    x, z_hat : ndarray, shapes (M, 2), (N, 2)
        Robots and the linearisation point.
    min_range : float
        ``m`` of the guard ``d = sqrt(‖p‖² + m²)``; 0 gives the exact (singular) Jacobians.

    Returns
    -------
    h_d, h_theta : ndarray, shape (M, N, 2)
        ``-p/d`` and ``J p/d²``.
    d : ndarray, shape (M, N)
        The guarded distance used in both.
    """
    if not (min_range >= 0 and math.isfinite(min_range)):
        raise SettingsError("min_range", min_range, "must be finite and >= 0")
    px, py = _offsets(x, z_hat)
    d = np.sqrt(px * px + py * py + min_range**2)
    d2 = d * d
    return np.stack([-px / d, -py / d], axis=-1), np.stack([py / d2, -px / d2], axis=-1), d


def measurement_information(x: np.ndarray, z_hat: np.ndarray, sensor: SensorModel) -> np.ndarray:
    """Team information ``Σ_i H_ijᵀ R_ij⁻¹ H_ij`` (eq. cov_inv_update): (..., N, 2, 2)."""
    px, py = _offsets(x, z_hat)
    return _sym(*_summed_information(px, py, *_coefficients(px, py, sensor, False)))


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
    px, py = _offsets(x, z_hat)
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
        Target estimates (N, 2), predicted covariance ``P⁻`` (N, 2, 2), :class:`SensorModel`.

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
    docstring (exp weights and min-range guard included) contracted in closed form. Arguments
    as :func:`posterior_trace`.

    Returns
    -------
    value : float or ndarray, shape (...)
    grad : ndarray, shape (..., M, 2)
    """
    px, py, coeffs, Y00, Y01, Y11 = _information_entries(x, z_hat, P_prior, sensor, True)
    f, g, phi, gamma = coeffs
    inv_det = 1.0 / (Y00 * Y11 - Y01 * Y01)
    value = ((Y00 + Y11) * inv_det).sum(axis=-1)
    # W = Y⁻¹Y⁻¹ = adj(Y)²/det², broadcast over robots.
    inv_det2 = inv_det * inv_det
    W00 = ((Y11 * Y11 + Y01 * Y01) * inv_det2)[..., None, :]
    W01 = (-Y01 * (Y00 + Y11) * inv_det2)[..., None, :]
    W11 = ((Y00 * Y00 + Y01 * Y01) * inv_det2)[..., None, :]
    Wp_x, Wp_y = W00 * px + W01 * py, W01 * px + W11 * py
    Wq_x, Wq_y = W00 * py - W01 * px, W01 * py - W11 * px  # q = J p = (p_y, -p_x)
    c = phi * (px * Wp_x + py * Wp_y) + gamma * (py * Wq_x - px * Wq_y)
    # Tr(W ∂I/∂p_k) = c p_k + 2f (Wp)_k + 2g (Jᵀ W q)_k, with Jᵀ v = (-v_y, v_x).
    f2, g2 = 2.0 * f, 2.0 * g
    grad = np.empty((*px.shape[:-1], 2))
    grad[..., 0] = -(c * px + f2 * Wp_x - g2 * Wq_y).sum(axis=-1)
    grad[..., 1] = -(c * py + f2 * Wp_y + g2 * Wq_x).sum(axis=-1)
    return (float(value) if value.ndim == 0 else value), grad


def information_gradient(x: np.ndarray, z_hat: np.ndarray, sensor: SensorModel) -> np.ndarray:
    """Derivative ``∂Y_j/∂x_{ik}`` of the information matrices, to linearise ``Y_j(x)``.

    ``Y_j(x) ≈ Y_j(x⁰) + Σ_{i,k} dY[i, j, :, :, k] (x - x⁰)_{ik}``; the prior term does not
    depend on ``x``. Same formula and guard as :func:`posterior_trace_and_grad`; ``x`` may be
    (..., M, 2).

    Returns
    -------
    dY : ndarray, shape (..., M, N, 2, 2, 2)
        Axes: robot i, target j, matrix row, matrix column, coordinate k of ``x_i``.
    """
    px, py = _offsets(x, z_hat)
    f, g, phi, gamma = (c[..., None, None, None] for c in _coefficients(px, py, sensor, True))
    p, q = np.stack([px, py], axis=-1), np.stack([py, -px], axis=-1)
    pa, pb, pk = p[..., :, None, None], p[..., None, :, None], p[..., None, None, :]
    qa, qb = q[..., :, None, None], q[..., None, :, None]
    # Index [a, b, k]: δ_ak is _EYE[:, None, :], δ_bk is _EYE[None, :, :]; J_ak, J_bk likewise.
    return (
        phi * pk * pa * pb
        + f * (_EYE[:, None, :] * pb + pa * _EYE[None, :, :])
        + gamma * pk * qa * qb
        + g * (_J[:, None, :] * qb + qa * _J[None, :, :])
    )


# ----------------------------------------------------------------------------- EKF


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Wrap angles to (-π, π]."""
    return np.pi - np.mod(np.pi - np.asarray(a, dtype=float), 2.0 * np.pi)


def range_bearing(x: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Unguarded ``[d_ij, θ_ij]`` (M, N, 2), ``θ = atan2(Δy, Δx)``, ``Δ = z_j - x_i``."""
    delta = _points("z", z)[None, :, :] - _points("x", x)[:, None, :]
    dx, dy = delta[..., 0], delta[..., 1]
    return np.stack([np.hypot(dx, dy), np.arctan2(dy, dx)], axis=-1)


def ekf_predict(
    z_hat: np.ndarray, P: np.ndarray, Q, A: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """EKF prediction ``z⁻ = A z_hat``, ``P⁻ = A P Aᵀ + Q`` (random walk when A = I).

    Returns ``(z_hat, P)``, shapes (N, 2), (N, 2, 2); ``Q`` and ``A`` as :func:`predict_covariance`.
    """
    z_hat = _points("z_hat", z_hat)
    if A is not None:
        z_hat = np.einsum("...ab,...b->...a", np.asarray(A, dtype=float), z_hat)
    return z_hat.copy(), predict_covariance(P, Q, A)


def measure(
    x: np.ndarray, z_true: np.ndarray, sensor: SensorModel, rng: np.random.Generator
) -> np.ndarray:
    """Simulated range-bearing measurements of every target by every robot, shape (M, N, 2).

    Zero-mean Gaussian noise of variance ``1/(peak·exp(-decay·d))`` at the guarded true
    distance; the bearing is wrapped to (-π, π]. No field-of-view limit.
    """
    y = range_bearing(x, z_true)
    r_d, r_theta = noise_information(np.sqrt(y[..., 0] ** 2 + sensor.min_range**2), sensor)
    y += np.stack([r_d, r_theta], axis=-1) ** -0.5 * rng.standard_normal(y.shape)
    y[..., 1] = wrap_angle(y[..., 1])
    return y


def _linearise(z_hat, x, y, sensor):
    """Jacobians and information at the predicted estimate, and the wrapped innovation."""
    h_d, h_theta, d = measurement_jacobians(x, z_hat, sensor.min_range)
    r_d, r_theta = noise_information(d, sensor)
    nu = np.asarray(y, dtype=float) - range_bearing(x, z_hat)
    nu[..., 1] = wrap_angle(nu[..., 1])
    return h_d, h_theta, r_d, r_theta, nu


def ekf_update(
    z_hat: np.ndarray, P_prior: np.ndarray, x: np.ndarray, y: np.ndarray, sensor: SensorModel
) -> tuple[np.ndarray, np.ndarray]:
    """EKF update in Kalman-gain form, the 2M measurements of each target stacked.

    ``H_j = [H_1j; …; H_Mj]`` (2M, 2) at the predicted estimate, ``R_j`` diagonal,
    ``K = P⁻ Hᵀ (H P⁻ Hᵀ + R)⁻¹``, ``z⁺ = z⁻ + K ν`` with the bearing innovation wrapped to
    (-π, π], and the Joseph form ``P⁺ = (I - KH) P⁻ (I - KH)ᵀ + K R Kᵀ`` (symmetric; equal to
    ``(I - KH) P⁻`` and to the information form, :func:`ekf_update_information`).

    Parameters
    ----------
    z_hat, P_prior : ndarray, shapes (N, 2), (N, 2, 2)
        Predicted estimate and covariance.
    x : ndarray, shape (M, 2)
    y : ndarray, shape (M, N, 2)
        Range and bearing measurements, as from :func:`measure`.
    sensor : SensorModel

    Returns
    -------
    z_hat, P : ndarray, shapes (N, 2), (N, 2, 2)
    """
    z_hat = _points("z_hat", z_hat)
    P = np.asarray(P_prior, dtype=float)
    h_d, h_theta, r_d, r_theta, nu = _linearise(z_hat, x, y, sensor)
    M, N = r_d.shape
    # (M, N, 2 rows, 2) -> (N, 2M, 2), rows ordered range_1, bearing_1, range_2, …
    H = np.stack([h_d, h_theta], axis=2).transpose(1, 0, 2, 3).reshape(N, 2 * M, 2)
    R = (1.0 / np.stack([r_d, r_theta], axis=-1)).transpose(1, 0, 2).reshape(N, 2 * M)
    nu = nu.transpose(1, 0, 2).reshape(N, 2 * M)
    HP = H @ P
    S = HP @ np.swapaxes(H, -1, -2) + R[:, :, None] * np.eye(2 * M)
    K = np.swapaxes(np.linalg.solve(S, HP), -1, -2)  # S, P symmetric: (S⁻¹HP)ᵀ = PHᵀS⁻¹
    IKH = _EYE - K @ H
    P_new = IKH @ P @ np.swapaxes(IKH, -1, -2) + (K * R[:, None, :]) @ np.swapaxes(K, -1, -2)
    return z_hat + (K @ nu[..., None])[..., 0], 0.5 * (P_new + np.swapaxes(P_new, -1, -2))


def ekf_update_information(
    z_hat: np.ndarray, P_prior: np.ndarray, x: np.ndarray, y: np.ndarray, sensor: SensorModel
) -> tuple[np.ndarray, np.ndarray]:
    """EKF update in information form (eq. cov_inv_update); arguments as :func:`ekf_update`.

    ``P⁺ = ((P⁻)⁻¹ + Σ_i H_ijᵀ R_ij⁻¹ H_ij)⁻¹``, ``z⁺ = z⁻ + P⁺ Σ_i H_ijᵀ R_ij⁻¹ ν_ij``; only
    2×2 inverses, so cheaper than the gain form when M is large.
    """
    z_hat = _points("z_hat", z_hat)
    h_d, h_theta, r_d, r_theta, nu = _linearise(z_hat, x, y, sensor)
    P_new = posterior_covariance(x, z_hat, P_prior, sensor)
    # Hᵀ R⁻¹ ν per target, summed over robots: (N, 2)
    info = (r_d * nu[..., 0])[..., None] * h_d + (r_theta * nu[..., 1])[..., None] * h_theta
    return z_hat + (P_new @ info.sum(axis=0)[..., None])[..., 0], P_new
