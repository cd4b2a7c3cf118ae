"""Exact probability that a 2-D Gaussian lies in a disk centred at the origin
(``docs/maths/disk.md``).

P(‖w‖ ≤ r), w ~ N(m, S): the radial integral along each polar direction u = (cos θ, sin θ)
is done in closed form, g(θ) = e^{−κ/2}/(2π√D α)·[e^{−z₀²/2} − e^{−z₁²/2} + √(2π) z₀ (Φ(z₁) −
Φ(−z₀))], and the periodic integral over θ by the trapezoid rule, which converges
geometrically for a smooth periodic integrand (Gauss–Legendre does not). Nodes start at
atan2(m₂, m₁); N ≈ 30√(λmax/λmin) + 10‖m‖/√λmin + 32, checked against 2N (the N grid is every
other node of the 2N grid, so the check is free). Gradients w.r.t. m and r come from the same
nodes (divergence theorem): ∇_m P = −r∮f(ru)u dθ, ∂P/∂r = r∮f(ru) dθ.

The absolute error is ≤ 1e-10 (the tests check it against ``scipy.stats.ncx2`` and nested
quadrature; accuracy and speed figures are in ``benchmarks/NOTES.md``). Generalised
chi-square packages do not reach 1e-10 reliably on this case, hence this module.
Arguments are checked by :mod:`scp_dzone.maths.checks`.
"""

from __future__ import annotations

import math
import warnings
from bisect import bisect_left
from functools import lru_cache

import numpy as np
from scipy.special import erfc

from scp_dzone.maths.checks import COND_MAX, covariance, positive, vec2

__all__ = ["disk_probability", "disk_probability_unchecked"]

_SQRT_PI = math.sqrt(math.pi)
_GRAD_SIGNS = np.array([1.0, 1.0, -1.0, -1.0, -1.0, -1.0])  # ∂P/∂r = +r∮f, ∇_m P = −r∮f u
_TOL = 1e-12  # |P_N − P_2N| accepted; the 2N sum is then far more accurate still
_FAR_T = -40.0  # Φ(−40) < 1e-348: the tangent bound already proves P == 0.0 in doubles
_CHUNK = 1 << 13  # rows × nodes per block: temporaries stay in cache and below malloc's mmap
# threshold (bigger ones page-fault on every allocation: benchmarks/NOTES.md)
# Half-grid sizes N are rounded up to a geometric ladder (ratio 2^⅛) so that a batch splits
# into few groups and the node tables are cached; more nodes than the formula asks only helps.
_LADDER = [2 * math.ceil(16 * 2 ** (j / 8)) for j in range(121)]  # 32 … ≈ 1.05e6
_N_MAX = _LADDER[-1]


# ---------------------------------------------------------------- exact disk probability
def _tables(n):
    # Cached up to 2^14 nodes (≈ 17 MB for the whole ladder); beyond, building them is cheap
    # next to the evaluation and caching would hold ~90 bytes per node.
    return _cached_tables(n) if n <= 1 << 14 else _make_tables(n)


def _make_tables(n):
    """Node tables for φ_k = 2πk/n, φ = θ − atan2(m2, m1): the nodes start at the mean's angle.

    T = [cos φ, sin φ, sin²φ]: every per-node quantity is linear in these, so one matrix product
    gives them for a whole block. W holds summation weights: all nodes, every other node (the
    N-grid inside the 2N-grid), and the same against cos φ and sin φ for the gradient.
    """
    phi = (2.0 * math.pi / n) * np.arange(n)
    c, s = np.cos(phi), np.sin(phi)
    even = (np.arange(n) % 2 == 0).astype(float)
    W = np.stack([np.ones(n), even, c, c * even, s, s * even], axis=1)
    return np.stack([c, s, s * s]), np.ascontiguousarray(W[:, :2]), W


_cached_tables = lru_cache(maxsize=None)(_make_tables)


def _frame(m1, m2, S11, S12, S22, r):
    """Per-case constants of g(θ) in the frame rotated so that m = (‖m‖, 0).

    Written with operators only, so it serves Python floats (scalar path) and arrays alike.
    Σ enters through its eigen-decomposition: uᵀadj(Σ)u = λ2 + (λ1 − λ2)·sin²(φ − β) is a sum
    of non-negative terms, whereas the entry-wise quadratic form loses digits ∝ λ1/λ2.
    """
    mn = (m1 * m1 + m2 * m2) ** 0.5
    zero = mn == 0
    ct, st = m1 / (mn + zero) + zero, m2 / (mn + zero)  # m̂, e1 when m = 0
    h = ((0.5 * (S11 - S22)) ** 2 + S12 * S12) ** 0.5
    l1 = 0.5 * (S11 + S22) + h
    D = S11 * S22 - S12 * S12
    l2 = D / l1  # λmin without the cancellation of (S11 + S22)/2 − h
    # Major axis: (λ1 − S22, S12) and (S12, λ1 − S11) are parallel; their signed sum is never
    # shorter than either, so it stays accurate whichever diagonal entry is larger.
    sg = 2 * (S12 >= 0) - 1
    v1, v2 = l1 - S22 + sg * S12, S12 + sg * (l1 - S11)
    nv = (v1 * v1 + v2 * v2) ** 0.5
    v1, v2 = v1 / (nv + (nv == 0)) + (nv == 0), v2 / (nv + (nv == 0))
    cb, sb = v1 * ct + v2 * st, ct * v2 - st * v1  # β: major axis angle relative to m̂
    s11 = l1 * cb * cb + l2 * sb * sb  # Σ in the rotated frame, term by term non-negative
    s22 = l1 * sb * sb + l2 * cb * cb
    s12 = (l1 - l2) * cb * sb
    N = 30 * (l1 / l2) ** 0.5 + 10 * mn / l2**0.5 + 32
    # Rows of K against T: sin(φ − β);  y0·√A = uᵀadj(Σ)m/√(2D) (y0 = z0/√2);  −½κ·A.
    k = 1.0 / (2.0 * D) ** 0.5
    K = np.zeros((3, *getattr(mn, "shape", ()), 3))
    K[0, ..., 0], K[0, ..., 1], K[1, ..., 0], K[1, ..., 1] = -sb, cb, k * mn * s22, -k * mn * s12
    K[2, ..., 2] = -0.5 * mn * mn
    e0 = np.exp(-0.5 * mn * mn * s22 / D)  # e^{-κ/2}·e^{-z0²/2} = e^{-mᵀQm/2}, θ-free
    live = (r - mn) / s11**0.5 >= _FAR_T  # else P is exactly 0.0 in double precision
    return ct, st, K, (l2, l1 - l2), k * r, e0, D**0.5, N, live


def _grid(n, K, lam, kr, e0, sqrtD, r, grad):
    """Trapezoid sums of g(θ) (``docs/maths/disk.md``) on n nodes and on every other node.

    Works in y = z/√2 so that erfc and exp need no extra scaling. Returns (fine, coarse), each
    (B, k) with columns P[, ∂P/∂r, ∇_m P in the rotated frame].
    """
    T, W2, W6 = _tables(n)
    q, num, kq = (K.reshape(-1, 3) @ T).reshape(3, -1, n)
    A = lam[0] + lam[1] * (q * q)  # uᵀadj(Σ)u = D·α, α = uᵀΣ⁻¹u
    sA = np.sqrt(A)
    y0 = num / sA
    rho = kr * sA  # r√α/√2 = y1 + y0
    my1 = y0 - rho  # −y1
    t = kq / A  # −κ/2, κ = (m1 sinθ − m2 cosθ)²/(Dα): exact form, no mᵀQm − z0² cancelling
    ek = np.exp(t)
    e1 = np.exp(t - my1 * my1)  # e^{-(κ+z1²)/2} = 2π√D·f(r u)
    # Φ(z1) − Φ(−z0) = Φ(z0) − Φ(−z1) = ½[erfc(nh) − erfc(nh + ρ)]: when z0 < 0 take the second
    # form, whose arguments stay in the tail; the first would subtract two numbers ≈ 1.
    nh = np.where(y0 >= 0, my1, -y0)
    d2 = erfc(nh) - erfc(nh + rho)
    g = (e0 - e1 + _SQRT_PI * (y0 * ek * d2)) / A
    # ∫ g dθ ≈ (2π/n)Σg, and g carries the factor 1/(2π√D α) = √D/(2π A)
    col = isinstance(sqrtD, np.ndarray)  # batch block: per-row factors as columns
    F = (g @ W2) * (sqrtD[:, None] if col else sqrtD) / n
    if grad:  # divergence theorem on the same nodes: ∇_m P = −r∮f u dθ, ∂P/∂r = r∮f dθ
        v = (r / (n * sqrtD))[:, None] if col else r / (n * sqrtD)
        F = np.concatenate([F, (e1 @ W6) * (v * _GRAD_SIGNS)], axis=1)
    return F[:, 0::2], 2 * F[:, 1::2]


def _error(fine, coarse):
    """Fine-vs-coarse disagreement per case, scaled so that <= 1 means converged."""
    d = np.abs(fine - coarse)
    err = d[:, 0] / _TOL
    if fine.shape[1] > 1:  # |∇_m P| <= ∂P/∂r, so ∂P/∂r sets the gradient's scale
        scale = 1e-10 * np.maximum(1.0, np.abs(fine[:, 1]))
        err = np.maximum(err, d[:, 1:].max(axis=1) / scale)
    return err


def _warn(count, n, err):
    msg = f"disk_probability: N vs 2N sums still differ by {err * _TOL:.1e} > {_TOL:.0e}"
    warnings.warn(f"{msg} for {count} case(s) at the cap of {n} nodes", RuntimeWarning, 4)


def _scalar(m1, m2, S11, S12, S22, r, grad):
    """Lean path for one case: set-up in Python floats, only the node arrays in numpy."""
    ct, st, K, lam, kr, e0, sqrtD, N, live = _frame(m1, m2, S11, S12, S22, r)
    if not live:
        return (0.0, np.zeros(2), 0.0) if grad else 0.0
    n = 2 * _LADDER[min(bisect_left(_LADDER, N), len(_LADDER) - 1)]
    while True:
        fine, coarse = _grid(n, K, lam, kr, e0, sqrtD, r, grad)
        (f, *fg), (c, *cg) = fine.tolist()[0], coarse.tolist()[0]  # floats: cheaper here
        err = abs(f - c) / _TOL
        if grad:  # same rule as _error
            err = max(err, max(map(abs, np.subtract(fg, cg))) / (1e-10 * max(1.0, abs(fg[0]))))
        if err <= 1 or n >= 2 * _N_MAX:
            break
        n *= 2
    if err > 1:
        _warn(1, n, err)
    P = min(max(f, 0.0), 1.0)
    if not grad:
        return P
    dr, gx, gy = fg
    return P, np.array([ct * gx - st * gy, st * gx + ct * gy]), dr


def _batch(m1, m2, S11, S12, S22, r, grad):
    """Flat batch (B,): group the cases by node count, evaluate groups in cache-sized blocks."""
    ct, st, K, lam, kr, e0, sqrtD, N, live = _frame(m1, m2, S11, S12, S22, r)
    n_of = 2 * np.asarray(_LADDER)[np.minimum(np.searchsorted(_LADDER, N), len(_LADDER) - 1)]
    res = np.zeros((len(r), 4 if grad else 1))
    todo = [(n, np.flatnonzero(live & (n_of == n))) for n in np.unique(n_of[live])]
    while todo:
        n, rows = todo.pop()
        failed, worst = [], 0.0
        for k in range(0, len(rows), max(1, _CHUNK // n)):
            i = rows[k : k + max(1, _CHUNK // n)]
            col = [a[i, None] for a in (*lam, kr, e0)]
            res[i], coarse = _grid(n, K[:, i], col[:2], *col[2:], sqrtD[i], r[i], grad)
            err = _error(res[i], coarse)
            failed.append(i[err > 1])
            worst = max(worst, float(err.max()))
        failed = np.concatenate(failed)
        if failed.size and n < 2 * _N_MAX:  # the old fine grid is the new coarse one
            todo.append((2 * n, failed))
        elif failed.size:
            _warn(failed.size, n, worst)
    P = np.clip(res[:, 0], 0.0, 1.0)  # rounding can leave ±1e-17 outside
    if not grad:
        return P
    gx, gy = res[:, 2], res[:, 3]  # ∇_m P rotated back to the input frame
    return P, np.stack([ct * gx - st * gy, st * gx + ct * gy], axis=-1), res[:, 1]


def disk_probability_unchecked(mean, cov, radius, grad=False):
    """:func:`disk_probability` without validation, for hot paths that validated once.

    ``cov`` may also be the tuple (S11, S12, S22) returned by the validator.
    """
    if not isinstance(cov, tuple):
        cov = (cov[..., 0, 0], cov[..., 0, 1], cov[..., 1, 1])
    m, r = np.asarray(mean, dtype=float), np.asarray(radius, dtype=float)
    if m.ndim == 1 and r.ndim == 0 and np.ndim(cov[0]) == 0:
        return _scalar(*m.tolist(), *(float(c) for c in cov), float(r), grad)
    shape = np.broadcast_shapes(m.shape[:-1], np.shape(cov[0]), r.shape)
    m = np.broadcast_to(m, (*shape, 2)).reshape(-1, 2)
    out = _batch(m[:, 0], m[:, 1], *(np.broadcast_to(a, shape).ravel() for a in (*cov, r)), grad)
    if not grad:
        return out.reshape(shape)
    return out[0].reshape(shape), out[1].reshape((*shape, 2)), out[2].reshape(shape)


def _scalar_args(mean, cov, radius):
    """Floats (m1, m2, S11, S12, S22, r) of a valid unbatched call, else None.

    A cheap pure-Python screen; whatever it declines goes through the array validators, the
    single source of the error messages.
    """
    # isinstance/shape instead of np.ndim/np.shape: those dispatch and cost microseconds here
    m = mean if isinstance(mean, np.ndarray) else np.asarray(mean)
    S = cov if isinstance(cov, np.ndarray) else np.asarray(cov)
    scalar_r = isinstance(radius, (int, float, np.number)) or getattr(radius, "shape", 1) == ()
    if m.shape != (2,) or S.shape != (2, 2) or not scalar_r:
        return None
    (m1, m2), ((a, b), (c, d)) = m.tolist(), S.tolist()
    v = m1, m2, a, b, c, d, r = [float(x) for x in (m1, m2, a, b, c, d, radius)]
    det, lmax = a * d - b * c, 0.5 * (a + d) + math.hypot(0.5 * (a - d), b)
    ok = all(map(math.isfinite, v)) and r > 0 and a > 0 and det > 0
    if ok and abs(b - c) <= 1e-10 * (a + d) and lmax * lmax <= COND_MAX * det:
        return m1, m2, a, 0.5 * (b + c), d, r
    return None


def disk_probability(mean, cov, radius, *, grad=False):
    """Exact probability P(‖w‖ ≤ r) of w ~ N(mean, cov) in 2-D (``docs/maths/disk.md``).

    ``P = ∫₀^{2π} g(θ) dθ`` with the radial integral g in closed form, by the periodic
    trapezoid rule started at atan2(m2, m1) with 2N nodes, N ≈ 30√(λmax/λmin) + 10‖m‖/√λmin
    + 32; the N-node sum (every other node) must agree to 1e-12, else N doubles. Absolute error
    ≤ 1e-10; a disk more than 40 tangent-standard-deviations away returns exactly 0.0.

    Parameters
    ----------
    mean : array_like, shape (..., 2)
        Mean m of w (for a zone: μ − x, eq. integral_prob_typeI).
    cov : array_like, shape (..., 2, 2)
        Symmetric positive definite covariance Σ (condition number ≤ 1e8).
    radius : float or array_like, shape (...)
        Disk radius r > 0.
    grad : bool, default False
        Also return ∇_m P = −r∮f(ru)u dθ and ∂P/∂r = r∮f(ru) dθ (f the Gaussian density,
        divergence theorem) from the same nodes.

    Returns
    -------
    P : float or ndarray, shape (...)
        Python float when every input is unbatched.
    dP_dmean, dP_dradius : ndarray, shapes (..., 2) and (...)
        Only with ``grad=True`` (dP_dradius a float when unbatched).
    """
    fast = _scalar_args(mean, cov, radius)
    if fast is not None:
        return _scalar(*fast, grad)
    m, r = vec2("mean", mean), positive("radius", radius)
    return disk_probability_unchecked(m, covariance("cov", cov), r, grad)


# ---------------------------------------------------------------- tangent bound and margins
