"""Risk of the danger zones: exact disk probability, tangent half-space bounds, paper margins.

A robot at x is inside a zone of radius r around an uncertain source x_S ~ N(μ, Σ) when ‖w‖ ≤ r with
w = x_S − x ~ N(μ − x, Σ) (eq. integral_prob_typeI, comm_prob_integrate).
:func:`~scp_dzone.maths.disk.disk_probability` (from :mod:`scp_dzone.maths.disk`) evaluates that
probability exactly (``docs/maths/disk.md``). The paper's deterministic reformulations (eq.
type_I_determin, type_II_determin) are :func:`sensing_margin` and :func:`comm_margin`;
:func:`halfspace_probability` is the tangent bound they rest on (eq. prob_ub_typeI). Monte Carlo is
kept as the paper's estimator. The exact probabilities also take a true source that is not
Gaussian but has the moments μ, Σ (:mod:`scp_dzone.maths.sources`).
"""

from __future__ import annotations

import numpy as np
from scipy.special import ndtr

from scp_dzone.errors import SettingsError
from scp_dzone.maths import kernels
from scp_dzone.maths.checks import covariance, nonzero_unit, positive, show, vec2
from scp_dzone.maths.disk import disk_probability, disk_probability_unchecked
from scp_dzone.maths.sources import moments_agree

__all__ = [
    "comm_margin",
    "comm_radius",
    "disk_probability",
    "gamma",
    "halfspace_probability",
    "jamming_probability",
    "monte_carlo_disk_probability",
    "monte_carlo_standard_error",
    "risk_quantile",
    "sensing_margin",
    "sensing_probability",
]


def _direction(direction, d):
    """Unit a: the given direction (checked), else the paper's d/‖d‖, e₁ where d = 0."""
    if direction is not None:
        return nonzero_unit("direction", vec2("direction", direction))
    return kernels.unit_or_e1(d)


def _sigma(name, value):
    """A checked covariance batch as an array (..., 2, 2)."""
    S11, S12, S22 = covariance(name, value)
    return np.stack([np.stack([S11, S12], -1), np.stack([S12, S22], -1)], -2)


def _out(v):
    return float(v) if np.ndim(v) == 0 else v


def halfspace_probability(mean, cov, radius, direction=None):
    """Tangent half-space bound Φ((r − aᵀm)/√(aᵀΣa)) ≥ P(‖w‖ ≤ r) (eq. prob_ub_typeI).

    Valid for every unit a, since {‖w‖ ≤ r} ⊂ {aᵀw ≤ r}. Default a = m/‖m‖ (the paper's
    tangent); where m = 0 the default is a = e1, giving Φ(r/√Σ11), an equally valid bound.

    Parameters
    ----------
    mean, cov, radius : array_like
        As in :func:`~scp_dzone.maths.disk.disk_probability`.
    direction : array_like, shape (..., 2), optional
        Any non-zero vector a; normalised internally.

    Returns
    -------
    float or ndarray, shape (...)
    """
    m, S, r = vec2("mean", mean), _sigma("cov", cov), positive("radius", radius)
    a = _direction(direction, m)
    return _out(ndtr((r - np.sum(a * m, axis=-1)) / np.sqrt(kernels.quadratic_form(a, S))))


def risk_quantile(eps):
    """Φ⁻¹(1 − ε) = √2·erfinv(1 − 2ε), by ``scipy.special.ndtri``; negative for ε > ½.

    Parameters
    ----------
    eps : float or array_like
        Risk level in the open interval (0, 1) (the reformulation holds on all of it:
        ``docs/maths/halfspace.md``).

    Returns
    -------
    float or ndarray
    """
    e = np.asarray(eps, dtype=float)
    if not np.all((e > 0) & (e < 1)):  # NaN fails both comparisons
        raise SettingsError("eps", show(e), "must lie in the open interval (0, 1)")
    return _out(kernels.risk_quantile_unchecked(e))


def gamma(direction, Sigma, eps):
    """γ = Φ⁻¹(1 − ε)·√(aᵀΣa), a = direction/‖direction‖ (eq. chance, type_I_determin).

    Parameters
    ----------
    direction : array_like, shape (..., 2)
    Sigma : array_like, shape (..., 2, 2)
    eps : float or array_like, shape (...)

    Returns
    -------
    float or ndarray, shape (...)
    """
    a = nonzero_unit("direction", vec2("direction", direction))
    return _out(kernels.tangent_gamma(a, _sigma("Sigma", Sigma), risk_quantile(eps)))


def _margin(x, mu, Sigma, offset, eps, direction):
    d = vec2("mu", mu) - vec2("x", x)
    a, S = _direction(direction, d), _sigma("Sigma", Sigma)
    return _out(kernels.halfspace_margin(a, d, offset, S, risk_quantile(eps)))


def sensing_margin(x, mu, Sigma, radius, eps, direction=None):
    """g_S(x) = aᵀ(μ − x) − r − γ, the left side of eq. type_I_determin.

    g_S(x) ≥ 0 ⇔ the tangent bound with this a is ≤ ε ⇒ P(x ∈ S) ≤ ε, for ANY fixed unit a;
    with a frozen the margin is affine in x, which is what SCP linearises with.

    Parameters
    ----------
    x : array_like, shape (..., 2)
        Robot position(s); μ (..., 2), Σ (..., 2, 2) of the source broadcast against it.
    mu, Sigma, radius, eps : array_like
        Source N(μ, Σ), zone radius r > 0, risk ε₁ ∈ (0, 1).
    direction : array_like, shape (..., 2), optional
        Frozen a; default (μ − x)/‖μ − x‖, e1 where x = μ.

    Returns
    -------
    float or ndarray, shape (...)
    """
    return _margin(x, mu, Sigma, positive("radius", radius), eps, direction)


def comm_margin(x, c_star, mu, Sigma, delta, eps, direction=None):
    """h_C(x) = aᵀ(μ − x) − δ·c* − γ of eq. type_II_determin (≥ 0 ⇒ jamming risk ≤ ε₂).

    Parameters
    ----------
    x, mu, Sigma, eps, direction : array_like
        As in :func:`sensing_margin`, with the jammer's N(μ, Σ) and risk ε₂.
    c_star : float or array_like, shape (...)
        c*_i ≥ 0 from :func:`comm_radius` (eq. max_dist).
    delta : float
        Ratio δ₂ > 0 (eq. sj_ratio).

    Returns
    -------
    float or ndarray, shape (...)
    """
    off = positive("delta", delta) * positive("c_star", c_star, allow_zero=True)
    return _margin(x, mu, Sigma, off, eps, direction)


def comm_radius(X, c_max):
    """c*_i = min(max_{j≠i} ‖x_i − x_j‖, c_max) (eq. max_dist with the authors' cap).

    X (..., M, 2) robot positions, c_max > 0 the communication range (inf: no cap); returns
    shape (..., M), 0 for a lone robot (M = 1).
    """
    X = vec2("X", X)
    if X.ndim < 2:
        raise SettingsError("X", show(X), "must have shape (..., M, 2)")
    return kernels.comm_radius_unchecked(X, positive("c_max", c_max, allow_inf=True))


def _check_source(source, mu, Sigma):
    """``source`` must have the moments μ, Σ the caller passed (to 1e-9)."""
    for name, moment, given in (("mu", source.mean, mu), ("Sigma", source.cov, Sigma)):
        if not moments_agree(moment, given):
            rule = f"its moment {show(moment)} must equal {name} = {show(given)} (to 1e-9)"
            raise SettingsError("source", source.name, rule)


def sensing_probability(x, mu, Sigma, radius, *, source=None):
    """Exact P(x ∈ S) = P(‖x_S − x‖ ≤ r), x_S ~ N(μ, Σ), i.e. w ~ N(μ − x, Σ).

    eq. integral_prob_typeI; arguments as in :func:`sensing_margin`, result shape (...).
    With ``source`` (a distribution of :mod:`scp_dzone.maths.sources` whose mean and
    covariance are μ (2,) and Σ (2, 2), to 1e-9) x_S follows ``source`` instead; without
    it the result is that of the Gaussian, bit for bit.
    """
    if source is not None:
        _check_source(source, mu, Sigma)
        return source.disk_probability(x, radius)
    d = vec2("mu", mu) - vec2("x", x)
    return disk_probability_unchecked(d, covariance("Sigma", Sigma), positive("radius", radius))


def jamming_probability(X, mu, Sigma, delta, c_max, *, source=None):
    """Exact P(‖x_C − x_i‖ < δ·c*_i) for every robot i (eq. comm_prob_integrate, max_dist).

    X (M, 2) robots, jammer N(μ, Σ), ratio δ₂ > 0, range c_max; returns shape (M,), 0 where
    c*_i = 0 (no teammate, nothing to jam). The paper's strict < gives the same probability.
    ``source``: the jammer's true distribution, as in :func:`sensing_probability`.
    """
    c_star = comm_radius(X, c_max)
    if source is not None:
        _check_source(source, mu, Sigma)
        rad = positive("delta", delta) * c_star
        P, pos = np.zeros(rad.shape), rad > 0
        if np.any(pos):
            P[pos] = source.disk_probability(vec2("X", X)[pos], rad[pos])
        return P
    d = vec2("mu", mu) - np.asarray(X, dtype=float)
    S, rad = covariance("Sigma", Sigma), positive("delta", delta) * c_star
    shape = np.broadcast_shapes(d.shape[:-1], np.shape(S[0]), rad.shape)
    P, pos = np.zeros(shape), np.broadcast_to(rad > 0, shape)
    if np.any(pos):
        sel = [np.broadcast_to(a, shape)[pos] for a in (*S, rad)]
        P[pos] = disk_probability_unchecked(
            np.broadcast_to(d, (*shape, 2))[pos], (*sel[:3],), sel[3]
        )
    return P


# ---------------------------------------------------------------- Monte Carlo (the paper's)
def monte_carlo_disk_probability(mean, cov, radius, samples, rng):
    """Sampling estimate of P(‖w‖ ≤ r), w ~ N(mean, cov): the paper's estimator (1000 samples).

    Parameters
    ----------
    mean, cov, radius : array_like
        As in :func:`~scp_dzone.maths.disk.disk_probability`, batched over leading dimensions.
    samples : int
        Samples per case, ≥ 1.
    rng : numpy.random.Generator or int
        Generator, or seed for :func:`numpy.random.default_rng`.

    Returns
    -------
    float or ndarray, shape (...)
        Fraction inside the disk; standard error in :func:`monte_carlo_standard_error`.
    """
    m, (S11, S12, S22), r = vec2("mean", mean), covariance("cov", cov), positive("radius", radius)
    if isinstance(samples, bool) or not float(samples).is_integer() or samples < 1:
        raise SettingsError("samples", samples, "must be a positive integer")
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    shape = np.broadcast_shapes(m.shape[:-1], S11.shape, r.shape)
    L11 = np.sqrt(S11)  # Cholesky factor of the 2×2 Σ = L Lᵀ, written out
    L21 = S12 / L11
    L = [np.broadcast_to(a, shape).reshape(-1, 1) for a in (L11, L21, np.sqrt(S22 - L21 * L21))]
    r2 = np.broadcast_to(r * r, shape).reshape(-1, 1)
    m = np.broadcast_to(m, (*shape, 2)).reshape(-1, 1, 2)
    hits, total = np.zeros(m.shape[0]), int(samples)
    step = max(1, (1 << 19) // m.shape[0])  # bounded memory for 10⁷ samples
    for k in range(0, total, step):
        z = rng.standard_normal((m.shape[0], min(step, total - k), 2))
        w1 = m[..., 0] + L[0] * z[..., 0]
        w2 = m[..., 1] + L[1] * z[..., 0] + L[2] * z[..., 1]
        hits += np.count_nonzero(w1 * w1 + w2 * w2 <= r2, axis=-1)
    return _out((hits / total).reshape(shape))


def monte_carlo_standard_error(p, samples):
    """Standard error √(p(1 − p)/samples) of a Monte Carlo probability estimate."""
    p = np.asarray(p, dtype=float)
    return _out(np.sqrt(p * (1.0 - p) / samples))
