"""True source distributions of a danger zone: Gaussian, Student-t, Gaussian mixture
(``docs/maths/disk.md``, "Other source distributions").

The planner sees a zone's source only through its mean μ and covariance Σ; the simulator may
draw the true source from another distribution with those moments, and the exact risk is then
computed under it. Each class here has the moments ``.mean`` and ``.cov``, its ``.name`` (the
schema's ``distribution``), ``.sample(rng, size)`` and ``.disk_probability(x, radius)``, the
exact P(‖x_S − x‖ ≤ r):

- :class:`Gaussian`: :func:`~scp_dzone.maths.disk.disk_probability` of N(μ − x, Σ);
- :class:`Mixture`: Σ_k w_k P_k, the weighted sum of its components' Gaussian probabilities;
- :class:`StudentT`: a scale mixture of Gaussians, x_S = μ + √W·G with W = ν/χ²_ν ~
  InvGamma(ν/2, ν/2) and G ~ N(0, S), S = Σ(ν − 2)/ν the scale matrix (so that Cov x_S = Σ);
  the Gaussian probability with covariance W·S is integrated over the mixing density by
  Gauss–Legendre quadrature in log W, checked by doubling.

Arguments are checked by :mod:`scp_dzone.maths.checks` (one-line
:class:`~scp_dzone.errors.SettingsError`).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, fields
from functools import cached_property, lru_cache
from typing import ClassVar

import numpy as np
from scipy.special import gammainccinv, gammaincinv

from scp_dzone.errors import SettingsError
from scp_dzone.maths.checks import covariance, positive, show, vec2
from scp_dzone.maths.disk import disk_probability_unchecked

__all__ = [
    "DISTRIBUTIONS",
    "MOMENT_TOL",
    "Gaussian",
    "Mixture",
    "StudentT",
    "moments_agree",
    "sqrt_cov",
]

#: The names of the distributions (the schema's ``distribution``), the default first.
DISTRIBUTIONS = ("gaussian", "student-t", "mixture")

#: Largest entry-wise difference at which two means (or covariances) count as equal.
MOMENT_TOL = 1e-9

_T_TAIL = 1e-15  # mixing mass left out at each end of the t's quadrature interval
_T_TOL = 1e-10  # |P_n − P_2n| accepted for the t's quadrature
_T_N0 = 32  # first Gauss–Legendre node count of the t's quadrature
_T_NMAX = 4096  # the doubling stops here (with a RuntimeWarning)
_SCREEN_Z = 9.5  # Φ(−9.5) < 1e-20: the disk lies beyond this many deviations, P_N = 0
_SCREEN_CHI2 = 2 * math.log(1e21)  # e^{−t²/(2λmax)} < 1e-21 outside: P_N = 1


def moments_agree(a, b) -> bool:
    """Whether two arrays have one shape and differ by at most :data:`MOMENT_TOL` entry-wise."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return a.shape == b.shape and bool(np.all(np.abs(a - b) <= MOMENT_TOL))


def sqrt_cov(cov) -> np.ndarray:
    """A square root L (L Lᵀ = Σ) that also exists for a singular Σ (eigenvalues clipped)."""
    w, V = np.linalg.eigh(np.asarray(cov, dtype=float))
    return V * np.sqrt(np.clip(w, 0.0, None))


def _frozen(name, value, check) -> np.ndarray:
    check(name, value)
    a = np.array(value, dtype=float)
    a.setflags(write=False)
    return a


def _out(v):
    return float(v) if np.ndim(v) == 0 else v


class _Source:
    """Shared behaviour: value equality (arrays by value), sampling from standard normals."""

    name: ClassVar[str]

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return all(
            np.array_equal(getattr(self, f.name), getattr(other, f.name)) for f in fields(self)
        )

    def __hash__(self) -> int:
        return hash(
            (self.name, *(np.asarray(getattr(self, f.name)).tobytes() for f in fields(self)))
        )

    def from_normal(self, z: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Draws of x_S (..., 2) from standard normal draws ``z`` (..., 2), drawing what
        else the distribution needs (mixing variable, component) from ``rng``."""
        raise NotImplementedError

    def sample(self, rng: np.random.Generator, size: int) -> np.ndarray:
        """``size`` independent draws of x_S, shape (size, 2).

        The standard normals come first, in one call ``rng.standard_normal((size, 2))``, and
        then anything else the distribution needs (:meth:`from_normal`).
        """
        return self.from_normal(rng.standard_normal((size, 2)), rng)

    def disk_probability(self, x, radius):
        """Exact P(‖x_S − x‖ ≤ radius) for positions x (..., 2), radius > 0 broadcastable
        to (...); a float when unbatched."""
        raise NotImplementedError


@dataclass(frozen=True, eq=False)
class Gaussian(_Source):
    """x_S ~ N(mean, cov): the planner's model of every zone, and the default truth.

    Parameters
    ----------
    mean : array_like, shape (2,)
    cov : array_like, shape (2, 2)
        Symmetric positive definite (condition number ≤ 1e8).
    """

    mean: np.ndarray
    cov: np.ndarray
    name: ClassVar[str] = "gaussian"

    def __post_init__(self) -> None:
        object.__setattr__(self, "mean", _frozen("mean", self.mean, _check_mean))
        object.__setattr__(self, "cov", _frozen("cov", self.cov, _check_cov))

    def from_normal(self, z, rng):
        """μ + L z with L = :func:`sqrt_cov` of Σ; ``rng`` is not used."""
        return self.mean + np.asarray(z, dtype=float) @ sqrt_cov(self.cov).T

    def disk_probability(self, x, radius):
        """:func:`~scp_dzone.maths.disk.disk_probability` of N(μ − x, Σ) in the disk of
        ``radius`` around the origin (absolute error ≤ 1e-10)."""
        m = self.mean - vec2("x", x)
        return disk_probability_unchecked(
            m, covariance("cov", self.cov), positive("radius", radius)
        )


@dataclass(frozen=True, eq=False)
class StudentT(_Source):
    """Multivariate Student-t with ``dof`` ν > 2, location ``mean`` and covariance ``cov``:
    x_S = μ + √W·G, W = ν/χ²_ν, G ~ N(0, S), scale matrix S = Σ(ν − 2)/ν.

    Parameters
    ----------
    mean : array_like, shape (2,)
    cov : array_like, shape (2, 2)
        The covariance Σ (not the scale matrix), symmetric positive definite.
    dof : float
        Degrees of freedom ν > 2, finite (ν → ∞ is the Gaussian).
    """

    mean: np.ndarray
    cov: np.ndarray
    dof: float
    name: ClassVar[str] = "student-t"

    def __post_init__(self) -> None:
        object.__setattr__(self, "mean", _frozen("mean", self.mean, _check_mean))
        object.__setattr__(self, "cov", _frozen("cov", self.cov, _check_cov))
        nu = self.dof
        ok = isinstance(nu, int | float | np.number) and not isinstance(nu, bool)
        if not (ok and math.isfinite(nu) and nu > 2):
            raise SettingsError("dof", nu, "must be a finite number > 2 (the covariance exists)")
        object.__setattr__(self, "dof", float(nu))

    @property
    def scale(self) -> np.ndarray:
        """The scale matrix S = Σ(ν − 2)/ν."""
        return self.cov * ((self.dof - 2.0) / self.dof)

    def from_normal(self, z, rng):
        """μ + L z·√((ν − 2)/χ²_ν), one ``rng.chisquare(ν, z.shape[:-1])`` draw per sample."""
        z = np.asarray(z, dtype=float)
        chi2 = rng.chisquare(self.dof, z.shape[:-1])
        return self.mean + (z @ sqrt_cov(self.cov).T) * np.sqrt((self.dof - 2.0) / chi2)[..., None]

    def disk_probability(self, x, radius):
        """Exact P(‖x_S − x‖ ≤ radius), the Gaussian probability integrated over W.

        With V = ν/(2W) ~ Gamma(ν/2, 1) and s = log(2V/ν), the covariance of G·√W is S·e^{−s}
        and the density of s is proportional to exp(−(ν/2)(e^s − 1 − s)). The integral

            P = ∫ p(s) P_N(μ − x, S e^{−s}, r) ds / ∫ p(s) ds

        is taken over the interval between the 1e-15 and 1 − 1e-15 quantiles of V (the left
        out mass bounds the truncation error by 2e-15, as P_N ∈ [0, 1]) by Gauss–Legendre
        quadrature on n nodes, numerator and denominator with the same nodes. In s every
        feature of the integrand has a width of order one or more (the density's own, ≈ √(2/ν),
        is covered by the interval), and the integrand is analytic in a strip around the
        interval, so the rule converges geometrically. **Accuracy check:** the n- and 2n-node
        values must agree to 1e-10, else n doubles (from 32 up to 4096, then a
        ``RuntimeWarning``); the 2n value is returned. With the Gaussian probabilities
        accurate to 1e-10 the result is accurate to 1e-10 plus the quadrature error (the
        tests measure it against the closed form 1 − (1 + r²/(ν s²))^{−ν/2} at the mean of an
        isotropic t with scale s², and against adaptive quadrature of the noncentral χ²
        probability elsewhere).
        """
        x, r = vec2("x", x), positive("radius", radius)
        shape = np.broadcast_shapes(x.shape[:-1], r.shape)
        m = np.broadcast_to(self.mean - x, (*shape, 2)).reshape(-1, 2)
        r = np.broadcast_to(r, shape).ravel()
        S11, S12, S22 = covariance("cov", self.scale)
        P = np.empty(len(r))
        todo, n = np.arange(len(r)), _T_N0
        coarse = self._quadrature(m, (S11, S12, S22), r, n)
        while todo.size:
            fine = self._quadrature(m[todo], (S11, S12, S22), r[todo], 2 * n)
            ok = np.abs(fine - coarse) <= _T_TOL
            P[todo] = fine
            if 2 * n >= _T_NMAX and not ok.all():
                worst = float(np.abs(fine - coarse).max())
                msg = f"StudentT.disk_probability: {n} and {2 * n} nodes differ by {worst:.1e}"
                warnings.warn(
                    f"{msg} > {_T_TOL:.0e} for {int((~ok).sum())} case(s)", RuntimeWarning, 2
                )
                break
            todo, coarse, n = todo[~ok], fine[~ok], 2 * n
        return _out(np.clip(P, 0.0, 1.0).reshape(shape))

    def _quadrature(self, m, S, r, n):
        """The n-node Gauss–Legendre value of the ratio above for rows m (B, 2), r (B,)."""
        s, q = _t_nodes(self.dof, n)
        k = np.exp(-s)  # (n,): the covariance of G·√W is S·e^{−s}
        h = _screened_disk(m, S, r, k)
        return h @ q


def _screened_disk(m, S, r, k):
    """P_N(m_b, S·k_j, r_b) for rows b and scale factors k_j, shape (B, n).

    Where a bound settles the value to 1e-20 the disk integral is not evaluated: the
    tangent bound Φ((r − ‖m‖)/σ_m) (σ_m² the variance along m) below Φ(−9.5) < 1e-20 gives
    0, and ‖m‖ + t < r with exp(−t²/(2λ_max)) < 1e-21, which bounds the mass outside the
    disk (the Mahalanobis radius of a 2-D Gaussian has P(> ρ) = e^{−ρ²/2}), gives 1.
    """
    mn = np.hypot(m[:, 0], m[:, 1])[:, None]  # (B, 1)
    a = m / np.where(mn > 0, mn, 1.0)
    var_m = (a[:, 0] ** 2 * S[0] + 2 * a[:, 0] * a[:, 1] * S[1] + a[:, 1] ** 2 * S[2])[:, None]
    lmax = 0.5 * (S[0] + S[2]) + math.hypot(0.5 * (S[0] - S[2]), S[1])
    gap = r[:, None] - mn  # (B, 1)
    zero = gap < -_SCREEN_Z * np.sqrt(var_m * k)
    one = (gap > 0) & (gap * gap > _SCREEN_CHI2 * lmax * k)
    h = one.astype(float)
    live = ~(zero | one)
    if live.any():
        b, j = np.nonzero(live)
        h[b, j] = disk_probability_unchecked(m[b], (S[0] * k[j], S[1] * k[j], S[2] * k[j]), r[b])
    return h


@lru_cache(maxsize=64)
def _t_nodes(dof: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Nodes s (n,) and normalised weights q (n,) of the t's quadrature (docstring of
    :meth:`StudentT.disk_probability`): the weights include the mixing density."""
    a = 0.5 * dof
    lo, hi = math.log(gammaincinv(a, _T_TAIL) / a), math.log(gammainccinv(a, _T_TAIL) / a)
    t, w = np.polynomial.legendre.leggauss(n)
    s = lo + 0.5 * (hi - lo) * (t + 1.0)
    q = w * np.exp(-a * (np.expm1(s) - s))  # ∝ density of s, 1 at its mode s = 0
    s.setflags(write=False)
    q = q / q.sum()
    q.setflags(write=False)
    return s, q


@dataclass(frozen=True, eq=False)
class Mixture(_Source):
    """Gaussian mixture Σ_k w_k N(μ_k, Σ_k).

    Parameters
    ----------
    weights : array_like, shape (K,)
        Positive, summing to 1 (to 1e-9).
    means : array_like, shape (K, 2)
    covs : array_like, shape (K, 2, 2)
        Each symmetric positive definite.

    Its moments are ``mean`` = Σ_k w_k μ_k and ``cov`` = Σ_k w_k (Σ_k + (μ_k − μ)(μ_k − μ)ᵀ).
    """

    weights: np.ndarray
    means: np.ndarray
    covs: np.ndarray
    name: ClassVar[str] = "mixture"

    def __post_init__(self) -> None:
        w = np.array(self.weights, dtype=float)
        if w.ndim != 1 or w.size < 1:
            raise SettingsError("weights", show(w), "must have shape (K,) with K >= 1")
        if not np.all(np.isfinite(w) & (w > 0)):
            raise SettingsError("weights", show(w), "must be finite and > 0")
        if abs(float(w.sum()) - 1.0) > MOMENT_TOL:
            raise SettingsError("weights", show(w), f"must sum to 1 (to {MOMENT_TOL:.0e})")
        K = w.size
        means, covs = np.asarray(self.means, dtype=float), np.asarray(self.covs, dtype=float)
        if means.shape != (K, 2):
            raise SettingsError("means", show(means), f"must have shape (K, 2) = ({K}, 2)")
        if covs.shape != (K, 2, 2):
            raise SettingsError("covs", show(covs), f"must have shape (K, 2, 2) = ({K}, 2, 2)")
        object.__setattr__(self, "weights", _frozen("weights", w, lambda *_: None))
        object.__setattr__(self, "means", _frozen("means", means, vec2))
        object.__setattr__(self, "covs", _frozen("covs", covs, covariance))

    @cached_property
    def components(self) -> tuple[Gaussian, ...]:
        """The components N(μ_k, Σ_k)."""
        return tuple(Gaussian(m, S) for m, S in zip(self.means, self.covs, strict=True))

    @property
    def mean(self) -> np.ndarray:
        """Σ_k w_k μ_k."""
        return self.weights @ self.means

    @property
    def cov(self) -> np.ndarray:
        """Σ_k w_k (Σ_k + (μ_k − μ)(μ_k − μ)ᵀ), symmetric by construction."""
        d = self.means - self.mean
        S = np.einsum("k,kij->ij", self.weights, self.covs + d[:, :, None] * d[:, None, :])
        return 0.5 * (S + S.T)

    def from_normal(self, z, rng):
        """μ_k + L_k z, with the component k of each draw from ``rng.choice(K, p=weights)``."""
        z = np.asarray(z, dtype=float)
        k = rng.choice(len(self.weights), size=z.shape[:-1], p=self.weights / self.weights.sum())
        L = np.stack([sqrt_cov(S) for S in self.covs])
        return self.means[k] + np.einsum("...ij,...j->...i", L[k], z)

    def disk_probability(self, x, radius):
        """Σ_k w_k P_k with P_k the :class:`Gaussian` probability of component k."""
        x, r = vec2("x", x), positive("radius", radius)
        P = 0.0
        for w, comp in zip(self.weights, self.components, strict=True):
            P = P + float(w) * comp.disk_probability(x, r)
        return _out(P)


def _check_mean(name, value):
    v = vec2(name, value)
    if v.shape != (2,):
        raise SettingsError(name, show(v), f"must have shape (2,), got {v.shape}")


def _check_cov(name, value):
    S = np.asarray(value, dtype=float)
    if S.shape != (2, 2):
        raise SettingsError(name, show(S), f"must have shape (2, 2), got {S.shape}")
    covariance(name, S)
