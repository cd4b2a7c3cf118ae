"""The EKF of the closed loop: random-walk prediction, simulated range-bearing measurements,
and the update in Kalman-gain and information form (eq. cov_inv_update).

The measurement model and its Jacobians are :mod:`scp_dzone.sensing`'s (same min-range
guard); bearings are in the world frame (the paper's heading φ_i taken as 0). The two update
forms agree to 1e-10 (a test checks it).
"""

from __future__ import annotations

import numpy as np

from .sensing import (
    SensorModel,
    _points,
    measurement_jacobians,
    noise_information,
    posterior_covariance,
    predict_covariance,
)

__all__ = [
    "ekf_predict",
    "ekf_update",
    "ekf_update_information",
    "measure",
    "range_bearing",
    "wrap_angle",
]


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
    IKH = np.eye(2) - K @ H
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
