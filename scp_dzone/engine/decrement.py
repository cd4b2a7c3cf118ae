"""The Newton decrement of a convex model at Δu = 0: a convergence test without a solve.

Near a solution the SCP engine's last convex solve only confirms convergence: it returns a
predicted decrease below the tolerance and a step of nothing. The model's local quadratic
at Δu = 0 gives that number without the solve. Each block of the model reports its
gradient and Hessian at Δu = 0 (``block.local(lin)``: a pair of arrays, or None when it
cannot); with r the summed gradient and K the summed Hessian, the controls held on the box
by −r, and the robots held at u_i = 0 by the effort's kink (‖r_i‖ within the
subdifferential's radius, returned by the effort block as a third array), are fixed, and
on the others, F,

    δ = ½ r_Fᵀ K_FF⁻¹ r_F,

the decrease of the quadratic's unconstrained minimiser. Leaving out the trust region, the
box of the free controls and the danger rows only enlarges the set the quadratic is
minimised over, so δ over-states the model's predicted decrease up to the third-order
terms of the exact norms, which vanish as the steps do. An active row makes r its
multiplier times the row's normal, hence δ large: such a step is still confirmed by a
solve, as is every model with a block that reports None.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.linalg import lapack as _lapack

__all__ = ["newton_decrement"]

#: A control within this of ±u_max counts as on the box (interior-point solutions end
#: within about the solver tolerance of a bound).
BOX_TOL = 1e-6


def newton_decrement(blocks: tuple[Any, ...], lin: Any, u_max: float) -> float | None:
    """δ of the module docstring for the model made of ``blocks`` at ``lin``, or None.

    Parameters
    ----------
    blocks : tuple
        The model's blocks; each has ``local(lin) -> (g, H) | (g, H, ball) | None`` with g
        of the shape of the step (n_u, 2) (or 0.0), H (2n_u, 2n_u) in C order (or 0.0), and
        ball (n_u,) the radius of a kink's subdifferential at rows with u_i = 0 (else 0).
    lin : Linearization
        The linearisation the blocks have loaded.
    u_max : float
        The box ‖u‖∞ ≤ u_max.
    """
    u = np.asarray(lin.iterate, dtype=float).reshape(-1)
    n = u.size
    r, K, ball = np.zeros(n), np.zeros((n, n)), np.zeros(n // 2)
    for block in blocks:
        local = getattr(block, "local", None)
        part = None if local is None else local(lin)
        if part is None:
            return None
        g, H, *kink = part
        r += np.reshape(g, -1) if np.ndim(g) else 0.0
        if np.ndim(H):
            K += H
        if kink:
            ball += kink[0]
    held = ((u >= u_max - BOX_TOL) & (r <= 0)) | ((u <= -u_max + BOX_TOL) & (r >= 0))
    at_kink = ball > 0
    if at_kink.any():
        if np.any(np.linalg.norm(r.reshape(-1, 2)[at_kink], axis=1) > ball[at_kink]):
            return None  # the robot would leave u_i = 0: a non-smooth step, solve it
        held |= np.repeat(at_kink, 2)
    free = np.flatnonzero(~held)
    if not free.size:
        return 0.0
    rF = r[free]
    # LAPACK's Cholesky factor and solve straight (numpy's wrappers are 20 of the 25 µs
    # at 6 controls): δ = ½ rᵀ K⁻¹ r, and a K that is not positive definite (info > 0)
    # has no quadratic minimiser.
    c, info = _lapack.dpotrf(K[free[:, None], free], lower=1)
    if info:
        return None
    x, info = _lapack.dpotrs(c, rF, lower=1)
    with np.errstate(over="ignore", invalid="ignore"):
        delta = 0.5 * float(rF @ x)
    # A nearly singular K (a flat direction, e.g. an effort weight of 1e-300) overflows:
    # no usable quadratic minimiser either, so the step is confirmed by a solve.
    return delta if info == 0 and np.isfinite(delta) else None
