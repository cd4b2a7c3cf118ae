"""The numeric kernels of the danger constraints: one function per equation, no checks.

Every user calls these: :mod:`scp_dzone.problem.restriction` in the SCP loop (where argument checks
would cost more than the rows), :mod:`scp_dzone.maths.risk` behind its validated public functions,
the escape control, and the reference NLP (its CasADi expressions mirror them term by term).

* :func:`unit_or_e1`: the frozen direction a = v/‖v‖, e₁ where v = 0 (any unit a bounds);
* :func:`risk_quantile_unchecked`: Φ⁻¹(1 − ε);
* :func:`tangent_gamma`: γ = Φ⁻¹(1 − ε)·√(aᵀΣa) (eq. chance, type_I_determin);
* :func:`halfspace_margin`: aᵀd − offset − γ, d = μ − x (eqs. type_I_determin,
  type_II_determin with offset r or δ·c*);
* :func:`capped_distance` and :func:`comm_radius_unchecked`: c*_i = min(max_j ‖x_i − x_j‖,
  c_max) (eq. max_dist with the authors' cap);
* :func:`inv2`: the closed-form inverse of symmetric 2×2 matrices.
"""

from __future__ import annotations

import numpy as np
from scipy.special import ndtri

__all__ = [
    "DIRECTION_TOL",
    "capped_distance",
    "comm_radius_unchecked",
    "halfspace_margin",
    "inv2",
    "neighbour_radius",
    "quadratic_form",
    "risk_quantile_unchecked",
    "tangent_gamma",
    "unit_or_e1",
]

#: Below this norm a vector has no direction; :func:`unit_or_e1` returns e₁.
DIRECTION_TOL = 1e-12

_E1 = np.array([1.0, 0.0])


def unit_or_e1(v: np.ndarray) -> np.ndarray:
    """v/‖v‖ along the last axis, e₁ where ‖v‖ ≤ DIRECTION_TOL.

    On a zone's mean (v = μ − x = 0) the paper's direction is undefined; any fixed unit a
    gives a valid half-space bound, so e₁ is as good as any.
    """
    n = np.sqrt(v[..., 0:1] * v[..., 0:1] + v[..., 1:2] * v[..., 1:2])  # ‖v‖, keepdims
    return np.where(n > DIRECTION_TOL, v / np.maximum(n, DIRECTION_TOL), _E1)


def quadratic_form(a: np.ndarray, Sigma: np.ndarray) -> np.ndarray:
    """aᵀΣa along the last axes: a (..., 2), Σ (..., 2, 2) symmetric (written out: a
    broadcasting einsum costs more than the rows it serves in the SCP loop)."""
    a0, a1 = a[..., 0], a[..., 1]
    return (
        a0 * a0 * Sigma[..., 0, 0] + 2.0 * a0 * a1 * Sigma[..., 0, 1] + a1 * a1 * Sigma[..., 1, 1]
    )


def risk_quantile_unchecked(eps):
    """Φ⁻¹(1 − ε), computed as −Φ⁻¹(ε): full precision for tiny ε, where 1 − ε rounds."""
    return -ndtri(eps)


def tangent_gamma(a: np.ndarray, Sigma: np.ndarray, quantile) -> np.ndarray:
    """γ = Φ⁻¹(1 − ε)·√(aᵀΣa) for unit a (eq. chance), ``quantile`` = Φ⁻¹(1 − ε)."""
    return quantile * np.sqrt(quadratic_form(a, Sigma))


def halfspace_margin(a, d, offset, Sigma, quantile) -> np.ndarray:
    """aᵀd − offset − γ(a) with d = μ − x (eq. type_I_determin, type_II_determin).

    ≥ 0 means the tangent bound with this a is ≤ ε, hence the chance constraint holds.
    """
    return np.sum(a * d, axis=-1) - offset - tangent_gamma(a, Sigma, quantile)


def capped_distance(dist, c_max):
    """min(‖x_i − x_j‖, c_max): the authors' cap on each teammate distance (eq. max_dist)."""
    return np.minimum(dist, c_max)


def comm_radius_unchecked(X: np.ndarray, c_max) -> np.ndarray:
    """c*_i = min(max_{j≠i} ‖x_i − x_j‖, c_max) for X (..., M, 2); 0 for a lone robot.

    ‖x_i − x_i‖ = 0 is at most every other distance, so the max over all j is the max over
    j ≠ i, and capping the max equals the max of the capped distances.
    """
    dist = np.linalg.norm(X[..., :, None, :] - X[..., None, :, :], axis=-1)
    return capped_distance(dist.max(axis=-1, initial=0.0), c_max)


def inv2(A: np.ndarray) -> np.ndarray:
    """Inverses of symmetric 2×2 matrices (..., 2, 2), closed form (``np.linalg.inv`` is
    several times slower on stacks of 2×2 matrices)."""
    a, b, d = A[..., 0, 0], A[..., 0, 1], A[..., 1, 1]
    inv_det = 1.0 / (a * d - b * b)
    out = np.empty(A.shape)
    out[..., 0, 0], out[..., 1, 1] = d * inv_det, a * inv_det
    out[..., 0, 1] = out[..., 1, 0] = -b * inv_det
    return out


def neighbour_radius(x: np.ndarray, c_max: float) -> np.ndarray:
    """c_i: distance from robot i to its farthest teammate within ``c_max``, 0 if none.

    x (..., M, 2); returns (..., M). The paper's definition of a jammed robot (Sec.
    Simulations); compare the capped c*_i of :func:`scp_dzone.maths.risk.comm_radius`.
    """
    x = np.asarray(x, dtype=float)
    dist = np.linalg.norm(x[..., :, None, :] - x[..., None, :, :], axis=-1)
    return np.where(dist <= c_max, dist, 0.0).max(axis=-1)
