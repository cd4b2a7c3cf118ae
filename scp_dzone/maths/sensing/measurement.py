"""Range-bearing sensing: the one measurement
model, used to simulate measurements, in the filter (:mod:`scp_dzone.maths.ekf`) and in the
planner's predicted information.

Robot i at ``x_i``, target j at ``z_j`` (estimate ``z_hat_j``); ``p = x_i - z_j``, horizontal
offset ``ρ = ‖p‖``. The sensor rides at height ``m`` (``SensorModel.min_range``) above the
targets' plane, as the authors' trackers fly above the ground robots, and measures::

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
that follow the filter's own random walk (the measured filter consistency,
`docs/measured/filter-consistency.md`).

This module's default ``m = MIN_RANGE`` = 1e-3 is a numerical floor (the planar sensor up to a
relative ``m²/ρ²``, 4e-4 at ρ = 0.05); scenarios default to ``m = 0.3``
(``scp_dzone.scenario.SCENARIO_MIN_RANGE``).

The predicted information and the trace objective built on this model are
:mod:`scp_dzone.maths.sensing.trace`.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, fields

import numpy as np

from scp_dzone.errors import SettingsError

__all__ = [
    "MIN_RANGE",
    "NADIR_RANGE",
    "J",
    "SensorModel",
    "as_points",
    "measurement_jacobians",
    "measurement_noise",
    "noise_information",
    "offsets",
    "range_bearing",
    "wrap_angle",
]

#: Default sensor height m of :class:`SensorModel` (length units of the scenario): a numerical
#: floor, the planar sensor to a relative m²/ρ².
MIN_RANGE = 1e-3
#: Horizontal offset ρ below which the azimuth is taken as unmeasured (module docstring).
NADIR_RANGE = 1e-9

#: Rotation by -π/2 (paper: "J is the rotational matrix applied at -π/2"); J p = (p_y, -p_x).
J = np.array([[0.0, 1.0], [-1.0, 0.0]])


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


def offsets(x: np.ndarray, z_hat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Components ``(p_x, p_y)`` of ``p = x_i - z_hat_j``, each of shape (..., M, N)."""
    x, z_hat = as_points("x", x), as_points("z_hat", z_hat)
    # Per component: contiguous results, and no inner loop of length 2 (3× faster).
    return x[..., :, None, 0] - z_hat[:, 0], x[..., :, None, 1] - z_hat[:, 1]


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
    px, py = offsets(x, z_hat)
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
    :func:`~scp_dzone.maths.sensing.trace.measurement_information`.
    """
    px, py = offsets(x, z)
    rho2 = px * px + py * py
    d2 = rho2 + sensor.min_range**2
    r_d, r_theta = noise_information(np.sqrt(d2), sensor)
    ratio = np.where(rho2 > NADIR_RANGE**2, rho2, 0.0) / d2
    r_theta *= ratio * ratio
    return r_d, r_theta
