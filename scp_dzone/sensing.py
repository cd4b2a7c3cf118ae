"""Range-bearing sensing and the tracking objective Tr(P_{t+1}) (DESIGN §1): one measurement
model, used to simulate measurements, in the filter (:mod:`scp_dzone.ekf`) and in the
planner's predicted information.

Robot i at ``x_i``, target j at ``z_j`` (estimate ``z_hat_j``); ``p = x_i - z_j``, horizontal
offset ``ρ = ‖p‖``. The sensor rides at height ``m`` (``SensorModel.min_range``) above the
targets' plane, as the authors' trackers fly above the ground robots, and measures

    range    d = sqrt(ρ² + m²)                (the 3-D range),
    bearing  θ = atan2(Δy, Δx),  Δ = z - x    (the azimuth, world frame: the robot
                                              orientation φ_i of the paper is taken as 0),

with independent Gaussian errors (:func:`range_bearing`, :func:`measurement_noise`). The
range error has variance ``1/R_d⁻¹``, ``R_d⁻¹ = a_d exp(-λ_d d)``; the azimuth error has
variance ``(d/ρ)⁴/R_θ⁻¹``, ``R_θ⁻¹ = a_θ exp(-λ_θ d)``: the paper's bearing noise away from the
sensor's nadir, growing without bound below it, where an azimuth is undefined. The exact
Jacobian w.r.t. the target is ``H_ij = [h_dᵀ; h_θᵀ]``, ``h_d = -p/d``, ``h_θ = J p/ρ²``,
``J = [[0, 1], [-1, 0]]`` (rotation by -π/2), so a pair's information is

    H_ijᵀ R_ij⁻¹ H_ij = R_d⁻¹ ppᵀ/d² + R_θ⁻¹ qqᵀ/d⁴,   q = J p,

the paper's range-bearing information with the planar distance replaced by the 3-D range, and
for ``m → 0`` the paper's model itself. Per target (the team covariance is block diagonal) the
information-form update (eq. cov_inv_update) gives

    Y_j(x) = (P⁻_j)⁻¹ + Σ_i H_ijᵀ R_ij⁻¹ H_ij,   Tr(P_{t+1}) = Σ_j Tr(Y_j(x)⁻¹),

the first term of eq. opt_approx_objective, with ``H`` at the estimate.

Altitude and nadir
------------------
The height keeps the information finite and C∞ in ``p``, so analytic gradients match finite
differences everywhere and nothing is NaN or inf: the range and bearing information
``R_d⁻¹ ρ²/d²`` and ``R_θ⁻¹ ρ²/d⁴`` vanish at the nadir ``ρ = 0`` (a robot above the estimate
adds nothing; Tr(P_{t+1}) is the prior trace there), and the lone-robot trace increases with
distance only for ``ρ ≳ (2m²/λ_d)^{1/3}``. Within :data:`NADIR_RANGE` of the nadir ``h_θ`` is
set to 0 and a simulated azimuth is uniform, the limit of its wrapped distribution.

The azimuth variance is a modelling choice. The geometric one for an angular error across the
line of sight, ``(d/ρ)²/R_θ⁻¹``, gives bearing information ``R_θ⁻¹/d²`` across ``p``, which
does not vanish at the nadir: the information is then not differentiable there, and its
strongly state-dependent azimuth noise left the iterated filter overconfident even on targets
that follow the filter's own random walk (README, "Filter consistency").

This module's default ``m = MIN_RANGE`` = 1e-3 is a numerical floor (the planar sensor up to a
relative ``m²/ρ²``, 4e-4 at ρ = 0.05); scenarios default to ``m = 0.3``
(``scp_dzone.scenario.SCENARIO_MIN_RANGE``).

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
    "NADIR_RANGE",
    "SensorModel",
    "as_points",
    "information_gradient",
    "information_matrices",
    "measurement_information",
    "measurement_jacobians",
    "measurement_noise",
    "noise_information",
    "posterior_covariance",
    "posterior_trace",
    "posterior_trace_and_grad",
    "predict_covariance",
    "range_bearing",
    "weighted_information_gradient",
    "wrap_angle",
]

#: Default sensor height m of :class:`SensorModel` (length units of the scenario): a numerical
#: floor, the planar sensor to a relative m²/ρ².
MIN_RANGE = 1e-3
#: Horizontal offset ρ below which the azimuth is taken as unmeasured (module docstring).
NADIR_RANGE = 1e-9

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
        ``m``, the sensor's height above the targets' plane (module docstring), > 0: the
        measured range is ``sqrt(ρ² + m²)``.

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


def as_points(name: str, a: object) -> np.ndarray:
    """``a`` as a float array of points, shape (..., count, 2).

    Raises
    ------
    SettingsError
        Naming ``name`` if the shape is not (..., count, 2).
    """
    a = np.asarray(a, dtype=float)
    if a.ndim < 2 or a.shape[-1] != 2:
        raise SettingsError(name, a.shape, "must have shape (..., count, 2)")
    return a


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Wrap angles to (-π, π]; angles already in it are returned unchanged (bit for bit)."""
    a = np.asarray(a, dtype=float)
    inside = (a > -np.pi) & (a <= np.pi)
    return np.where(inside, a, np.pi - np.mod(np.pi - a, 2.0 * np.pi))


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


def _offsets(x: np.ndarray, z_hat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Components ``(p_x, p_y)`` of ``p = x_i - z_hat_j``, each of shape (..., M, N)."""
    x, z_hat = as_points("x", x), as_points("z_hat", z_hat)
    # Per component: contiguous results, and no inner loop of length 2 (3× faster).
    return x[..., :, None, 0] - z_hat[:, 0], x[..., :, None, 1] - z_hat[:, 1]


def _pair_offsets(x: np.ndarray, z_hat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(p_x, p_y)`` pair-major: shape (M, N, ...), the batch axes of ``x`` last, C order.

    Sums over robots and targets then run over outer axes, with the batch as the long inner
    loop (the (..., M, N) layout sums over short inner loops: ~10× slower on large batches),
    and per-target weights (N, ...) broadcast over robots without a short inner loop. The
    entries are those of :func:`_offsets`, so the sums over robots agree exactly.
    """
    x, z_hat = as_points("x", x), as_points("z_hat", z_hat)
    if x.ndim == 2:  # one team: (M, N) either way
        return _offsets(x, z_hat)
    xm = _moved(x, -2, 0)[:, None]  # (M, 1, ..., 2)
    zt = z_hat.reshape(z_hat.shape[0], *(1,) * (x.ndim - 2), 2)  # (N, 1 …, 2)
    return (
        np.subtract(xm[..., 0], zt[..., 0], order="C"),
        np.subtract(xm[..., 1], zt[..., 1], order="C"),
    )


def noise_information(d: np.ndarray, sensor: SensorModel) -> tuple[np.ndarray, np.ndarray]:
    """Inverse noise variances ``(R_d⁻¹, R_θ⁻¹) = (a_d e^{-λ_d d}, a_θ e^{-λ_θ d})`` at range d.

    ``R_θ⁻¹`` is the bearing sensor's angular information; the azimuth's is
    :func:`measurement_noise`. ``d`` (any shape) is the 3-D range.
    """
    d = np.asarray(d, dtype=float)
    decay = np.empty(d.shape)  # in place below (see the note after this function)
    np.exp(np.multiply(d, -sensor.range_decay, out=decay), out=decay)
    r_d = sensor.range_peak * decay
    if sensor.bearing_decay != sensor.range_decay:  # else one exp serves both (the default)
        np.exp(np.multiply(d, -sensor.bearing_decay, out=decay), out=decay)
    decay *= sensor.bearing_peak
    return r_d, decay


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


def _check_height(min_range: float) -> None:
    if not (min_range >= 0 and math.isfinite(min_range)):
        raise SettingsError("min_range", min_range, "must be finite and >= 0")


def range_bearing(x: np.ndarray, z: np.ndarray, min_range: float = MIN_RANGE) -> np.ndarray:
    """The measurement function: 3-D range and azimuth of every target from every robot.

    Parameters
    ----------
    x, z : ndarray, shapes (M, 2), (N, 2)
        Robots and targets.
    min_range : float
        Sensor height ``m`` ≥ 0 (module docstring); 0 gives the planar range.

    Returns
    -------
    ndarray, shape (M, N, 2)
        ``[d_ij, θ_ij]``, ``d = sqrt(ρ² + m²)``, ``θ = atan2(Δy, Δx)`` in (-π, π],
        ``Δ = z_j - x_i``.
    """
    _check_height(min_range)
    delta = as_points("z", z)[None, :, :] - as_points("x", x)[:, None, :]
    dx, dy = delta[..., 0], delta[..., 1]
    d = np.sqrt(dx * dx + dy * dy + min_range**2)
    return np.stack([d, np.arctan2(dy, dx)], axis=-1)


def measurement_jacobians(
    x: np.ndarray, z_hat: np.ndarray, min_range: float = MIN_RANGE
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows of ``H_ij``: the exact gradients of :func:`range_bearing` w.r.t. the target.

    Parameters
    ----------
    x, z_hat : ndarray, shapes (M, 2), (N, 2)
        Robots and the linearisation point.
    min_range : float
        Sensor height ``m`` ≥ 0.

    Returns
    -------
    h_d, h_theta : ndarray, shape (M, N, 2)
        ``-p/d`` and ``J p/ρ²`` (0 within :data:`NADIR_RANGE` of the nadir).
    d : ndarray, shape (M, N)
        The 3-D range ``sqrt(ρ² + m²)``.
    """
    _check_height(min_range)
    px, py = _offsets(x, z_hat)
    rho2 = px * px + py * py
    d = np.sqrt(rho2 + min_range**2)
    inv_rho2 = np.divide(1.0, rho2, out=np.zeros_like(rho2), where=rho2 > NADIR_RANGE**2)
    h_theta = np.stack([py * inv_rho2, -px * inv_rho2], axis=-1)
    return np.stack([-px / d, -py / d], axis=-1), h_theta, d


def measurement_noise(
    x: np.ndarray, z: np.ndarray, sensor: SensorModel
) -> tuple[np.ndarray, np.ndarray]:
    """Inverse variances of the range and azimuth errors of every pair, each (M, N).

    ``R_d⁻¹ = a_d e^{-λ_d d}`` and ``R_az⁻¹ = a_θ e^{-λ_θ d} (ρ/d)⁴`` (module docstring; 0
    within :data:`NADIR_RANGE` of the nadir), at the 3-D range ``d`` of the pair.
    ``Σ_i H_ijᵀ diag(R_d⁻¹, R_az⁻¹) H_ij`` with the rows of :func:`measurement_jacobians` is
    :func:`measurement_information`.
    """
    px, py = _offsets(x, z)
    rho2 = px * px + py * py
    d2 = rho2 + sensor.min_range**2
    r_d, r_theta = noise_information(np.sqrt(d2), sensor)
    ratio = np.where(rho2 > NADIR_RANGE**2, rho2, 0.0) / d2
    r_theta *= ratio * ratio
    return r_d, r_theta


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
