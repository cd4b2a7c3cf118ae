"""Curvature for the trace model: a PSD Hessian approximation and its factor.

The trace Tr(Y(x)⁻¹) is non-convex, so its Hessian is indefinite in places; only its PSD
part may enter a convex model. Central differences of the *analytic* gradient
(:func:`scp_dzone.sensing.posterior_trace_and_grad`) give the Hessian to about 1e-9 at
a cost of 4M gradient evaluations, done in one batched call.
"""

from __future__ import annotations

import numpy as np

from scp_dzone import sensing

__all__ = ["psd_factor", "trace_hessian"]


def trace_hessian(x: np.ndarray, state, sensor, h: float = 1e-5) -> np.ndarray:
    """Hessian (2M, 2M) of Tr(P_{t+1}(x)) w.r.t. the robot positions, C order (x1, y1, x2, …).

    Symmetrised; exact up to O(h²) truncation and O(ε/h) rounding.
    """
    M = x.shape[0]
    n = 2 * M
    E = np.eye(n).reshape(n, M, 2) * h
    X = np.concatenate([x[None] + E, x[None] - E])  # (2n, M, 2)
    G = sensing.posterior_trace_and_grad(X, state.z_hat, state.P_prior, sensor)[1]
    G = G.reshape(2 * n, n)
    H = (G[:n] - G[n:]) / (2 * h)
    return 0.5 * (H + H.T)


def psd_factor(H: np.ndarray) -> np.ndarray:
    """L with LᵀL = the PSD part of symmetric ``H`` (negative eigenvalues clipped to 0)."""
    lam, V = np.linalg.eigh(H)
    return np.sqrt(np.clip(lam, 0.0, None))[:, None] * V.T
