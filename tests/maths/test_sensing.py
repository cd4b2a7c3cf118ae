"""Mathematical checks of scp_dzone.maths.sensing: gradients, EKF algebra, monotonicity,
consistency."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from scp_dzone.errors import SettingsError
from scp_dzone.maths.ekf import (
    ekf_predict,
    ekf_update,
    ekf_update_information,
    measure,
    range_bearing,
    wrap_angle,
)
from scp_dzone.maths.sensing import (
    MIN_RANGE,
    SensorModel,
    as_points,
    information_gradient,
    information_matrices,
    measurement_information,
    measurement_jacobians,
    measurement_noise,
    noise_information,
    posterior_covariance,
    posterior_terms,
    posterior_trace,
    posterior_trace_and_grad,
    posterior_trace_hessian,
    predict_covariance,
    weighted_information_gradient,
)

SENSOR = SensorModel()


def random_spd(rng, n, scale=1.0):
    L = rng.normal(size=(n, 2, 2))
    return scale * (L @ np.swapaxes(L, -1, -2) + 0.2 * np.eye(2))


def configuration(rng, M, N, regime):
    """Robots at distance ~0.05 (near), ~20 (far) or anywhere (mixed) from target 0."""
    z_hat = rng.uniform(-5, 5, size=(N, 2))
    if regime == "mixed":
        x = rng.uniform(-8, 8, size=(M, 2))
    else:
        radius = {"near": 0.05, "far": 20.0}[regime] * rng.uniform(0.8, 1.2, size=(M, 1))
        angle = rng.uniform(0, 2 * np.pi, size=(M, 1))
        x = z_hat[0] + radius * np.hstack([np.cos(angle), np.sin(angle)])
    return x, z_hat, predict_covariance(random_spd(rng, N), 0.05)


def central_difference(fun, x, h):
    grad = []
    for idx in np.ndindex(x.shape):
        e = np.zeros_like(x)
        e[idx] = h
        grad.append((fun(x + e) - fun(x - e)) / (2 * h))
    return np.moveaxis(np.array(grad), 0, -1).reshape(np.shape(fun(x)) + x.shape)


def relative_error(a, b):
    return np.linalg.norm(a - b) / np.linalg.norm(b)


CASES = [
    (M, N, regime, seed)
    for M in (1, 2, 4)
    for N in (1, 3)
    for regime in ("near", "far", "mixed")
    for seed in (0, 1)
]


@pytest.mark.parametrize(("M", "N", "regime", "seed"), CASES)
def test_trace_gradient_matches_finite_differences(M, N, regime, seed):
    rng = np.random.default_rng(1000 * M + 100 * N + seed + len(regime))
    x, z_hat, P_prior = configuration(rng, M, N, regime)
    value, grad = posterior_trace_and_grad(x, z_hat, P_prior, SENSOR)
    assert value == pytest.approx(posterior_trace(x, z_hat, P_prior, SENSOR), rel=1e-14)
    h = 1e-6 if regime == "near" else 1e-5
    fd = central_difference(lambda xx: posterior_trace(xx, z_hat, P_prior, SENSOR), x, h)
    assert relative_error(grad, fd) < 1e-6


@pytest.mark.parametrize(("M", "N", "regime", "seed"), CASES)
def test_trace_hessian_matches_differences_of_the_gradient(M, N, regime, seed):
    """The analytic Hessian against central differences of the analytic gradient, on the
    default sensor, one with a sensor height and distinct decays, and one of almost no height."""
    rng = np.random.default_rng(7000 + 1000 * M + 100 * N + seed + len(regime))
    x, z_hat, P_prior = configuration(rng, M, N, regime)
    h = 1e-7 if regime == "near" else 1e-5
    for sensor in (
        SENSOR,
        SensorModel(
            range_peak=20.0, range_decay=0.3, bearing_peak=40.0, bearing_decay=0.1, min_range=0.4
        ),
        SensorModel(min_range=1e-6),
    ):
        P = posterior_covariance(x, z_hat, P_prior, sensor)
        Y1, P1, pairs = posterior_terms(x, z_hat, P_prior, sensor)
        np.testing.assert_allclose(Y1, information_matrices(x, z_hat, P_prior, sensor), rtol=1e-13)
        np.testing.assert_allclose(P1, P, rtol=1e-12)
        grad, hess = posterior_trace_hessian(x, z_hat, P, sensor)
        np.testing.assert_array_equal(posterior_trace_hessian(x, z_hat, P, sensor, pairs)[1], hess)
        _, ref = posterior_trace_and_grad(x, z_hat, P_prior, sensor)
        np.testing.assert_allclose(grad, ref, rtol=1e-9, atol=1e-12 * np.abs(ref).max())
        fd = central_difference(
            lambda xx, s=sensor: posterior_trace_and_grad(xx, z_hat, P_prior, s)[1], x, h
        ).reshape(2 * M, 2 * M)
        np.testing.assert_array_equal(hess, hess.T)
        scale = np.abs(fd).max()
        assert np.abs(hess - fd).max() <= 1e-5 * scale + 1e-12


@pytest.mark.parametrize(("M", "N", "regime", "seed"), CASES[::2])
def test_information_gradient_matches_finite_differences(M, N, regime, seed):
    rng = np.random.default_rng(7 + M + 10 * N + seed)
    x, z_hat, P_prior = configuration(rng, M, N, regime)
    dY = information_gradient(x, z_hat, SENSOR)
    assert dY.shape == (M, N, 2, 2, 2)
    h = 1e-6 if regime == "near" else 1e-5
    fd = central_difference(lambda xx: information_matrices(xx, z_hat, P_prior, SENSOR), x, h)
    # fd axes (N, 2, 2, M, 2) -> (M, N, 2, 2, 2)
    assert relative_error(dY, fd.transpose(3, 0, 1, 2, 4)) < 1e-6
    # The trace gradient is the contraction -Tr(Y⁻¹ dY Y⁻¹) of this very tensor.
    Y_inv = np.linalg.inv(information_matrices(x, z_hat, P_prior, SENSOR))
    _, grad = posterior_trace_and_grad(x, z_hat, P_prior, SENSOR)
    np.testing.assert_allclose(
        -np.einsum("nab,mnbak->mk", Y_inv @ Y_inv, dY), grad, rtol=1e-10, atol=1e-14
    )


def random_symmetric(rng, shape):
    A = rng.normal(size=(*shape, 2, 2))
    return A + np.swapaxes(A, -1, -2)


@pytest.mark.parametrize(("M", "N", "regime", "seed"), CASES[::2])
def test_weighted_information_gradient_matches_finite_differences_and_the_tensor(
    M, N, regime, seed
):
    rng = np.random.default_rng(50 + M + 10 * N + seed)
    x, z_hat, _ = configuration(rng, M, N, regime)
    W = random_symmetric(rng, (N,))  # indefinite in general: any fixed weight
    grad = weighted_information_gradient(x, z_hat, W, SENSOR)
    assert grad.shape == (M, 2)
    # The gradient of Σ_j Tr(W_j I_j(x)) at fixed W ...
    h = 1e-6 if regime == "near" else 1e-5
    fd = central_difference(
        lambda xx: np.einsum("nab,nab->", W, measurement_information(xx, z_hat, SENSOR)), x, h
    )
    assert relative_error(grad, fd) < 1e-6
    # ... is the existing route: the contraction of the dense (M, N, 2, 2, 2) tensor.
    dY = information_gradient(x, z_hat, SENSOR)
    dense = np.einsum("nab,mnabk->mk", W, dY)
    np.testing.assert_allclose(grad, dense, rtol=1e-11, atol=1e-13 * np.abs(dense).max())


@pytest.mark.parametrize("seed", range(4))
def test_weighted_information_gradient_with_the_trace_weight_is_the_trace_gradient(seed):
    rng = np.random.default_rng(seed)
    x, z_hat, P_prior = configuration(rng, 3, 4, "mixed")
    batch = x + rng.normal(size=(5, 3, 2))
    Y_inv = np.linalg.inv(information_matrices(batch, z_hat, P_prior, SENSOR))  # (5, N, 2, 2)
    _, grad = posterior_trace_and_grad(batch, z_hat, P_prior, SENSOR)
    np.testing.assert_allclose(
        -weighted_information_gradient(batch, z_hat, Y_inv @ Y_inv, SENSOR), grad, rtol=1e-12
    )


def test_weighted_information_gradient_broadcasts_and_takes_the_symmetric_part():
    rng = np.random.default_rng(8)
    M, N = 3, 2
    x, z_hat, _ = configuration(rng, M, N, "mixed")
    X = x + rng.normal(size=(4, 5, M, 2))
    W = random_symmetric(rng, (5, N))  # one weight per index of the last batch axis
    got = weighted_information_gradient(X, z_hat, W, SENSOR)
    assert got.shape == (4, 5, M, 2)
    for a, b in np.ndindex(4, 5):
        one = weighted_information_gradient(X[a, b], z_hat, W[b], SENSOR)
        np.testing.assert_allclose(got[a, b], one, rtol=1e-13, atol=1e-15)
    # Leading axes of x and W broadcast either way round, and a shared W needs none.
    shared_x = [weighted_information_gradient(X[0, 0], z_hat, W[b], SENSOR) for b in range(5)]
    np.testing.assert_allclose(
        weighted_information_gradient(X[0, 0], z_hat, W, SENSOR), shared_x, rtol=1e-13, atol=1e-15
    )
    np.testing.assert_allclose(
        weighted_information_gradient(X, z_hat, W[0], SENSOR),
        weighted_information_gradient(X, z_hat, np.broadcast_to(W[0], (4, 5, N, 2, 2)), SENSOR),
        rtol=1e-13,
        atol=1e-15,
    )
    # Only the symmetric part of W enters: ∂I/∂x is symmetric.
    K = rng.normal(size=(N, 2, 2))
    skew = K - np.swapaxes(K, -1, -2)
    np.testing.assert_allclose(
        weighted_information_gradient(x, z_hat, W[0] + skew, SENSOR),
        weighted_information_gradient(x, z_hat, W[0], SENSOR),
        rtol=1e-13,
        atol=1e-15,
    )
    with pytest.raises(SettingsError, match="W"):
        weighted_information_gradient(x, z_hat, np.zeros((N + 1, 2, 2)), SENSOR)
    with pytest.raises(SettingsError, match="W"):
        weighted_information_gradient(x, z_hat, np.zeros((2, 2)), SENSOR)


@pytest.mark.parametrize("m", [MIN_RANGE, 0.3, 2.0])
def test_measurement_information_is_stacked_HtRinvH(m):
    """The planner's information is Hᵀ R⁻¹ H of the filter's Jacobians and noise."""
    rng = np.random.default_rng(3)
    sensor = SensorModel(min_range=m)
    x, z_hat = rng.uniform(-4, 4, size=(3, 2)), rng.uniform(-4, 4, size=(2, 2))
    x[1] = z_hat[0] + [0.1 * m, -0.05 * m]  # one robot near the nadir of a target
    h_d, h_theta, _ = measurement_jacobians(x, z_hat, m)
    r_d, r_theta = measurement_noise(x, z_hat, sensor)
    for j in range(2):
        H = np.vstack([np.vstack([h_d[i, j], h_theta[i, j]]) for i in range(3)])
        R_inv = np.diag(np.column_stack([r_d[:, j], r_theta[:, j]]).ravel())
        np.testing.assert_allclose(
            measurement_information(x, z_hat, sensor)[j], H.T @ R_inv @ H, rtol=1e-12
        )
    # Unguarded eigenvalues: R_d⁻¹ along p, R_θ⁻¹/d² across it.
    p = np.array([3.0, 4.0])
    info = measurement_information(p[None], np.zeros((1, 2)), SensorModel(min_range=1e-12))[0]
    u, v = p / 5, np.array([-4.0, 3.0]) / 5
    assert u @ info @ u == pytest.approx(15 * np.exp(-1.0), rel=1e-12)
    assert v @ info @ v == pytest.approx(15 * np.exp(-1.0) / 25, rel=1e-12)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("m", [0.0, MIN_RANGE, 0.3])
def test_jacobians_match_measurement_functions(seed, m):
    """H is the exact derivative of the simulated measurement function, at any height."""
    rng = np.random.default_rng(seed)
    x, z = rng.uniform(-5, 5, size=(3, 2)), rng.uniform(-5, 5, size=(4, 2))
    x[0] = z[1] + [0.2, 0.1]  # close in, where the azimuth bends fastest
    h_d, h_theta, d = measurement_jacobians(x, z, min_range=m)
    h = 1e-6
    for j in range(4):
        for k in range(2):
            e = np.zeros_like(z)
            e[j, k] = h
            diff = range_bearing(x, z + e, m)[:, j] - range_bearing(x, z - e, m)[:, j]
            diff[:, 1] = wrap_angle(diff[:, 1])
            # Central differences: error ~h²·(third derivative) ≤ 1e-12/ρ³ here.
            np.testing.assert_allclose(diff[:, 0] / (2 * h), h_d[:, j, k], atol=1e-8)
            np.testing.assert_allclose(diff[:, 1] / (2 * h), h_theta[:, j, k], atol=1e-8)
    delta = z[None] - x[:, None]
    np.testing.assert_allclose(d, np.sqrt((delta**2).sum(-1) + m * m), rtol=1e-14)
    np.testing.assert_allclose(range_bearing(x, z, m)[..., 0], d, rtol=1e-14)
    np.testing.assert_allclose(
        range_bearing(x, z, m)[..., 1], np.arctan2(delta[..., 1], delta[..., 0]), rtol=1e-14
    )
    # The planar sensor (m = 0) is the paper's: h_d = -p/ρ, h_θ = J p/ρ².
    if m == 0.0:
        rho = np.hypot(*np.moveaxis(delta, -1, 0))
        np.testing.assert_allclose(np.linalg.norm(h_d, axis=-1), 1.0, rtol=1e-14)
        np.testing.assert_allclose(np.linalg.norm(h_theta, axis=-1), 1 / rho, rtol=1e-14)


def test_trace_monotone_in_distance_for_a_lone_robot():
    rng = np.random.default_rng(11)
    # Strictly increasing for d above ~(2m²/λ_d)^(1/3) ≈ 0.02 (see the guard in sensing.py).
    distances = np.geomspace(0.05, 40.0, 400)
    for _ in range(10):
        z_hat = rng.uniform(-3, 3, size=(1, 2))
        P_prior = predict_covariance(random_spd(rng, 1), 0.05)
        angle = rng.uniform(0, 2 * np.pi)
        u = np.array([np.cos(angle), np.sin(angle)])
        x = z_hat[0] + distances[:, None, None] * u  # batch (400, M=1, 2)
        trace = posterior_trace(x, z_hat, P_prior, SENSOR)
        assert trace.shape == distances.shape
        assert np.all(np.diff(trace) > 0)
        _, grad = posterior_trace_and_grad(x, z_hat, P_prior, SENSOR)
        assert np.all(grad[:, 0] @ u > 0)  # moving away along the ray increases the trace
        t5, t1 = (posterior_trace(z_hat + r * u, z_hat, P_prior, SENSOR) for r in (5.0, 1.0))
        assert t1 < t5 < np.trace(P_prior[0])


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    M=st.integers(1, 4),
    N=st.integers(1, 3),
)
def test_another_robot_never_increases_the_trace(seed, M, N):
    rng = np.random.default_rng(seed)
    x, z_hat, P_prior = configuration(rng, M + 1, N, "mixed")
    full = posterior_trace(x, z_hat, P_prior, SENSOR)
    assert full <= posterior_trace(x[:M], z_hat, P_prior, SENSOR) * (1 + 1e-12)
    Y = information_matrices(x, z_hat, P_prior, SENSOR)
    assert np.all(np.linalg.eigvalsh(Y - np.linalg.inv(P_prior)) >= -1e-9 * np.abs(Y).max())


def test_batched_trace_equals_single_evaluations():
    rng = np.random.default_rng(5)
    x, z_hat, P_prior = configuration(rng, 3, 2, "mixed")
    batch = x + rng.normal(size=(4, 5, 3, 2))
    values, grads = posterior_trace_and_grad(batch, z_hat, P_prior, SENSOR)
    assert values.shape == (4, 5) and grads.shape == (4, 5, 3, 2)
    for idx in np.ndindex(4, 5):
        value, grad = posterior_trace_and_grad(batch[idx], z_hat, P_prior, SENSOR)
        assert posterior_trace(batch, z_hat, P_prior, SENSOR)[idx] == pytest.approx(value)
        assert values[idx] == pytest.approx(value, rel=1e-14)
        np.testing.assert_allclose(grads[idx], grad, rtol=1e-13)


# Inside the guard the trace falls from the prior value at p = 0 to the bearing-saturated one
# within ‖p‖ ~ m²·sqrt(λ(Y⁻)/a_θ) ≈ 3e-7, so the difference step must be far below that
# (at p = 0 itself the term is even in p, so any step works there).
@pytest.mark.parametrize(("d", "h"), [(0.0, 1e-4), (1e-9, 1e-11), (1e-4, 1e-8), (MIN_RANGE, 1e-8)])
def test_finite_on_top_of_a_target(d, h):
    z_hat = np.array([[1.0, -2.0], [4.0, 0.5]])
    x = np.array([z_hat[0] + [d, 0.0], [0.0, 0.0]])
    P_prior = predict_covariance(np.stack([np.eye(2)] * 2), 0.05)
    value, grad = posterior_trace_and_grad(x, z_hat, P_prior, SENSOR)
    dY = information_gradient(x, z_hat, SENSOR)
    assert np.isfinite(value) and np.all(np.isfinite(grad)) and np.all(np.isfinite(dY))
    assert np.all(np.isfinite(weighted_information_gradient(x, z_hat, P_prior, SENSOR)))
    fd = central_difference(lambda xx: posterior_trace(xx, z_hat, P_prior, SENSOR), x, h)
    np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-6 * np.abs(grad).max())
    if d == 0.0:  # every term of ∂I/∂p carries a factor p
        assert np.all(dY[0, 0] == 0.0)
        # A lone robot exactly on the target adds no information (documented guard).
        lone = posterior_trace(x[:1], z_hat[:1], P_prior[:1], SENSOR)
        assert lone == pytest.approx(np.trace(P_prior[0]), rel=1e-12)


def test_noise_information_and_measurement_noise():
    sensor = SensorModel(range_peak=20.0, range_decay=0.3, bearing_peak=40.0, bearing_decay=0.1)
    r_d, r_theta = noise_information(np.array([0.0, 2.0]), sensor)
    np.testing.assert_allclose(r_d, [20.0, 20.0 * np.exp(-0.6)])
    np.testing.assert_allclose(r_theta, [40.0, 40.0 * np.exp(-0.2)])
    high = SensorModel(range_peak=20.0, bearing_peak=40.0, min_range=4.0)
    r_d, r_az = measurement_noise(np.zeros((1, 2)), np.array([[3.0, 0.0], [0.0, 0.0]]), high)
    # Range 5 (3-D) for the first target; the second is at the nadir: no azimuth information.
    np.testing.assert_allclose(r_d, [[20.0 * np.exp(-1.0), 20.0 * np.exp(-0.8)]], rtol=1e-14)
    np.testing.assert_allclose(r_az, [[40.0 * np.exp(-1.0) * (3 / 5) ** 4, 0.0]], rtol=1e-14)


def test_wrap_angle_range():
    a = np.array([-np.pi, np.pi, 3 * np.pi, -3 * np.pi + 1e-3, 0.5, 7.0])
    w = wrap_angle(a)
    assert np.all((w > -np.pi) & (w <= np.pi))
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)
    np.testing.assert_allclose(w[:2], [np.pi, np.pi])


@pytest.mark.parametrize("seed", range(5))
def test_information_form_equals_kalman_gain_form(seed):
    rng = np.random.default_rng(seed)
    M, N = rng.integers(1, 5), rng.integers(1, 4)
    x, z_true = rng.uniform(-5, 5, size=(M, 2)), rng.uniform(-5, 5, size=(N, 2))
    P_prior = random_spd(rng, N, 0.3)
    z_hat = z_true + rng.normal(size=(N, 2)) * 0.3
    y = measure(x, z_true, SENSOR, rng)
    z_k, P_k = ekf_update(z_hat, P_prior, x, y, SENSOR)
    z_i, P_i = ekf_update_information(z_hat, P_prior, x, y, SENSOR)
    np.testing.assert_allclose(P_k, P_i, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(z_k, z_i, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(P_k, np.swapaxes(P_k, -1, -2), atol=0)
    # (I - K H) P⁻ with the Jacobian at the predicted estimate, built here independently.
    for j in range(N):
        delta = z_hat[j] - x
        rho2 = (delta**2).sum(-1)
        d = np.sqrt(rho2 + MIN_RANGE**2)  # the 3-D range of the default sensor height
        H = np.hstack(
            [delta / d[:, None], np.column_stack([-delta[:, 1], delta[:, 0]]) / rho2[:, None]]
        )
        H = H.reshape(2 * M, 2)
        variance = (
            np.column_stack([np.ones(M), (d * d / rho2) ** 2]) / (15 * np.exp(-0.2 * d))[:, None]
        )
        K = P_prior[j] @ H.T @ np.linalg.inv(H @ P_prior[j] @ H.T + np.diag(variance.ravel()))
        np.testing.assert_allclose(P_i[j], (np.eye(2) - K @ H) @ P_prior[j], rtol=1e-10, atol=1e-12)
    # Trace the planner predicts equals the trace the filter produces.
    assert posterior_trace(x, z_hat, P_prior, SENSOR) == pytest.approx(
        np.trace(P_k, axis1=1, axis2=2).sum(), rel=1e-12
    )


def test_ekf_is_consistent_on_static_targets():
    """NEES of 200 independent static targets tracked by 2 robots averages to about 2."""
    rng = np.random.default_rng(2024)
    runs, steps = 200, 15
    x = np.array([[-2.0, 0.0], [0.0, 2.5]])
    z_true = rng.uniform(-1, 1, size=(runs, 2))  # targets are independent: one run each
    P = np.stack([0.25 * np.eye(2)] * runs)
    z_hat = z_true + rng.normal(size=(runs, 2)) * 0.5
    nees = []
    for _ in range(steps):
        z_hat, P = ekf_predict(z_hat, P, 0.0)
        z_hat, P = ekf_update(z_hat, P, x, measure(x, z_true, SENSOR, rng), SENSOR)
        e = z_true - z_hat
        nees.append(np.einsum("na,nab,nb->n", e, np.linalg.inv(P), e))
    nees = np.array(nees)
    # Mean of 200 χ²₂ values: mean 2, std 0.14; a loose bound for the EKF's small bias.
    assert 1.6 < nees[-1].mean() < 2.5
    assert 1.6 < nees.mean() < 2.5
    # Whitened errors have zero mean.
    L = np.linalg.cholesky(np.linalg.inv(P))
    white = np.einsum("nba,nb->na", L, z_true - z_hat)
    assert np.all(np.abs(white.mean(0)) < 4 / np.sqrt(runs))


def test_predict_covariance_and_mean():
    rng = np.random.default_rng(9)
    P = random_spd(rng, 3)
    A = np.array([[np.cos(0.3), -np.sin(0.3)], [np.sin(0.3), np.cos(0.3)]])
    Q3 = random_spd(rng, 3, 0.1)
    for Q, Q_full in ((0.05, 0.05 * np.eye(2)), (Q3[0], Q3[0]), (Q3, Q3)):
        np.testing.assert_allclose(predict_covariance(P, Q), P + Q_full, rtol=1e-15)
        np.testing.assert_allclose(predict_covariance(P, Q, A), A @ P @ A.T + Q_full, rtol=1e-13)
    z = rng.normal(size=(3, 2))
    z_new, P_new = ekf_predict(z, P, 0.05, A)
    np.testing.assert_allclose(z_new, z @ A.T)
    np.testing.assert_allclose(P_new, A @ P @ A.T + 0.05 * np.eye(2), rtol=1e-13)
    z_new, _ = ekf_predict(z, P, 0.05)
    np.testing.assert_array_equal(z_new, z)
    with pytest.raises(SettingsError, match="Q"):
        predict_covariance(P, -0.1)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("range_peak", 0.0),
        ("bearing_peak", -1.0),
        ("range_decay", -0.1),
        ("bearing_decay", float("nan")),
        ("range_peak", float("inf")),
        ("min_range", 0.0),
        ("bearing_peak", "15"),
        ("range_decay", True),
    ],
)
def test_sensor_model_validation_names_the_field(field, value):
    with pytest.raises(SettingsError, match=f"SensorModel.{field}") as info:
        SensorModel(**{field: value})
    assert info.value.field == f"SensorModel.{field}"
    SensorModel(range_decay=0.0, bearing_decay=0.0, min_range=1e-6)  # valid edge values


def test_bad_shapes_and_covariances_are_rejected():
    with pytest.raises(SettingsError, match="x"):
        posterior_trace(np.zeros(3), np.zeros((1, 2)), np.eye(2)[None], SENSOR)
    with pytest.raises(SettingsError, match="P"):
        posterior_trace(np.zeros((1, 2)), np.ones((1, 2)), -np.eye(2)[None], SENSOR)
    with pytest.raises(SettingsError, match="z_hat"):
        as_points("z_hat", np.zeros((2, 3)))
    with pytest.raises(SettingsError, match="min_range"):
        range_bearing(np.zeros((1, 2)), np.ones((1, 2)), -1.0)


def test_bearing_wraps_across_the_branch_cut():
    """A target straight behind the robot (θ ≈ π): measurements and innovations wrap."""
    x, z = np.array([[0.0, 0.0]]), np.array([[-3.0, 1e-3]])
    y = measure(x, z, SENSOR, np.random.default_rng(4))
    ys = np.stack([measure(x, z, SENSOR, np.random.default_rng(s))[0, 0, 1] for s in range(200)])
    assert np.all((ys > -np.pi) & (ys <= np.pi)) and np.any(ys < 0) and np.any(ys > 0)
    P_prior = 0.1 * np.eye(2)[None]
    z_hat = np.array([[-3.0, -1e-3]])  # predicted bearing ≈ -π, measured ≈ +π
    y = np.array([[[3.0, np.pi - 1e-3 / 3]]])
    for update in (ekf_update, ekf_update_information):
        z_new, _ = update(z_hat, P_prior, x, y, SENSOR)
        assert np.linalg.norm(z_new - z_hat) < 1e-2  # a 2π innovation would move it by ~1
        shifted = y.copy()
        shifted[..., 1] -= 2 * np.pi
        np.testing.assert_allclose(update(z_hat, P_prior, x, shifted, SENSOR)[0], z_new)
