"""The filter of the closed loop: random-walk prediction, simulated range-bearing measurements,
and the update: one linearisation in Kalman-gain or information form (eq. cov_inv_update),
or iterated to the maximum a posteriori estimate (:func:`iekf_update`, the closed loop's).

The measurement function, its Jacobians and its noise are :mod:`scp_dzone.maths.sensing`'s
(:func:`~scp_dzone.maths.sensing.measurement.range_bearing`,
:func:`~scp_dzone.maths.sensing.measurement.measurement_jacobians`,
:func:`~scp_dzone.maths.sensing.measurement.measurement_noise`), the same the planner predicts its
information with; :func:`measure` draws from exactly that model. Bearings are in the world frame
(the paper's heading φ_i taken as 0).

Why iterate
-----------
The planner moves robots to where the predicted information is largest, a horizontal offset of
the order of the sensor height from the estimate, which is also of the order of the estimate's
own error. There the azimuth is far from linear over the prior, and one linearisation at the
predicted estimate is overconfident (README, "Filter consistency"). Iterating the update
(Gauss-Newton on the posterior, Bell & Cathey 1993) puts the linearisation at the estimate it
returns. The noise of this sensor depends on the target's position, so a plain Gauss-Newton
iteration (noise re-evaluated at each iterate) minimises no fixed function and can wander
between the modes of a posterior that is bent around a nearby robot; here each step is halved
until the exact negative log posterior (:func:`neg_log_posterior`) falls, and a target stops
when it no longer does. The covariance is the inverse information at the returned estimate.
"""

from __future__ import annotations

import numpy as np

from scp_dzone.errors import SettingsError
from scp_dzone.maths.sensing import (
    SensorModel,
    as_points,
    measurement_jacobians,
    measurement_noise,
    posterior_covariance,
    predict_covariance,
    range_bearing,
    wrap_angle,
)

__all__ = [
    "ekf_predict",
    "ekf_update",
    "ekf_update_information",
    "iekf_update",
    "innovation",
    "measure",
    "nees",
    "neg_log_posterior",
    "range_bearing",
    "wrap_angle",
]

#: Step halvings of one damped Gauss-Newton iteration of :func:`iekf_update`.
_HALVINGS = 30


def ekf_predict(
    z_hat: np.ndarray, P: np.ndarray, Q, A: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """EKF prediction ``z⁻ = A z_hat``, ``P⁻ = A P Aᵀ + Q`` (random walk when A = I).

    Returns ``(z_hat, P)``, shapes (N, 2), (N, 2, 2); ``Q`` and ``A`` as
    :func:`~scp_dzone.maths.sensing.trace.predict_covariance`.
    """
    z_hat = as_points("z_hat", z_hat)
    if A is not None:
        z_hat = np.einsum("...ab,...b->...a", np.asarray(A, dtype=float), z_hat)
    return z_hat.copy(), predict_covariance(P, Q, A)


def measure(
    x: np.ndarray, z_true: np.ndarray, sensor: SensorModel, rng: np.random.Generator
) -> np.ndarray:
    """Simulated range-bearing measurements of every target by every robot, shape (M, N, 2).

    :func:`~scp_dzone.maths.sensing.measurement.range_bearing` at the true targets plus independent
    zero-mean Gaussian errors of the variances of
    :func:`~scp_dzone.maths.sensing.measurement.measurement_noise` there; the bearing is wrapped to
    (-π, π], and is uniform at the nadir (where its variance is infinite). No field-of-view limit.
    """
    y = range_bearing(x, z_true, sensor.min_range)
    r_d, r_az = measurement_noise(x, z_true, sensor)
    noise = rng.standard_normal(y.shape)
    seen = r_az > 0
    # Far enough away (kilometres) R⁻¹ underflows to 0: such a range carries no information
    # and is drawn as NaN; the filter leaves every zero-information measurement out.
    ranged = r_d > 0
    y[..., 0] += np.divide(noise[..., 0], np.sqrt(r_d, where=ranged, out=np.ones_like(r_d)))
    y[..., 0][~ranged] = np.nan
    y[..., 1] += np.divide(noise[..., 1], np.sqrt(r_az, where=seen, out=np.ones_like(r_az)))
    if not seen.all():
        y[..., 1][~seen] = rng.uniform(-np.pi, np.pi, size=int((~seen).sum()))
    y[..., 1] = wrap_angle(y[..., 1])
    return y


def innovation(x: np.ndarray, z: np.ndarray, y: np.ndarray, sensor: SensorModel) -> np.ndarray:
    """``ν = y - h(z)`` of measurements ``y`` (M, N, 2) at targets ``z``, bearing wrapped to
    (-π, π]; ``h`` is :func:`~scp_dzone.maths.sensing.measurement.range_bearing`."""
    nu = np.asarray(y, dtype=float) - range_bearing(x, z, sensor.min_range)
    nu[..., 1] = wrap_angle(nu[..., 1])
    return nu


def _information_vector(x, z, y, sensor):
    """``Σ_i H_ijᵀ R_ij⁻¹ ν_ij`` (N, 2), everything at ``z``."""
    h_d, h_theta, _ = measurement_jacobians(x, z, sensor.min_range)
    r_d, r_az = measurement_noise(x, z, sensor)
    nu = innovation(x, z, y, sensor)
    # A zero-information measurement (nadir azimuth, underflowed range) is left out.
    w_d = np.where(r_d > 0, r_d * nu[..., 0], 0.0)
    w_az = np.where(r_az > 0, r_az * nu[..., 1], 0.0)
    b = w_d[..., None] * h_d + w_az[..., None] * h_theta
    return b.sum(axis=0)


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
    z_hat = as_points("z_hat", z_hat)
    P = np.asarray(P_prior, dtype=float)
    h_d, h_theta, _ = measurement_jacobians(x, z_hat, sensor.min_range)
    r_d, r_az = measurement_noise(x, z_hat, sensor)
    nu = innovation(x, z_hat, y, sensor)
    M, N = r_d.shape
    # An azimuth at the nadir has h_θ = 0: any finite variance gives it a zero gain column.
    r_az = np.where(r_az > 0, r_az, 1.0)
    # (M, N, 2 rows, 2) -> (N, 2M, 2), rows ordered range_1, bearing_1, range_2, …
    H = np.stack([h_d, h_theta], axis=2).transpose(1, 0, 2, 3).reshape(N, 2 * M, 2)
    R = (1.0 / np.stack([r_d, r_az], axis=-1)).transpose(1, 0, 2).reshape(N, 2 * M)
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
    z_hat = as_points("z_hat", z_hat)
    P_new = posterior_covariance(x, z_hat, P_prior, sensor)
    b = _information_vector(x, z_hat, y, sensor)
    return z_hat + (P_new @ b[..., None])[..., 0], P_new


def iekf_update(
    z_hat: np.ndarray,
    P_prior: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    sensor: SensorModel,
    *,
    max_iterations: int = 20,
    tol: float = 1e-10,
) -> tuple[np.ndarray, np.ndarray]:
    """Iterated EKF update: the maximum a posteriori estimate by damped Gauss-Newton.

    At iterate ``z_i`` (``z_0 = z⁻``), with ``H`` and ``R`` at ``z_i`` and ``Y_i`` the
    information there (:func:`~scp_dzone.maths.sensing.trace.information_matrices`),

        Δ_i = Y_i⁻¹ (Σ_r H_rᵀ R_r⁻¹ ν_r(z_i) - (P⁻)⁻¹ (z_i - z⁻)),

    the Gauss-Newton step with the noise at ``z_i``, halved until :func:`neg_log_posterior`
    falls (at most 30 times; if it never does, the target's estimate is final). A target
    stops when its step has ``Δᵀ Y Δ ≤ tol²``. The first iteration with a full step is
    :func:`ekf_update_information`. Arguments as :func:`ekf_update`.

    Parameters
    ----------
    max_iterations : int
        Gauss-Newton iterations at most, ≥ 1.
    tol : float
        Step size in the posterior's own metric (dimensionless) at which to stop, > 0.

    Returns
    -------
    z_hat, P : ndarray, shapes (N, 2), (N, 2, 2)
        The estimate, whose :func:`neg_log_posterior` is no larger than at ``z⁻``, and
        ``Y⁻¹`` at it.
    """
    if isinstance(max_iterations, bool) or not isinstance(max_iterations, int | np.integer):
        raise SettingsError("max_iterations", max_iterations, "must be an integer >= 1")
    if max_iterations < 1:
        raise SettingsError("max_iterations", max_iterations, "must be an integer >= 1")
    if not tol > 0:
        raise SettingsError("tol", tol, "must be > 0")
    z_prior = as_points("z_hat", z_hat)
    P_prior = np.asarray(P_prior, dtype=float)
    Y_prior = np.linalg.inv(P_prior)
    z = z_prior.copy()
    cost = _cost(x, z, y, sensor, z_prior, Y_prior)
    active = np.ones(len(z), dtype=bool)  # targets still iterating
    for _ in range(max_iterations):
        b = _information_vector(x, z, y, sensor)
        P = posterior_covariance(x, z, P_prior, sensor)
        step = (P @ (b - (Y_prior @ (z - z_prior)[..., None])[..., 0])[..., None])[..., 0]
        step[~active] = 0.0
        alpha, trial_cost = _halved_steps(x, z, step, y, sensor, z_prior, Y_prior, cost)
        active &= alpha > 0  # no decrease along the step: this target's estimate is final
        z = z + alpha[:, None] * step
        cost = np.minimum(cost, trial_cost)
        size = np.einsum("na,nab,nb->n", step, np.linalg.inv(P), step) * alpha**2
        active &= size > tol * tol
        if not active.any():
            break
    return z, posterior_covariance(x, z, P_prior, sensor)


def _halved_steps(x, z, step, y, sensor, z_prior, Y_prior, cost):
    """Per target the largest ``α = 2⁻ᵏ`` (k < :data:`_HALVINGS`) whose cost is not above
    ``cost``, or 0, and the cost there (``cost`` for α = 0).

    The full step first; the targets it makes worse are tried at every halving in one
    vectorised evaluation (the cost is a sum over targets, so each target's value does not
    depend on the others): the same α as halving one at a time, at two evaluations at most.
    """
    trial_cost = _cost(x, z + step, y, sensor, z_prior, Y_prior)
    alpha = np.ones(len(z))
    worse = np.flatnonzero(trial_cost > cost)
    if not worse.size:
        return alpha, trial_cost
    k = len(worse)
    a = 0.5 ** np.arange(1, _HALVINGS)  # (H - 1,)
    # Rows h * k + j: target worse[j] at α = a[h].
    zt = (z[worse][None] + a[:, None, None] * step[worse][None]).reshape(-1, 2)
    tile = np.tile(worse, len(a))
    c = _cost(x, zt, y[:, tile], sensor, z_prior[tile], Y_prior[tile]).reshape(len(a), k)
    ok = ~(c > cost[worse])  # "not worse", as the sequential test (a NaN cost passes)
    first = ok.argmax(axis=0)
    found = ok[first, np.arange(k)]
    alpha[worse] = np.where(found, a[first], 0.0)
    trial_cost[worse] = np.where(found, c[first, np.arange(k)], cost[worse])
    return alpha, trial_cost


def neg_log_posterior(
    z: np.ndarray,
    z_prior: np.ndarray,
    P_prior: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    sensor: SensorModel,
) -> np.ndarray:
    """Negative log posterior density of each target at ``z`` (N,), up to a constant.

    ``½ (z - z⁻)ᵀ (P⁻)⁻¹ (z - z⁻) + ½ Σ_r (R_r⁻¹ ν_r² - log R_r⁻¹)``, with the noise
    :func:`~scp_dzone.maths.sensing.measurement.measurement_noise` and innovations
    :func:`innovation` at ``z``; an azimuth at the nadir, which carries no information, is left out.
    """
    z = as_points("z", z)
    return _cost(x, z, y, sensor, as_points("z_prior", z_prior), np.linalg.inv(P_prior))


def _cost(x, z, y, sensor, z_prior, Y_prior):
    r_d, r_az = measurement_noise(x, z, sensor)
    nu = innovation(x, z, y, sensor)
    e = z - z_prior
    seen = r_az > 0
    log_r_az = np.log(r_az, where=seen, out=np.zeros_like(r_az))
    bearing = np.where(seen, r_az * nu[..., 1] ** 2 - log_r_az, 0.0)
    ranged = r_d > 0
    log_r_d = np.log(r_d, where=ranged, out=np.zeros_like(r_d))
    meas = np.where(ranged, r_d * nu[..., 0] ** 2 - log_r_d, 0.0) + bearing
    return 0.5 * (np.einsum("na,nab,nb->n", e, Y_prior, e) + meas.sum(axis=0))


def nees(e: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Normalised estimation error squared ``eᵀ P⁻¹ e`` of errors ``e`` (..., 2) with
    covariances ``P`` (..., 2, 2): χ²₂-distributed (mean 2) for a consistent filter."""
    e, P = np.asarray(e, dtype=float), np.asarray(P, dtype=float)
    det = P[..., 0, 0] * P[..., 1, 1] - P[..., 0, 1] * P[..., 1, 0]
    quad = P[..., 1, 1] * e[..., 0] ** 2 - 2 * P[..., 0, 1] * e[..., 0] * e[..., 1]
    return (quad + P[..., 0, 0] * e[..., 1] ** 2) / det
