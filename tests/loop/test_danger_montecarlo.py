"""End-to-end Monte Carlo check of the chance constraints in the closed loop.

(a) ``danger = "observe"``: the trajectory does not depend on the draw of the sources, so
over many source seeds the frequency of ``inside_<zone>`` at step k estimates the exact
probability at step k. The planner therefore runs once; the draws of that one trajectory
are then vectorised over the source stream with the simulator's own functions
(:func:`scp_dzone.loop.danger.source_path`, :func:`~scp_dzone.loop.danger.zone_events`), which the
test first checks against the simulator's recorded columns. Each step × robot × zone count
is Binomial(n, p) with p the exact probability (sensing: eq. integral_prob_typeI; comm: the
jamming disk of radius δ₂·c_i, c_i over the teammates within range). The counts of one
seed are correlated across steps, so the family of tests is corrected by Bonferroni: each
count must lie in the exact binomial acceptance region of level 0.01 / (number of tests),
and then the whole family holds with probability ≥ 99 % whatever the correlation.

(b) ``danger = "realised"``: until the first event the run is the observed run (same
plans, same measurements), so for every source seed the first failure step is the first
step at which the observed trajectory is hit, exactly, and the trajectories coincide up to
it. The slow test adds the check in distribution: the empirical distribution of the
realised first failure step over seeds 0…n−1 against the observe distribution from
disjoint seeds, with the two-sample Dvoretzky–Kiefer–Wolfowitz band (valid for any,
also discrete, distribution; α = 0.01 split between the two samples).

Quick sizes run in the default suite; full sizes are marked slow.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.stats import binom

import scp_dzone as sd
from scp_dzone import risk
from scp_dzone.loop import danger
from scp_dzone.maths import kernels
from scp_dzone.scenario.model import SOURCE_MODES

ALPHA = 0.01


def observed(name: str, formulation: str, steps: int) -> sd.SimulationResult:
    sc = sd.load_scenario(name)
    sc = sc.replace(simulation=dataclasses.replace(sc.simulation, danger="observe"))
    return sd.simulate(sc, formulation, steps=steps, source_seed=0)


def positions(run: sd.SimulationResult) -> np.ndarray:
    r = run.robots.sort_values(["step", "robot"])
    return r[["x", "y"]].to_numpy(dtype=float).reshape(-1, run.scenario.M, 2)


def exact_probability(sc: sd.Scenario, X: np.ndarray) -> np.ndarray:
    """P(hit) per step × robot × zone (T + 1, M, Z), in :func:`danger.zone_names` order."""
    cols = [risk.sensing_probability(X, z.mean, z.cov, z.radius) for z in sc.sensing_zones]
    if sc.comm_zones:
        c = kernels.neighbour_radius(X, sc.robots.comm_range)
        for z in sc.comm_zones:
            rad = z.delta * np.where(c > 0, c, 1.0)
            p = risk.disk_probability(np.asarray(z.mean) - X, np.asarray(z.cov), rad)
            cols.append(np.where(c > 0, p, 0.0))  # no teammate in range: nothing to jam
    return np.stack(cols, axis=-1)


def hits(sc: sd.Scenario, X: np.ndarray, seeds, source: str) -> np.ndarray:
    """inside (n, T + 1, M, Z) of the trajectory X for each source seed."""
    T = len(X) - 1
    src = np.stack([danger.source_path(sc, s, T, source=source) for s in seeds])
    return danger.zone_events(sc, X[None], src)


def recorded_hits(run: sd.SimulationResult) -> np.ndarray:
    r = run.robots.sort_values(["step", "robot"])
    cols = [f"inside_{z}" for z in danger.zone_names(run.scenario)]
    return r[cols].to_numpy().reshape(-1, run.scenario.M, len(cols))


def check_frequencies(run: sd.SimulationResult, n: int, source: str, p=None) -> int:
    """Assert (a) for ``n`` source seeds (against ``p``, default the exact probability);
    returns the number of non-trivial tests."""
    sc, X = run.scenario, positions(run)
    count = hits(sc, X, range(n), source).sum(axis=0)  # (T + 1, M, Z)
    p = np.clip(exact_probability(sc, X) if p is None else p, 0.0, 1.0)
    level = ALPHA / p.size  # Bonferroni over steps × robots × zones
    lo, hi = binom.ppf(level / 2, n, p), binom.isf(level / 2, n, p)
    bad = np.argwhere((count < lo) | (count > hi))
    assert not len(bad), [(tuple(b), int(count[tuple(b)]), float(p[tuple(b)])) for b in bad]
    return int(((p > 1e-3) & (p < 1 - 1e-3)).sum())


@pytest.fixture(scope="module")
def mixed_run() -> sd.SimulationResult:
    return observed("paper-mixed", "paper-baseline", 30)


@pytest.fixture(scope="module")
def comm_run() -> sd.SimulationResult:
    """Risk-neutral on a comm setting: robots do get jammed (risk-aware ones almost never
    are, since the realised c_i is far below the capped c*_i they bound)."""
    return observed("paper-comm-2", "risk-neutral", 30)


def test_vectorised_draws_are_the_simulators(mixed_run):
    sc = mixed_run.scenario
    again = sd.simulate(sc, "paper-baseline", steps=30, source_seed=9)
    assert np.array_equal(positions(again), positions(mixed_run))  # the draw is not seen
    for run, s in ((mixed_run, 0), (again, 9)):
        assert np.array_equal(recorded_hits(run), hits(sc, positions(run), [s], "per-run")[0])


@pytest.mark.parametrize("source", SOURCE_MODES)
@pytest.mark.parametrize("which", ["mixed_run", "comm_run"])
def test_observed_frequency_matches_the_exact_probability(which, source, request):
    run = request.getfixturevalue(which)
    informative = check_frequencies(run, 2000, source)
    assert informative >= 20  # the trajectory does approach the zones: the test has power


def test_the_check_tells_the_realised_radius_from_the_capped_one(comm_run):
    """The same counts against the capped c*_i of the constraint (eq. max_dist) fail: the
    check has the power to see which jamming disk the simulator uses."""
    sc, X = comm_run.scenario, positions(comm_run)
    z = sc.comm_zones[0]
    capped = np.stack(
        [risk.jamming_probability(x, z.mean, z.cov, z.delta, sc.robots.comm_range) for x in X]
    )[..., None]
    with pytest.raises(AssertionError):
        check_frequencies(comm_run, 2000, "per-run", p=capped)


def first_events(run: sd.SimulationResult, seeds, source: str = "per-run") -> np.ndarray:
    return danger.first_event_step(hits(run.scenario, positions(run), seeds, source))


def check_realised(run: sd.SimulationResult, seeds, source: str = "per-run") -> list[int]:
    """Assert (b) exactly per seed; returns the realised first failure steps."""
    sc = run.scenario
    sc = sc.replace(simulation=dataclasses.replace(sc.simulation, danger="realised", source=source))
    expected = first_events(run, seeds, source)
    X_obs, out = positions(run), []
    for s, k in zip(seeds, expected, strict=True):
        real = sd.simulate(sc, run.formulation, steps=run.n_steps, source_seed=s)
        first = real.first_failure_step
        assert (-1 if first is None else first) == k, s
        until = run.n_steps if first is None else first
        assert np.array_equal(positions(real)[: until + 1], X_obs[: until + 1]), s
        out.append(-1 if first is None else first)
    return out


@pytest.mark.parametrize("which", ["mixed_run", "comm_run"])
def test_realised_first_failure_is_the_observed_first_hit(which, request):
    run = request.getfixturevalue(which)
    first = first_events(run, range(200))
    hit = [s for s in range(200) if first[s] > 0][:2]
    clear = [s for s in range(200) if first[s] < 0][:1]
    # Both cases occur on the mixed run; risk-neutral robots are jammed on every draw.
    assert len(hit) == 2 and (len(clear) == 1 or which == "comm_run")
    check_realised(run, hit + clear)


def _dkw(n: int, alpha: float) -> float:
    return math.sqrt(math.log(2 / alpha) / (2 * n))


@pytest.mark.slow
@pytest.mark.parametrize(
    ("name", "formulation"),
    [
        ("paper-mixed", "paper-baseline"),
        ("paper-comm-2", "paper-baseline"),
        ("paper-comm-1", "risk-neutral"),
        ("paper-sensing-1", "exact-integral"),
        ("paper-sensing-1", "risk-neutral"),
    ],
)
@pytest.mark.parametrize("source", SOURCE_MODES)
def test_full_observed_frequency(name, formulation, source):
    run = observed(name, formulation, 60)
    assert check_frequencies(run, 20_000, source) >= 10


@pytest.mark.slow
@pytest.mark.parametrize("source", SOURCE_MODES)
def test_full_realised_first_failure_distribution(source):
    run = observed("paper-mixed", "paper-baseline", 30)
    n, m = 60, 5000
    real = np.array(check_realised(run, range(n), source))
    ref = first_events(run, range(10_000, 10_000 + m), source)
    grid = np.arange(-1, run.n_steps + 1)
    F_real = (real[:, None] <= grid).mean(axis=0)
    F_ref = (ref[:, None] <= grid).mean(axis=0)
    assert np.max(np.abs(F_real - F_ref)) <= _dkw(n, ALPHA / 2) + _dkw(m, ALPHA / 2)
