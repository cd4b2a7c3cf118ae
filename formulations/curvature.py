"""Curvature for the trace model: a PSD Hessian approximation and its factor.

The trace Tr(Y(x)⁻¹) is non-convex, so its Hessian is indefinite in places; only its PSD
part may enter a convex model. Central differences of the *analytic* gradient give the
Hessian to about 1e-9 at a cost of 2n gradient evaluations (n coordinates), done in one
batched call that also evaluates the gradient itself.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from scipy.linalg import lapack as _lapack

__all__ = ["gradient_and_hessian", "psd_factor", "psd_factor_2x2", "split_psd_factor"]


def gradient_and_hessian(
    grad: Callable[[np.ndarray], np.ndarray],
    x: np.ndarray,
    h: float = 1e-5,
    *,
    central: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """The gradient at ``x`` and the Hessian (n, n), n = x.size, by differences of an
    analytic gradient, in one batched call.

    ``grad`` maps a batch ``(B, *x.shape)`` to the gradients ``(B, *x.shape)``; coordinates in C
    order. The Hessian is symmetrised. Central differences (2n + 1 gradients) are exact up
    to O(h²) truncation and O(ε/h) rounding; forward ones (``central=False``, n + 1
    gradients) up to O(h).
    """
    n = x.size
    E = np.eye(n).reshape(n, *x.shape) * h
    if central:
        G = grad(np.concatenate([x[None], x[None] + E, x[None] - E]))
        Gf = G.reshape(2 * n + 1, n)
        Hm = (Gf[1 : n + 1] - Gf[n + 1 :]) / (2 * h)
    else:
        G = grad(np.concatenate([x[None], x[None] + E]))
        Gf = G.reshape(n + 1, n)
        Hm = (Gf[1:] - Gf[0]) / h
    return G[0], 0.5 * (Hm + Hm.T)


def psd_factor(H: np.ndarray) -> np.ndarray:
    """L with LᵀL = the PSD part of symmetric ``H`` (negative eigenvalues clipped to 0).

    Up to 2×2 (one robot's controls) in closed form (:func:`psd_factor_2x2`, a seventh of
    an ``eigh`` call), else by LAPACK's symmetric eigensolver (``benchmarks/NOTES.md``).
    """
    n = H.shape[0]
    if n == 2:
        return psd_factor_2x2(H)
    if n == 1:
        return np.sqrt(np.maximum(H, 0.0))
    # LAPACK's syevd, as numpy.linalg.eigh calls it, without that wrapper's checks (a
    # third of the call at 6x6); numpy's call reports a failure.
    lam, V, info = _lapack.dsyevd(H, compute_v=1, lower=1)
    if info:
        lam, V = np.linalg.eigh(H)
    return np.sqrt(np.clip(lam, 0.0, None))[:, None] * V.T


def psd_factor_2x2(H: np.ndarray) -> np.ndarray:
    """:func:`psd_factor` of a symmetric 2×2 ``H = [[a, b], [b, c]]`` in closed form.

    Eigenvalues m ± r with m = (a + c)/2, r = √(((a − c)/2)² + b²); the eigenvector of
    m + r is (cos θ, sin θ), θ = ½·atan2(2b, a − c), the other its normal. Rows ordered as
    ``eigh``'s (ascending eigenvalues).
    """
    a, b, c = float(H[0, 0]), 0.5 * float(H[0, 1] + H[1, 0]), float(H[1, 1])
    m, h = 0.5 * (a + c), 0.5 * (a - c)
    r = math.hypot(h, b)
    theta = 0.5 * math.atan2(b, h)
    cos, sin = math.cos(theta), math.sin(theta)
    lo, hi = math.sqrt(max(m - r, 0.0)), math.sqrt(max(m + r, 0.0))
    return np.array([[-sin * lo, cos * lo], [cos * hi, sin * hi]])


def split_psd_factor(H: np.ndarray, free: np.ndarray) -> np.ndarray:
    """L (n, n) with LᵀL = the PSD part of H on the ``free`` coordinates plus the PSD part of
    H on the others, without cross terms (a block-diagonal PSD matrix).

    Where some coordinates stay on their bounds, what decides the step of the others is the
    reduced Hessian H_FF, which can be positive definite where H is not; the PSD part of the
    whole H restricted to them over-states their curvature (its clipped negative directions
    mix in), and SCP then converges only linearly along the free coordinates.
    """
    free = np.asarray(free, dtype=bool).ravel()
    if free.all() or not free.any():
        return psd_factor(H)
    # The PSD part of a block-diagonal matrix is that of each block: one eigh of H with
    # its cross terms zeroed costs less than indexing out and factoring two blocks.
    return psd_factor(np.where(free[:, None] == free[None, :], H, 0.0))
