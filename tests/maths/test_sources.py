"""Mathematics of scp_dzone.maths.sources: exact disk probabilities of non-Gaussian sources.

The Student-t's quadrature is checked against a closed form (at the mean of an isotropic t)
and against independent adaptive quadrature over the χ² mixing density; both laws against
Monte Carlo (≥ 10⁶ samples, 4 standard errors); the moments of the samples against the
declared ones; the limits (ν → ∞ is the Gaussian, a one-component mixture is its Gaussian).
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy import integrate, stats

from scp_dzone.errors import SettingsError
from scp_dzone.maths import disk, risk, sources
from scp_dzone.maths.sources import Gaussian, Mixture, StudentT

# A non-converged quadrature warns; here any warning is a failure.
pytestmark = pytest.mark.filterwarnings("error")

MU = np.array([1.0, 2.0])
SIGMA = np.array([[0.06, 0.02], [0.02, 0.03]])  # anisotropic, tilted
#: A two-component mixture, anisotropic components on either side of its mean.
MIX = Mixture([0.3, 0.7], [[0.65, 2.1], [1.15, 1.9571428571428571]], [SIGMA * 0.4, SIGMA * 0.8])
#: Positions at a few distances from the source: inside the disk, on its rim, outside.
X = MU + np.array([[0.05, 0.0], [0.4, 0.3], [0.0, -0.8], [-1.0, 0.6], [1.3, 0.9]])
RADIUS = 0.9
N_MC = 1_000_000


def t_reference(nu, m, S, r):
    """Independent reference: adaptive quadrature of P_N(m, Sν/v, r) over v ~ χ²_ν, with S
    the scale matrix (the t is N(0, S) over √(v/ν))."""

    def f(v):
        return stats.chi2.pdf(v, nu) * disk.disk_probability(m, S * (nu / v), r)

    edges = np.geomspace(stats.chi2.ppf(1e-16, nu), stats.chi2.isf(1e-16, nu), 40)
    total = 0.0
    for a, b in itertools.pairwise(edges):
        v, err = integrate.quad(f, a, b, epsabs=1e-14, epsrel=1e-12, limit=200)
        assert err < 1e-12
        total += v
    return total


# ------------------------------------------------------------------ Student-t, exact values
@pytest.mark.parametrize("nu", [2.05, 2.5, 3.0, 5.0, 10.0, 100.0, 1e4])
def test_t_at_its_mean_equals_the_closed_form(nu):
    """‖x_S − μ‖²/(2s²) ~ F(2, ν) for an isotropic t of scale s²: P = 1 − (1 + r²/(νs²))^{−ν/2}."""
    for var in (0.05, 1.0):
        t = StudentT([0.5, -0.5], var * np.eye(2), nu)
        s2 = var * (nu - 2) / nu
        for r in (0.01, 0.3, 1.0, 3.0, 30.0):
            exact = -math.expm1(-0.5 * nu * math.log1p(r * r / (nu * s2)))
            assert abs(t.disk_probability([0.5, -0.5], r) - exact) <= 1e-12


@pytest.mark.parametrize("nu", [2.5, 3.0, 5.0, 30.0])
def test_t_off_centre_equals_adaptive_quadrature(nu):
    t = StudentT(MU, SIGMA, nu)
    P = t.disk_probability(X, RADIUS)
    for x, p in zip(X, P, strict=True):
        assert abs(p - t_reference(nu, MU - x, t.scale, RADIUS)) <= 1e-10


@pytest.mark.parametrize(
    ("cond", "nu"),
    [
        (1e2, 3.0),
        pytest.param(1e4, 2.2, marks=pytest.mark.slow),
        pytest.param(1e4, 8.0, marks=pytest.mark.slow),
    ],
)
def test_t_ill_conditioned_equals_adaptive_quadrature(cond, nu):
    c, s = math.cos(0.7), math.sin(0.7)
    R = np.array([[c, -s], [s, c]])
    t = StudentT(MU, R @ np.diag([0.1, 0.1 / cond]) @ R.T, nu)
    P = t.disk_probability(X, 0.5)
    for x, p in zip(X, P, strict=True):
        assert abs(p - t_reference(nu, MU - x, t.scale, 0.5)) <= 1e-10


def test_t_isotropic_off_centre_equals_the_noncentral_chi2_mixture():
    """A reference that uses no disk integral: P_N of an isotropic Gaussian is ncx2.cdf."""
    nu, var, r = 3.0, 0.5, 1.0
    s2 = var * (nu - 2) / nu
    for d in (0.5, 2.0, 5.0, 20.0):
        t = StudentT([d, 0.0], var * np.eye(2), nu)

        def f(v, d=d):
            k = v / (nu * s2)  # precision of the Gaussian given v
            return stats.chi2.pdf(v, nu) * stats.ncx2.cdf(r * r * k, 2, d * d * k)

        edges = np.geomspace(stats.chi2.ppf(1e-17, nu), stats.chi2.isf(1e-17, nu), 60)
        ref = sum(
            integrate.quad(f, a, b, epsabs=1e-15, epsrel=1e-13, limit=200)[0]
            for a, b in itertools.pairwise(edges)
        )
        assert abs(t.disk_probability([0.0, 0.0], r) - ref) <= 1e-10


def test_t_batches_and_broadcasts_like_a_loop():
    t = StudentT(MU, SIGMA, 4.0)
    radii = np.array([0.3, 0.9, 2.0])
    P = t.disk_probability(X[:, None, :], radii)
    assert P.shape == (len(X), 3)
    loop = [[t.disk_probability(x, r) for r in radii] for x in X]
    assert np.allclose(P, loop, rtol=0, atol=1e-13)
    assert isinstance(t.disk_probability(X[0], 0.5), float)


def test_t_quadrature_doubles_from_a_tiny_start(monkeypatch):
    t = StudentT(MU, SIGMA, 3.0)
    want = t.disk_probability(X, RADIUS)
    monkeypatch.setattr(sources, "_T_N0", 2)
    assert np.allclose(t.disk_probability(X, RADIUS), want, rtol=0, atol=1e-10)


def test_t_quadrature_cap_warns(monkeypatch):
    monkeypatch.setattr(sources, "_T_NMAX", 8)
    with pytest.warns(RuntimeWarning, match="StudentT.disk_probability"):
        StudentT(MU, SIGMA, 3.0).disk_probability(X, RADIUS)


def test_t_tends_to_the_gaussian():
    gauss = Gaussian(MU, SIGMA).disk_probability(X, RADIUS)
    gaps = [
        np.abs(StudentT(MU, SIGMA, nu).disk_probability(X, RADIUS) - gauss).max()
        for nu in (10.0, 100.0, 1e3, 1e4)
    ]
    assert all(b < a for a, b in itertools.pairwise(gaps))
    assert gaps[-1] <= 1e-4


# ------------------------------------------------------------------ mixture, exact values
def test_one_component_mixture_is_its_gaussian_exactly():
    g = Gaussian(MU, SIGMA)
    one = Mixture([1.0], [MU], [SIGMA])
    assert np.array_equal(one.disk_probability(X, RADIUS), g.disk_probability(X, RADIUS))
    assert one.disk_probability(X[1], RADIUS) == g.disk_probability(X[1], RADIUS)
    assert np.array_equal(one.mean, MU) and np.allclose(one.cov, SIGMA, rtol=0, atol=1e-17)


def test_gaussian_is_the_disk_probability_bit_for_bit():
    g = Gaussian(MU, SIGMA)
    assert np.array_equal(
        g.disk_probability(X, RADIUS), disk.disk_probability(MU - X, SIGMA, RADIUS)
    )
    assert np.array_equal(
        risk.sensing_probability(X, MU, SIGMA, RADIUS, source=g),
        risk.sensing_probability(X, MU, SIGMA, RADIUS),
    )


# ------------------------------------------------------------------ Monte Carlo agreement
def _mc_check(law, n, seed):
    """The fraction of n samples in each disk lies within 4 standard errors of the exact P."""
    xs = law.sample(np.random.default_rng(seed), n)
    exact = law.disk_probability(X, RADIUS)
    for x, p in zip(X, exact, strict=True):
        hat = np.count_nonzero(np.sum((xs - x) ** 2, axis=1) <= RADIUS**2) / n
        se = risk.monte_carlo_standard_error(p, n)
        assert abs(hat - p) <= 4 * se, (x, hat, p, se)
    return exact


@pytest.mark.parametrize(
    "law", [StudentT(MU, SIGMA, 3.0), StudentT(MU, SIGMA, 5.0), MIX], ids=["t3", "t5", "mixture"]
)
def test_exact_probability_agrees_with_monte_carlo(law):
    exact = _mc_check(law, N_MC, 1)
    assert ((exact > 1e-3) & (exact < 0.999)).sum() >= 4  # the check has power


@pytest.mark.slow
@pytest.mark.parametrize(
    "law", [StudentT(MU, SIGMA, 2.5), StudentT(MU, SIGMA, 3.0), MIX], ids=["t2.5", "t3", "mixture"]
)
def test_exact_probability_agrees_with_monte_carlo_at_1e7(law):
    _mc_check(law, 10_000_000, 2)


# ------------------------------------------------------------------ moments and sampling
def _moment_check(law, xs, fourth):
    """Sample mean and covariance within 5 standard errors of ``law.mean`` and ``law.cov``;
    ``fourth`` is E[(x_i − μ_i)²(x_j − μ_j)²] (2, 2), the variance scale of the covariance."""
    n = len(xs)
    se_mean = np.sqrt(np.diag(law.cov) / n)
    assert np.all(np.abs(xs.mean(axis=0) - law.mean) <= 5 * se_mean)
    d = xs - law.mean
    se_cov = np.sqrt((fourth - law.cov**2) / n)
    assert np.all(np.abs(d.T @ d / n - law.cov) <= 5 * se_cov)


def test_student_t_samples_have_its_moments():
    nu = 6.0
    t = StudentT(MU, SIGMA, nu)
    xs = t.sample(np.random.default_rng(3), N_MC)
    assert xs.shape == (N_MC, 2)
    S = t.scale  # x − μ = √W G: E[W²] E[G_i² G_j²], E[W²] = ν²/((ν−2)(ν−4)), Isserlis for G
    ew2 = nu * nu / ((nu - 2) * (nu - 4))
    fourth = ew2 * (np.outer(np.diag(S), np.diag(S)) + 2 * S**2)
    _moment_check(t, xs, fourth)
    assert np.allclose(t.scale * nu / (nu - 2), SIGMA, rtol=1e-15, atol=0)


def test_mixture_samples_have_its_moments():
    w, m, C = MIX.weights, MIX.means, MIX.covs
    mean = w @ m
    second = sum(wk * (Ck + np.outer(mk, mk)) for wk, mk, Ck in zip(w, m, C, strict=True))
    assert np.allclose(MIX.mean, mean, rtol=0, atol=1e-15)
    assert np.allclose(MIX.cov, second - np.outer(mean, mean), rtol=0, atol=1e-15)
    xs = MIX.sample(np.random.default_rng(4), N_MC)
    d = xs - MIX.mean
    _moment_check(MIX, xs, (d**2).T @ (d**2) / len(xs))  # every moment exists: estimate it


def test_gaussian_draws_use_only_the_normals():
    """x = μ + L z, L the eigen square root, and the generator is not touched: a Gaussian
    zone draws exactly as before other laws existed."""
    z = np.random.default_rng(5).standard_normal((7, 2))
    rng = np.random.default_rng(6)
    state = rng.bit_generator.state
    x = Gaussian(MU, SIGMA).from_normal(z, rng)
    assert rng.bit_generator.state == state
    w, V = np.linalg.eigh(SIGMA)
    assert np.array_equal(x, MU + z @ (V * np.sqrt(w)).T)


# ------------------------------------------------------------------ arguments
@pytest.mark.parametrize(
    ("make", "field"),
    [
        (lambda: StudentT(MU, SIGMA, 2.0), "dof"),
        (lambda: StudentT(MU, SIGMA, math.inf), "dof"),
        (lambda: StudentT([1.0], SIGMA, 3.0), "mean"),
        (lambda: Gaussian(MU, [[1.0, 2.0], [2.0, 1.0]]), "cov"),
        (lambda: Mixture([0.5, 0.6], [MU, MU], [SIGMA, SIGMA]), "weights"),
        (lambda: Mixture([-0.5, 1.5], [MU, MU], [SIGMA, SIGMA]), "weights"),
        (lambda: Mixture([0.5, 0.5], [MU], [SIGMA, SIGMA]), "means"),
        (lambda: Mixture([0.5, 0.5], [MU, MU], [SIGMA]), "covs"),
    ],
)
def test_bad_parameters_raise_settings_error_naming_the_field(make, field):
    with pytest.raises(SettingsError, match=rf"^{field} = ") as exc:
        make()
    assert "\n" not in str(exc.value)


def test_risk_functions_check_the_moments_of_the_source():
    t = StudentT(MU, SIGMA, 3.0)
    with pytest.raises(SettingsError, match=r"^source = 'student-t'"):
        risk.sensing_probability(X, MU + 1e-6, SIGMA, RADIUS, source=t)
    with pytest.raises(SettingsError, match="Sigma"):
        risk.jamming_probability(X[:2], MU, 2 * SIGMA, 0.5, 5.0, source=t)


def test_jamming_probability_under_a_source():
    t = StudentT(MU, SIGMA, 3.0)
    Xr = X[:3]
    P = risk.jamming_probability(Xr, MU, SIGMA, 0.6, 1.5, source=t)
    rad = 0.6 * risk.comm_radius(Xr, 1.5)
    assert np.allclose(P, t.disk_probability(Xr, rad), rtol=0, atol=1e-15)
    assert risk.jamming_probability(Xr[:1], MU, SIGMA, 0.6, 1.5, source=t).tolist() == [0.0]
