"""Mathematics of scp_dzone.maths.risk: exact disk probability, tangent bounds, paper margins."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import integrate
from scipy.special import ndtr, ndtri
from scipy.stats import ncx2

from scp_dzone.errors import SettingsError
from scp_dzone.maths import disk
from scp_dzone.maths.risk import (
    comm_margin,
    comm_radius,
    disk_probability,
    gamma,
    halfspace_probability,
    jamming_probability,
    monte_carlo_disk_probability,
    monte_carlo_standard_error,
    risk_quantile,
    sensing_margin,
    sensing_probability,
)

# A non-converged trapezoid sum warns; here any warning is a failure.
pytestmark = pytest.mark.filterwarnings("error")


def cov(l1, l2, theta):
    """Σ with eigenvalues l1, l2 and major axis at angle theta."""
    c, s = math.cos(theta), math.sin(theta)
    R = np.array([[c, -s], [s, c]])
    return R @ np.diag([l1, l2]) @ R.T


def polar_quad(m, S, r):
    """Independent reference: nested adaptive quadrature of ρ·f(ρu) over ρ ∈ [0, r], θ."""
    Q = np.linalg.inv(S)
    c0 = 1.0 / (2 * math.pi * math.sqrt(np.linalg.det(S)))
    q11, q12, q22 = Q[0, 0], Q[0, 1], Q[1, 1]

    def inner(th):
        c, s = math.cos(th), math.sin(th)

        def f(rho):
            d1, d2 = rho * c - m[0], rho * s - m[1]
            return rho * math.exp(-0.5 * (q11 * d1 * d1 + 2 * q12 * d1 * d2 + q22 * d2 * d2))

        return integrate.quad(f, 0, r, epsabs=1e-14, epsrel=1e-12, limit=200)[0]

    t0 = math.atan2(m[1], m[0])
    v, err = integrate.quad(
        inner, t0 - math.pi, t0 + math.pi, points=[t0], epsabs=1e-13, epsrel=1e-12, limit=400
    )
    assert c0 * err < 1e-11
    return c0 * v


def conditional_quad(m, l1, l2, theta, r):
    """Second independent reference, robust at condition number 1e4: in Σ's eigenframe,
    w1 = r sin t and P(|w2| ≤ r cos t | w1) in closed form, integrated over t by quad."""
    c, s = math.cos(theta), math.sin(theta)
    m1, m2 = c * m[0] + s * m[1], -s * m[0] + c * m[1]
    s1, s2 = math.sqrt(l1), math.sqrt(l2)

    def f(t):
        w1, h = r * math.sin(t), r * math.cos(t)
        dens = math.exp(-0.5 * ((w1 - m1) / s1) ** 2) / (s1 * math.sqrt(2 * math.pi))
        return dens * (ndtr((h - m2) / s2) - ndtr((-h - m2) / s2)) * h

    tp = math.asin(max(-1.0, min(1.0, m1 / r)))
    v, err = integrate.quad(
        f, -math.pi / 2, math.pi / 2, points=[tp], epsabs=1e-14, epsrel=1e-13, limit=500
    )
    assert err < 1e-11
    return v


# ---------------------------------------------------------------- exactness
ISO = [
    ((0.0, 0.0), 1.0, 1.0),
    ((0.0, 0.0), 0.5, 3.7),  # P ≈ 1 − 1.3e-12
    ((0.5, 0.0), 1.0, 7.6),  # P ≈ 1 − 2.6e-12
    ((0.3, -0.2), 2.0, 14.5),  # P ≈ 1 − 5.7e-12
    ((12.0, 0.0), 1.0, 0.5),  # P ≈ 1.3e-31
    ((8.0, -6.0), 0.8, 1.5),  # P ≈ 4.3e-27
    ((100.0, 0.0), 1.0, 95.0),  # huge, nearly flat disk edge
] + [
    ((mx, my), s, r)
    for (mx, my) in [(0.3, -0.4), (2.0, 1.0), (-5.0, 0.0)]
    for s in (0.2, 1.0, 3.0)
    for r in (0.1, 1.0, 4.0)
]


@pytest.mark.parametrize("m, s, r", ISO)
def test_isotropic_equals_noncentral_chi2(m, s, r):
    P = disk_probability(m, s * s * np.eye(2), r)
    ref = ncx2.cdf(r * r / (s * s), 2, (m[0] ** 2 + m[1] ** 2) / (s * s))
    assert isinstance(P, float)
    assert abs(P - ref) <= 1e-10
    if 0 < ref < 1e-6:  # deep tail: absolute agreement is trivial, demand relative (ncx2
        assert abs(P - ref) <= 1e-6 * ref  # itself is only good to ~1e-5 relative out there)


ANISO = [  # (mean, (λ1, λ2, angle), radius)
    ((0.8, 0.3), (1.0, 0.01, 0.6), 0.9),  # condition number 100, rotated
    ((1.5, -0.5), (0.5, 0.05, -0.3), 1.2),
    ((0.0, 0.0), (2.0, 0.08, 1.1), 0.7),  # mean exactly 0
    ((2.5, 1.0), (0.3, 0.1, 0.2), 1.0),  # P ~ 1e-3
    ((-0.4, 0.9), (4.0, 0.04, 2.5), 0.5),  # condition number 100, major axis near the mean
]


@pytest.mark.parametrize(("n", "seed"), [(10**6, 20240601), (10**7, 7)])
def test_anisotropic_agrees_with_monte_carlo(n, seed):
    """Within 4 standard errors of n-sample Monte Carlo (the disk page checks against 10⁷)."""
    m = np.array([a[0] for a in ANISO])
    S = np.array([cov(*a[1]) for a in ANISO])
    r = np.array([a[2] for a in ANISO])
    P = disk_probability(m, S, r)
    est = monte_carlo_disk_probability(m, S, r, n, rng=np.random.default_rng(seed))
    se = monte_carlo_standard_error(P, n)
    assert np.all(np.abs(est - P) <= 4 * se), (est - P) / se


@pytest.mark.parametrize("m, eig, r", ANISO)
def test_anisotropic_equals_polar_quadrature(m, eig, r):
    assert abs(disk_probability(m, cov(*eig), r) - polar_quad(m, cov(*eig), r)) <= 1e-10


@pytest.mark.parametrize(
    "m, eig, r",
    [
        ((0.5, 0.2), (1.0, 1e-4, 0.3), 0.3),  # condition number 1e4
        ((3.0, 0.02), (1.0, 1e-4, 0.0), 3.0),  # thin ellipse along the disk edge
        ((0.0, 0.5), (1.0, 1e-4, 0.0), 0.3),  # P ~ 1e-91
        ((0.0, 0.0), (1.0, 1e-4, 0.7), 0.5),
        ((-1.0, 2.0), (2.0, 0.02, 2.0), 2.2),
        ((0.05, -0.1), (1e-3, 1e-7, 1.0), 0.02),  # small scale, condition number 1e4
    ],
)
def test_high_condition_number_equals_conditional_quadrature(m, eig, r):
    assert abs(disk_probability(m, cov(*eig), r) - conditional_quad(m, *eig, r)) <= 1e-10


def test_far_away_is_finite_and_tiny():
    for m in [(40.0, 0.0), (1e3, 0.0), (1e8, 3.0), (-30.0, 30.0)]:
        P, g, dr = disk_probability(m, np.eye(2), 1.0, grad=True)
        assert np.isfinite(P) and 0.0 <= P < 1e-300
        assert np.all(np.isfinite(g)) and np.isfinite(dr)
    P = disk_probability([[1e3, 0.0], [0.0, 0.0]], np.eye(2), 1.0)
    assert P[0] == 0.0 and abs(P[1] - (1 - math.exp(-0.5))) < 1e-15


def test_mean_zero_closed_form_and_zero_gradient():
    # m = 0, Σ = diag(a, b): no closed form unless a = b; isotropic: 1 − exp(−r²/2s²).
    P, g, dr = disk_probability([0.0, 0.0], 0.49 * np.eye(2), 0.6, grad=True)
    assert abs(P - (1 - math.exp(-0.18 / 0.49))) < 1e-15
    assert abs(dr - 0.6 / 0.49 * math.exp(-0.18 / 0.49)) < 1e-14
    _, g, _ = disk_probability([0.0, 0.0], cov(1.0, 0.01, 0.4), 0.6, grad=True)
    assert np.all(np.abs(g) < 1e-14)  # symmetric density: moving the mean is second order


# ---------------------------------------------------------------- gradients
@pytest.mark.parametrize(
    "m, eig, r",
    [
        ((0.8, 0.3), (1.0, 1.0, 0.0), 1.0),
        ((0.8, 0.3), (1.0, 0.01, 0.6), 0.9),
        ((1.5, -0.5), (0.5, 0.05, -0.3), 1.2),
        ((-2.0, 1.0), (0.3, 0.1, 2.0), 1.5),
        ((0.1, 0.0), (1.0, 1e-3, 0.1), 0.4),
    ],
)
def test_gradient_matches_central_differences(m, eig, r):
    S, m = cov(*eig), np.array(m)
    _, g, dr = disk_probability(m, S, r, grad=True)
    h = 1e-4 * math.sqrt(eig[1])
    fd = [
        (disk_probability(m + h * e, S, r) - disk_probability(m - h * e, S, r)) / (2 * h)
        for e in np.eye(2)
    ]
    fd_r = (disk_probability(m, S, r + h) - disk_probability(m, S, r - h)) / (2 * h)
    assert np.linalg.norm(g) > 1e-3 and dr > 1e-3
    assert np.linalg.norm(g - fd) <= 1e-6 * np.linalg.norm(g)
    assert abs(dr - fd_r) <= 1e-6 * dr
    assert np.linalg.norm(g) <= dr  # |∇_m P| = r|∮f u| ≤ r∮f = ∂P/∂r


# ---------------------------------------------------------------- batching
def test_batch_equals_loop_heterogeneous():
    cases = [
        ((0.8, 0.3), cov(1.0, 0.01, 0.6), 0.9),
        ((1e3, 0.0), np.eye(2), 1.0),  # far: exactly 0
        ((0.0, 0.0), cov(1.0, 1e-4, 0.3), 0.5),  # condition number 1e4
        ((12.0, 0.0), np.eye(2), 0.5),  # tiny
        ((0.3, -0.2), 4.0 * np.eye(2), 14.5),  # ≈ 1
        ((5.0, 5.0), cov(3.0, 0.2, -1.0), 2.0),
    ]
    m = np.array([c[0] for c in cases])
    S = np.array([c[1] for c in cases])
    r = np.array([c[2] for c in cases])
    P, g, dr = disk_probability(m, S, r, grad=True)
    assert P.shape == (6,) and g.shape == (6, 2) and dr.shape == (6,)
    for k, (mk, Sk, rk) in enumerate(cases):
        Pk, gk, drk = disk_probability(mk, Sk, rk, grad=True)
        assert abs(P[k] - Pk) <= 1e-13
        assert np.allclose(g[k], gk, rtol=1e-11, atol=1e-13)
        assert abs(dr[k] - drk) <= 1e-11 * max(1.0, drk)
    assert np.array_equal(disk_probability(m, S, r), P)


def test_broadcasting_shapes():
    m = np.random.default_rng(0).normal(size=(3, 4, 2))
    P = disk_probability(m, cov(1.0, 0.2, 0.5), 1.0)  # one Σ, one radius for all
    assert P.shape == (3, 4)
    r = np.linspace(0.5, 2.0, 4)
    P2 = disk_probability(m, cov(1.0, 0.2, 0.5), r)  # radius broadcast over the last axis
    assert abs(P2[2, 3] - disk_probability(m[2, 3], cov(1.0, 0.2, 0.5), 2.0)) <= 1e-13
    assert halfspace_probability(m, np.eye(2), r).shape == (3, 4)


def test_node_doubling_recovers_accuracy(monkeypatch):
    # Start from far too few nodes: the N-vs-2N check must keep doubling to the right answer.
    monkeypatch.setattr(disk, "_LADDER", [8, 16])
    m, S, r = (0.8, 0.3), cov(1.0, 1e-3, 0.6), 0.9
    ref = conditional_quad(m, 1.0, 1e-3, 0.6, 0.9)
    assert abs(disk_probability(m, S, r) - ref) <= 1e-10
    assert abs(disk_probability(np.array([m, m]), S, r)[1] - ref) <= 1e-10


def test_gradient_convergence_is_checked_too(monkeypatch):
    # With the P criterion disabled, only the gradient's N-vs-2N check can force the doubling.
    m, S, r = np.array([0.8, 0.3]), cov(1.0, 1e-3, 0.6), 0.9
    _, g, dr = disk_probability(m, S, r, grad=True)
    monkeypatch.setattr(disk, "_LADDER", [8, 16])
    monkeypatch.setattr(disk, "_TOL", 1.0)
    for mk in [m, np.array([m, m])]:
        _, g2, dr2 = disk_probability(mk, S, r, grad=True)
        assert np.allclose(g2, g, rtol=1e-9, atol=0) and np.allclose(dr2, dr, rtol=1e-9, atol=0)


def test_node_cap_warns(monkeypatch):
    monkeypatch.setattr(disk, "_LADDER", [8])
    monkeypatch.setattr(disk, "_N_MAX", 8)
    with pytest.warns(RuntimeWarning, match="not converged|still differ"):
        disk_probability((0.8, 0.3), cov(1.0, 1e-3, 0.6), 0.9)


# ---------------------------------------------------------------- bounds (Hypothesis)
means = st.tuples(st.floats(-4, 4), st.floats(-4, 4))
covs = st.tuples(st.floats(0.01, 4.0), st.floats(1e-3, 1.0), st.floats(0, math.pi)).map(
    lambda t: cov(t[0], t[0] * t[1], t[2])
)
radii = st.floats(0.01, 5.0)
angles = st.floats(0, 2 * math.pi)


@settings(max_examples=150, deadline=None)
@given(means, covs, radii, angles)
def test_halfspace_bounds_disk_probability(m, S, r, phi):
    P = disk_probability(m, S, r)
    assert P <= halfspace_probability(m, S, r) + 1e-12  # the paper's tangent a = m/‖m‖
    a = (math.cos(phi), math.sin(phi))
    assert P <= halfspace_probability(m, S, r, direction=a) + 1e-12  # any fixed unit a
    assert P <= disk_probability(m, S, 1.1 * r) + 1e-15  # monotone in r


def test_halfspace_exact_values():
    S = cov(2.0, 0.5, 0.3)
    m = np.array([3.0, -1.0])
    a = m / np.linalg.norm(m)
    expect = ndtr((1.2 - np.linalg.norm(m)) / math.sqrt(a @ S @ a))
    assert halfspace_probability(m, S, 1.2) == pytest.approx(expect, rel=1e-14)
    b = np.array([0.0, 2.0])  # not normalised on purpose
    expect = ndtr((1.2 + 1.0) / math.sqrt(S[1, 1]))
    assert halfspace_probability(m, S, 1.2, direction=b) == pytest.approx(expect, rel=1e-14)


def test_halfspace_mean_zero_uses_e1():
    S = cov(2.0, 0.5, 0.3)
    assert halfspace_probability((0.0, 0.0), S, 1.0) == pytest.approx(ndtr(1 / math.sqrt(S[0, 0])))


@settings(max_examples=150, deadline=None)
@given(
    st.tuples(st.floats(-6, 6), st.floats(-6, 6)),
    means,
    covs,
    radii,
    st.floats(0.01, 0.99),
    st.one_of(st.none(), angles),
)
def test_sensing_margin_implies_chance_constraint(x, mu, S, r, eps, phi):
    a = None if phi is None else (math.cos(phi), math.sin(phi))
    g = sensing_margin(x, mu, S, r, eps, direction=a)
    w = np.subtract(mu, x)
    bound = halfspace_probability(w, S, r, direction=a)
    if abs(bound - eps) > 1e-9:  # away from the boundary the sign is an equivalence
        assert (g >= 0) == (bound <= eps)
    if g >= 0:
        assert bound <= eps + 1e-12
        assert sensing_probability(x, mu, S, r) <= eps + 1e-12
        assert disk_probability(w, S, r) <= eps + 1e-12


@settings(max_examples=60, deadline=None)
@given(
    st.tuples(st.floats(-4, 4), st.floats(-4, 4)),
    means,
    covs,
    st.floats(0.2, 2.0),
    st.floats(0.05, 1.5),
    st.floats(0.01, 0.99),
)
def test_comm_margin_implies_jamming_constraint(x, mu, S, c_star, delta, eps):
    h = comm_margin(x, c_star, mu, S, delta, eps)
    if h >= 0:
        assert disk_probability(np.subtract(mu, x), S, delta * c_star) <= eps + 1e-12


def test_margins_by_hand():
    S = np.diag([0.25, 1.0])
    # a = e1 (μ − x = (3, 0)), √(aᵀΣa) = 0.5, Φ⁻¹(0.9) = 1.2815515655446004
    q = 1.2815515655446004
    assert sensing_margin((0, 0), (3, 0), S, 1.0, 0.1) == pytest.approx(3 - 1 - 0.5 * q)
    assert comm_margin((0, 0), 2.0, (3, 0), S, 0.5, 0.1) == pytest.approx(3 - 1 - 0.5 * q)
    assert gamma((2.0, 0.0), S, 0.1) == pytest.approx(0.5 * q)
    assert gamma((0.0, -3.0), S, 0.9) == pytest.approx(-q)  # ε > ½: negative γ
    xs = np.array([[0.0, 0.0], [0.0, 1.0]])  # batched over robots
    assert sensing_margin(xs, (3, 0), S, 1.0, 0.1).shape == (2,)


# ---------------------------------------------------------------- quantile
@pytest.mark.parametrize("eps", [1e-6, 0.01, 0.1, 0.45, 0.5, 0.55, 0.9, 0.999])
def test_risk_quantile_matches_ndtri(eps):
    q = risk_quantile(eps)
    assert q == pytest.approx(ndtri(1 - eps), rel=1e-9, abs=1e-15)
    assert (q < 0) == (eps > 0.5)


def test_risk_quantile_is_accurate_for_tiny_eps():
    assert risk_quantile(1e-20) == pytest.approx(9.262340089798408, rel=1e-14)


@pytest.mark.parametrize("eps", [0.0, 1.0, float("nan"), -0.1, 1.5, [0.1, 1.0]])
def test_risk_quantile_rejects(eps):
    with pytest.raises(SettingsError, match="eps"):
        risk_quantile(eps)


# ---------------------------------------------------------------- communication radius
def test_comm_radius_max_distance_and_cap():
    X = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 3.0]])
    far = np.array([3.0, math.sqrt(10), math.sqrt(10)])
    assert np.allclose(comm_radius(X, np.inf), far)
    assert np.allclose(comm_radius(X, 1.2), np.minimum(far, 1.2))
    assert np.allclose(comm_radius(X, 3.1), [3.0, 3.1, 3.1])
    assert np.array_equal(comm_radius(np.array([[2.0, 5.0]]), 1.2), [0.0])  # M = 1
    assert comm_radius(np.stack([X, X + 1]), 1.2).shape == (2, 3)


def test_jamming_probability_per_robot():
    X = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 3.0]])
    mu, S, delta, c_max = np.array([0.5, 1.0]), cov(0.5, 0.1, 0.3), 0.8, 2.0
    P = jamming_probability(X, mu, S, delta, c_max)
    c = comm_radius(X, c_max)
    for i in range(3):
        assert P[i] == pytest.approx(disk_probability(mu - X[i], S, delta * c[i]), abs=1e-14)
    assert np.array_equal(jamming_probability(X[:1], mu, S, delta, c_max), [0.0])


def test_monte_carlo_reproducible_and_seeded():
    args = ((0.5, 0.2), cov(1.0, 0.3, 0.2), 1.0, 1000)
    assert monte_carlo_disk_probability(*args, rng=3) == monte_carlo_disk_probability(*args, 3)
    assert monte_carlo_standard_error(0.5, 100) == pytest.approx(0.05)


# ---------------------------------------------------------------- bad inputs
I2 = np.eye(2)
BAD = [
    (lambda: disk_probability((0, 0), [[1, 2], [2, 1]], 1.0), "cov"),  # indefinite
    (lambda: disk_probability((0, 0), [[1, 0.5], [0.0, 1]], 1.0), "cov"),  # not symmetric
    (lambda: disk_probability((0, 0), [[1, 0], [0, 1e-9]], 1.0), "cov"),  # condition 1e9
    (lambda: disk_probability((0, 0), [[np.nan, 0], [0, 1]], 1.0), "cov"),
    (lambda: disk_probability((0, 0), np.eye(3), 1.0), "cov"),
    (lambda: disk_probability(np.zeros((2, 2)), [I2, -I2], 1.0), "cov"),  # one bad in batch
    (lambda: disk_probability((0, 0), I2, -1.0), "radius"),
    (lambda: disk_probability((0, 0), I2, 0.0), "radius"),
    (lambda: disk_probability((0, 0), I2, np.nan), "radius"),
    (lambda: disk_probability(np.zeros((3, 2)), I2, [1.0, -1.0, 1.0]), "radius"),
    (lambda: disk_probability((0, 0, 0), I2, 1.0), "mean"),
    (lambda: disk_probability((np.nan, 0), I2, 1.0), "mean"),
    (lambda: halfspace_probability((1, 0), I2, 1.0, direction=(0, 0)), "direction"),
    (lambda: sensing_margin((0, 0), (1, 0), I2, 1.0, 0.0), "eps"),
    (lambda: sensing_margin((0, 0), (1, 0), -I2, 1.0, 0.1), "Sigma"),
    (lambda: sensing_margin((0, np.inf), (1, 0), I2, 1.0, 0.1), "x"),
    (lambda: comm_margin((0, 0), -1.0, (1, 0), I2, 0.5, 0.1), "c_star"),
    (lambda: comm_margin((0, 0), 1.0, (1, 0), I2, 0.0, 0.1), "delta"),
    (lambda: comm_radius(np.zeros((3, 2)), 0.0), "c_max"),
    (lambda: comm_radius(np.zeros(2), 1.0), "X"),
    (lambda: monte_carlo_disk_probability((0, 0), I2, 1.0, 0, 1), "samples"),
    (lambda: sensing_probability((0, 0), (1, 0, 0), I2, 1.0), "mu"),
]


@pytest.mark.parametrize("call, name", BAD)
def test_bad_inputs_raise_settings_error_naming_the_argument(call, name):
    with pytest.raises(SettingsError) as info:
        call()
    assert info.value.field == name
    assert str(info.value).startswith(f"{name} ")
