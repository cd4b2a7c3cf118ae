"""The closed loop's filter: one measurement model, its noise, the iterated update, and
consistency (NEES) in closed loop with the paper-baseline planner.

NEES = eᵀP⁻¹e of each target estimate is χ²₂ (mean 2) for a consistent filter. Over ``n``
values of one run the values are correlated in time, so the tests count ``n/τ`` independent
ones, with τ = 10 steps: the estimate error forgets its past within a few steps (the gain of
each update is 0.4-0.8 in these runs, so an error decays by a factor ≤ 0.6 per step), and
counting fewer independent values only widens the interval. With ``n_eff`` of them, their
mean is ``χ²_{2 n_eff} / n_eff``, whose 0.05 %/99.95 % quantiles give the interval.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy import stats

import scp_dzone as sd
from scp_dzone.errors import SettingsError
from scp_dzone.loop.planner import next_positions
from scp_dzone.maths import ekf
from scp_dzone.maths.sensing import (
    SensorModel,
    information_matrices,
    measurement_jacobians,
    measurement_noise,
    posterior_covariance,
    range_bearing,
)

ONE = Path(__file__).parents[1] / "fixtures" / "one_robot_one_target.toml"
BUILTINS = tuple(sd.builtin_scenarios())
#: Steps over which NEES values are counted as one independent value (module docstring).
TAU = 10
CHI2_5PCT = stats.chi2.ppf(0.95, 2)  # 5.99


class ZeroNoise:
    """A generator stand-in that draws zero noise (the measurement is then h(z) itself)."""

    def standard_normal(self, shape):
        return np.zeros(shape)


def nees_interval(n_eff: float, alpha: float = 1e-3) -> tuple[float, float]:
    """Interval of the mean of ``n_eff`` independent χ²₂ values, probability 1 - alpha."""
    lo, hi = stats.chi2.ppf([alpha / 2, 1 - alpha / 2], 2 * n_eff)
    return lo / n_eff, hi / n_eff


def frame_nees(targets) -> tuple[np.ndarray, np.ndarray]:
    """NEES and error norm of every executed step × target of a targets frame."""
    t = targets[targets["step"] > 0]
    e = np.column_stack([t["x"] - t["x_hat"], t["y"] - t["y_hat"]])
    P = np.stack(
        [np.column_stack([t["P_xx"], t["P_xy"]]), np.column_stack([t["P_xy"], t["P_yy"]])],
        axis=-2,
    )
    return ekf.nees(e, P), np.linalg.norm(e, axis=1)


def random_walk_loop(scenario, steps: int, seed: int) -> np.ndarray:
    """The closed loop of :func:`scp_dzone.loop.simulate` with targets that follow the filter's
    own model, a random walk with Q from ``z_0 ~ N(z0_hat, P_0)``; returns the NEES values."""
    sc = sd.load_scenario(scenario)
    rng_truth, rng_meas = map(np.random.default_rng, np.random.SeedSequence(seed).spawn(2))
    planner = sd.Planner(sc, "paper-baseline")
    q, p0 = sc.estimator.process_noise, sc.estimator.initial_cov
    x = np.array(sc.robots.start, dtype=float)
    z_hat = np.stack([np.asarray(tg.z0_hat, dtype=float) for tg in sc.targets])
    P = np.repeat(p0 * np.eye(2)[None], sc.N, axis=0)
    z = z_hat + np.sqrt(p0) * rng_truth.standard_normal(z_hat.shape)
    out = []
    for _ in range(steps):
        x = next_positions(sc, x, planner.plan(x, z_hat, P).u)
        z = z + np.sqrt(q) * rng_truth.standard_normal(z.shape)
        z_hat, P_prior = ekf.ekf_predict(z_hat, P, q)
        y = ekf.measure(x, z, sc.sensor, rng_meas)
        z_hat, P = ekf.iekf_update(z_hat, P_prior, x, y, sc.sensor)
        out.append(ekf.nees(z - z_hat, P))
    return np.concatenate(out)


def configuration(seed: int, M: int = 3, N: int = 2, m: float = 0.3):
    rng = np.random.default_rng(seed)
    x = rng.uniform(-2, 2, size=(M, 2))
    z = rng.uniform(-2, 2, size=(N, 2))
    x[0] = z[0] + rng.normal(scale=0.3, size=2)  # one robot close to a target
    return rng, x, z, SensorModel(min_range=m)


# ----------------------------------------------------------------------- the model


@pytest.mark.parametrize("m", [1e-3, 0.3, 1.5])
@pytest.mark.parametrize("seed", range(3))
def test_measured_and_predicted_measurement_are_one_function(seed, m):
    """Zero noise: the innovation at the true state is exactly zero, so every update leaves
    a true estimate where it is."""
    _, x, z, sensor = configuration(seed, m=m)
    y = ekf.measure(x, z, sensor, ZeroNoise())
    np.testing.assert_array_equal(y, range_bearing(x, z, m))
    np.testing.assert_array_equal(ekf.innovation(x, z, y, sensor), 0.0)
    P = np.repeat(0.2 * np.eye(2)[None], len(z), axis=0)
    for update in (ekf.ekf_update, ekf.ekf_update_information, ekf.iekf_update):
        z_new, P_new = update(z, P, x, y, sensor)
        np.testing.assert_array_equal(z_new, z)
        np.testing.assert_allclose(P_new, posterior_covariance(x, z, P, sensor), rtol=1e-10)


@pytest.mark.parametrize(("rho", "m"), [(0.2, 0.3), (0.7, 0.3), (3.0, 0.3), (0.5, 1e-3)])
def test_noise_statistics_match_the_model(rho, m):
    """Monte Carlo: the simulated errors have the model's mean 0 and variances 1/R⁻¹."""
    n = 40_000
    sensor = SensorModel(range_peak=20.0, range_decay=0.3, bearing_peak=40.0, min_range=m)
    x = np.zeros((1, 2))
    z = np.array([[rho * np.cos(2.5), rho * np.sin(2.5)]])
    y = ekf.measure(x, np.repeat(z, n, axis=0), sensor, np.random.default_rng(7))[0]
    err = ekf.innovation(x, np.repeat(z, n, axis=0), y[None], sensor)[0]
    variance = 1.0 / np.concatenate(measurement_noise(x, z, sensor), axis=None)
    # The wrapped azimuth keeps the Gaussian's moments while its std is well below π.
    assert np.sqrt(variance[1]) < 0.7
    assert np.all(np.abs(err.mean(0)) < 4.5 * np.sqrt(variance / n))
    # Sample variance: relative standard error √(2/(n-1)) = 0.7 %, bound at 4.5 of them.
    np.testing.assert_allclose(err.var(0), variance, rtol=4.5 * np.sqrt(2 / (n - 1)))
    assert abs(np.corrcoef(err.T)[0, 1]) < 4.5 / np.sqrt(n)


def test_azimuth_at_the_nadir_is_uniform_and_carries_no_information():
    n = 20_000
    sensor = SensorModel(min_range=0.3)
    x, z = np.zeros((1, 2)), np.zeros((n, 2))
    y = ekf.measure(x, z, sensor, np.random.default_rng(3))[0]
    assert np.all(np.isfinite(y))
    assert np.all(np.abs(y[:, 0].mean() - 0.3) < 4.5 / np.sqrt(15 * np.exp(-0.06) * n))
    # Uniform on the circle: E[cos] = E[sin] = 0, standard error 1/√(2n).
    assert np.all(np.abs([np.cos(y[:, 1]).mean(), np.sin(y[:, 1]).mean()]) < 4.5 / np.sqrt(2 * n))
    h_d, h_theta, _ = measurement_jacobians(x, z[:1], 0.3)
    assert np.all(h_d == 0) and np.all(h_theta == 0)
    assert measurement_noise(x, z[:1], sensor)[1][0, 0] == 0.0


@pytest.mark.parametrize("seed", range(6))
def test_nees_helper(seed):
    rng = np.random.default_rng(seed)
    L = rng.normal(size=(5000, 2, 2))
    P = L @ np.swapaxes(L, -1, -2) + 0.1 * np.eye(2)
    e = np.einsum("nab,nb->na", np.linalg.cholesky(P), rng.standard_normal((5000, 2)))
    values = ekf.nees(e, P)
    np.testing.assert_allclose(values, np.einsum("na,nab,nb->n", e, np.linalg.inv(P), e))
    # Mean of 5000 χ²₂ values: standard error 2/√5000 = 0.028.
    assert abs(values.mean() - 2.0) < 4.5 * 2 / np.sqrt(5000)


# ----------------------------------------------------------------------- the iterated update


@pytest.mark.parametrize("seed", range(12))
def test_iterated_update_never_raises_the_posterior_cost(seed):
    """The iterated estimate is at least as probable a posteriori as the prior estimate and
    as the single-linearisation EKF's, and its covariance is Y⁻¹ at the estimate."""
    rng, x, z_true, sensor = configuration(seed)
    P_prior = np.repeat(0.15 * np.eye(2)[None], len(z_true), axis=0)
    z_prior = z_true + rng.normal(scale=0.35, size=z_true.shape)
    y = ekf.measure(x, z_true, sensor, rng)
    z, P = ekf.iekf_update(z_prior, P_prior, x, y, sensor, max_iterations=200, tol=1e-12)
    z_ekf, _ = ekf.ekf_update_information(z_prior, P_prior, x, y, sensor)
    cost = ekf.neg_log_posterior(z, z_prior, P_prior, x, y, sensor)
    for other in (z_prior, z_ekf):
        assert np.all(cost <= ekf.neg_log_posterior(other, z_prior, P_prior, x, y, sensor))
    np.testing.assert_allclose(P, np.linalg.inv(information_matrices(x, z, P_prior, sensor)))


@pytest.mark.parametrize("seed", range(12))
def test_line_search_takes_the_step_halving_one_target_at_a_time_would(seed):
    """Each target's α is the first of 1, ½, ¼, … whose posterior cost is not above the
    current one (0 when none of 30 is), and the cost returned is the cost there."""
    rng, x, z_true, sensor = configuration(seed, N=4)
    P_prior = np.repeat(0.15 * np.eye(2)[None], len(z_true), axis=0)
    z_prior = z_true + rng.normal(scale=0.35, size=z_true.shape)
    y = ekf.measure(x, z_true, sensor, rng)
    z = z_prior + rng.normal(scale=0.05, size=z_true.shape)
    step = rng.normal(scale=0.3, size=z_true.shape)
    cost = ekf.neg_log_posterior(z, z_prior, P_prior, x, y, sensor)
    step[0] = 0.0  # a target that no longer moves keeps α = 1
    for a in range(2):  # one moved uphill (the cost's gradient): no halving decreases it
        dz = np.zeros_like(z)
        dz[1, a] = 1e-6
        up = ekf.neg_log_posterior(z + dz, z_prior, P_prior, x, y, sensor)
        down = ekf.neg_log_posterior(z - dz, z_prior, P_prior, x, y, sensor)
        step[1, a] = (up[1] - down[1]) / 2e-6
    Y_prior = np.linalg.inv(P_prior)
    alpha, trial = ekf._halved_steps(x, z, step, y, sensor, z_prior, Y_prior, cost)
    assert alpha[0] == 1.0 and alpha[1] == 0.0 and trial[1] == cost[1]
    for j in range(len(z)):
        expected, at = 0.0, cost[j]
        for k in range(30):
            zj = z.copy()
            zj[j] += 0.5**k * step[j]
            c = ekf.neg_log_posterior(zj, z_prior, P_prior, x, y, sensor)[j]
            if c <= cost[j]:
                expected, at = 0.5**k, c
                break
        assert alpha[j] == expected and trial[j] == at, j


def test_iterated_update_reaches_the_map_of_a_linear_gaussian_posterior():
    """A far target seen by a far robot: the posterior is Gaussian to first order, so the
    iterated estimate is the Kalman one and the posterior cost is stationary there."""
    sensor = SensorModel(range_decay=0.0, bearing_decay=0.0, min_range=1e-3)
    x = np.array([[0.0, 0.0]])
    z_true = np.array([[30.0, 40.0]])
    P_prior = 0.01 * np.eye(2)[None]
    z_prior = z_true + 0.05
    y = ekf.measure(x, z_true, sensor, np.random.default_rng(1))
    z, _ = ekf.iekf_update(z_prior, P_prior, x, y, sensor, max_iterations=100, tol=1e-13)
    h = 1e-6
    grad = [
        (
            ekf.neg_log_posterior(z + h * e, z_prior, P_prior, x, y, sensor)
            - ekf.neg_log_posterior(z - h * e, z_prior, P_prior, x, y, sensor)
        )[0]
        / (2 * h)
        for e in np.eye(2)[:, None, :]
    ]
    # The noise weights change by O(1/d) over the posterior here: a residual gradient of
    # that order relative to the prior term's scale ‖(P⁻)⁻¹‖·0.05 = 5.
    assert np.linalg.norm(grad) < 5 * 0.05
    np.testing.assert_allclose(z, ekf.ekf_update(z_prior, P_prior, x, y, sensor)[0], atol=1e-3)


def test_iterated_update_settings_are_validated():
    _, x, z, sensor = configuration(0)
    P = np.repeat(np.eye(2)[None], len(z), axis=0)
    y = ekf.measure(x, z, sensor, ZeroNoise())
    for key, value in (("max_iterations", 0), ("max_iterations", 2.5), ("tol", 0.0)):
        with pytest.raises(SettingsError, match=key):
            ekf.iekf_update(z, P, x, y, sensor, **{key: value})


# ----------------------------------------------------------------------- closed loop


def test_closed_loop_is_consistent_when_targets_follow_the_filter_model():
    """Targets that follow the random walk the filter assumes: mean NEES is 2 within the χ²
    interval (module docstring), 5 seeds × 60 steps of one robot tracking one target."""
    seeds, steps = 5, 60
    values = np.concatenate([random_walk_loop(ONE, steps, s) for s in range(seeds)])
    lo, hi = nees_interval(seeds * steps / TAU)
    assert lo < values.mean() < hi, (values.mean(), lo, hi)
    # Share above the χ²₂ 95 % point: 5 %, binomial over n_eff values, generous 3σ bound.
    n_eff = seeds * steps / TAU
    assert np.mean(values > CHI2_5PCT) < 0.05 + 3 * np.sqrt(0.05 * 0.95 / n_eff)


@pytest.mark.parametrize("scenario", [ONE, "paper-comm-1"])
def test_closed_loop_is_not_overconfident(scenario):
    """The simulator's runs (deterministic target paths), 3 seeds × 40 steps: mean NEES in the
    χ² interval around 2. The random-walk Q overstates these paths, so the filter is
    conservative (mean below 2) but well inside the interval."""
    seeds, steps = 3, 40
    values = np.concatenate(
        [frame_nees(sd.simulate(scenario, steps=steps, seed=s).targets)[0] for s in range(seeds)]
    )
    lo, hi = nees_interval(seeds * steps / TAU)
    assert lo < values.mean() < hi, (values.mean(), lo, hi)


SLOW_SCENARIOS = (ONE, *BUILTINS)


@pytest.mark.slow
@pytest.mark.parametrize("scenario", SLOW_SCENARIOS, ids=lambda s: Path(str(s)).stem)
def test_consistency_on_every_scenario(scenario):
    """10 seeds × 60 steps of paper-baseline on every built-in and on one robot tracking one
    target (about 2 minutes for all on 2 cores). Targets that follow the filter's random walk:
    the consistency bounds, mean NEES in [1.6, 2.6] and share above 5.99 ≤ 0.08. Targets on the
    scenario's own paths, which the random walk Q = 0.05 overstates: never overconfident
    (mean NEES ≤ 2.6, share above 5.99 ≤ 0.08), and conservative within the bound below."""
    seeds, steps = range(10), 60
    paths = np.concatenate(
        [frame_nees(sd.simulate(scenario, steps=steps, seed=s).targets)[0] for s in seeds]
    )
    assert paths.mean() <= 2.6 and np.mean(paths > CHI2_5PCT) <= 0.08
    # When the true motion is smaller than Q says, a filter of gain K has mean NEES
    # 2/(2 - K) ≥ 1 (scalar steady state, no bias): below 2, but never below 1.
    assert paths.mean() >= 1.0
    walk = np.concatenate([random_walk_loop(scenario, steps, s) for s in seeds])
    assert 1.6 <= walk.mean() <= 2.6 and np.mean(walk > CHI2_5PCT) <= 0.08


def test_a_robot_too_far_to_sense_leaves_the_prediction_standing():
    """At kilometres R⁻¹ = a·e^{-λd} underflows to 0: the measurement carries no information,
    so the update must return the prediction (not NaN from 0·∞)."""
    sc = sd.parse_scenario(
        {
            "dt": 0.75,
            "steps": 2,
            "robots": {"start": [[3800.0, 0.0]]},
            "targets": [
                {"start": [0.0, 0.0], "motion": "constant-velocity", "velocity": [0.0, 0.0]}
            ],
        }
    )
    run = sd.simulate(sc, steps=2)
    t = run.targets
    q = sc.estimator.process_noise
    assert np.all(np.isfinite(t[["x_hat", "y_hat", "P_xx", "P_xy", "P_yy"]].to_numpy()))
    np.testing.assert_array_equal(t["x_hat"], 0.0)
    np.testing.assert_allclose(t["P_xx"], sc.estimator.initial_cov + q * t["step"], rtol=1e-12)
