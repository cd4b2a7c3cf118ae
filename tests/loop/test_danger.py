"""Realised danger: the source stream, the events, the sensor state and what the filter sees.

The Monte Carlo checks of the chance constraints in the closed loop are in
``test_danger_montecarlo.py``; this module checks the semantics on instances whose outcome
is known exactly.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import chi2

import scp_dzone as sd
from scp_dzone import risk
from scp_dzone.cli import main
from scp_dzone.errors import ScenarioError, SettingsError
from scp_dzone.loop import danger
from scp_dzone.maths import kernels
from scp_dzone.reporting.result import frames_differ
from scp_dzone.reporting.runs import settings_hash
from scp_dzone.scenario.model import FAILURE_MODES
from tests.conftest import make_scenario

DANGER_COLUMNS = ("sensor_ok", "delivered")


def with_danger(sc: sd.Scenario, **sim) -> sd.Scenario:
    return sc.replace(simulation=dataclasses.replace(sc.simulation, **sim))


def _sensing(mean, radius, cov=0.01):
    return {"mean": mean, "cov": [[cov, 0.0], [0.0, cov]], "radius": radius, "eps": 0.2}


def test_settings_are_checked_with_the_field_named():
    for key, value in (("danger", "real"), ("source", "each"), ("sensor_failure", "once")):
        with pytest.raises(ScenarioError, match=rf"simulation\.{key}"):
            make_scenario(simulation={key: value})
    with pytest.raises(ScenarioError, match=r"simulation\.source_seed"):
        make_scenario(simulation={"source_seed": -1})
    with pytest.raises(SettingsError, match="source_seed"):
        sd.simulate(make_scenario(), steps=1, source_seed=-3)


def test_cli_source_seed_is_checked_in_one_line(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["run", "paper-sensing-1", "--source-seed", "-1"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--source-seed" in err[0] and "Traceback" not in err[0]


def test_source_path_per_run_is_constant_and_per_step_redraws():
    sc = make_scenario(sensing_zones=[_sensing([1.0, 2.0], 0.5)])
    run = danger.source_path(sc, 7, 4)
    assert run.shape == (5, 1, 2) and np.all(run == run[0])
    step = danger.source_path(sc, 7, 4, source="per-step")
    assert len(np.unique(step[:, 0, 0])) == 5
    # The stream depends on source_seed only, and the first draw is shared by both modes.
    assert np.array_equal(step[0], run[0])
    assert not np.array_equal(danger.source_path(sc, 8, 4)[0], run[0])


def test_source_draws_follow_the_zone_distribution():
    """Mean of n draws: n (m − μ)ᵀ Σ⁻¹ (m − μ) ~ χ²₂; sample covariance within 5 % (n = 4000:
    its relative standard error is about √(2/n) = 2.2 %)."""
    cov = np.array([[0.3, 0.12], [0.12, 0.1]])
    zone = {"mean": [1.0, -2.0], "cov": cov.tolist(), "radius": 0.5, "eps": 0.2}
    sc = make_scenario(sensing_zones=[zone])
    n = 4000
    x = np.stack([danger.source_path(sc, s, 0)[0, 0] for s in range(n)])
    d = x.mean(axis=0) - zone["mean"]
    assert n * d @ np.linalg.solve(cov, d) < chi2.ppf(0.999, 2)
    assert np.allclose(np.cov(x.T), cov, rtol=0.05, atol=0.05 * cov.max())


@given(
    st.lists(st.lists(st.floats(-3, 3), min_size=2, max_size=2), min_size=1, max_size=5),
    st.floats(0.1, 4.0),
)
@settings(max_examples=50, deadline=None)
def test_neighbour_radius_never_exceeds_the_planners_capped_radius(x, c_max):
    """c_i (teammates within range) ≤ c*_i = min(max_j ‖x_i − x_j‖, c_max): the realised
    jamming disk lies inside the one the comm constraint bounds."""
    x = np.asarray(x)
    c = kernels.neighbour_radius(x, c_max)
    assert np.all(c <= risk.comm_radius(x, c_max) + 1e-12) and np.all(c >= 0)


def test_neighbour_radius_ignores_teammates_out_of_range():
    x = np.array([[0.0, 0.0], [1.0, 0.0], [5.0, 0.0]])
    assert kernels.neighbour_radius(x, 1.2).tolist() == [1.0, 1.0, 0.0]


def test_events_sensing_closed_disk_and_strict_jamming():
    jam = {"mean": [0.0, 0.0], "cov": [[0.01, 0], [0, 0.01]], "delta": 0.5, "eps": 0.2}
    sc = make_scenario(
        robots={"start": [[0.0, 0.0], [1.0, 0.0]], "comm_range": 2.0},
        sensing_zones=[_sensing([0.0, 0.0], 1.0)],
        comm_zones=[jam],
    )
    x = np.array(sc.robots.start)
    src = np.array([[2.0, 0.0], [0.5, 0.0]])  # sensing source, jammer
    hit = danger.zone_events(sc, x, src)
    # robot 0: 2 > r; robot 1: exactly r (closed disk). Jammer 0.5 from both, δ·c = 0.5.
    assert hit.tolist() == [[False, False], [True, False]]
    hit = danger.zone_events(sc, x, np.array([[2.0, 0.0], [0.49, 0.0]]))
    assert hit[:, 1].tolist() == [True, False]


def _one_robot_under_its_source(**sim):
    """One robot whose sensing source sits on it (Σ tiny, r = 5 covers the target too):
    inside at every step."""
    sc = make_scenario(sensing_zones=[_sensing([-2.0, 0.0], 5.0, cov=1e-6)], steps=6)
    return with_danger(sc, **sim)


def test_failed_sensor_delivers_nothing_so_the_filter_only_predicts():
    """No measurement ever reaches the filter: ẑ stays at its start and P = P₀ + k q I
    exactly (the random-walk prediction, eq. of the EKF model)."""
    sc = _one_robot_under_its_source(danger="realised")
    r = sd.simulate(sc, "risk-neutral", steps=6)
    assert r.robots["inside_sensing_0"].all() and not r.robots["sensor_ok"].any()
    assert not r.robots["delivered"].any()
    q, p0 = sc.estimator.process_noise, sc.estimator.initial_cov
    t = r.targets.sort_values("step")
    assert np.allclose(t["P_xx"], p0 + q * t["step"], rtol=0, atol=1e-12)
    assert np.all(t["P_xy"] == 0) and np.all(t["x_hat"] == sc.targets[0].z0_hat[0])
    assert r.first_failure_step == 0 and r.failures == {"sensing_0": 6}
    assert np.isnan(r.rmse_before_failure) and r.rmse_after_failure == pytest.approx(r.rmse)


def test_observe_has_no_consequence():
    r = sd.simulate(_one_robot_under_its_source(danger="observe"), "risk-neutral", steps=6)
    assert r.robots["inside_sensing_0"].all() and r.robots["sensor_ok"].all()
    assert r.robots["delivered"].tolist() == [False] + [True] * 6
    assert r.targets.sort_values("step")["P_xx"].iloc[-1] < 1.0


def _leave_the_disk(failure: str) -> sd.SimulationResult:
    """The robot starts inside a disk and the target pulls it out of it."""
    sc = make_scenario(sensing_zones=[_sensing([-2.0, 0.0], 0.3, cov=1e-8)], steps=8)
    return sd.simulate(with_danger(sc, danger="realised", sensor_failure=failure), "risk-neutral")


@pytest.mark.parametrize("failure", FAILURE_MODES)
def test_sensor_failure_modes(failure):
    r = _leave_the_disk(failure)
    inside, ok = r.robots["inside_sensing_0"].to_numpy(), r.robots["sensor_ok"].to_numpy()
    assert inside[0] and not inside[-1]  # the instance does leave the disk
    if failure == "permanent":
        assert not ok.any()
    else:
        assert np.array_equal(ok, ~inside)
    assert np.array_equal(r.robots["delivered"].to_numpy()[1:], ok[1:])


def test_jammed_robots_measurements_do_not_reach_the_filter():
    """Two robots side by side within range, the jammer between them, δ₂ large: both jammed
    at every step, so the filter only predicts (P = P₀ + k q I), sensors intact."""
    jam = {"mean": [-2.0, 0.25], "cov": [[1e-8, 0], [0, 1e-8]], "delta": 5.0, "eps": 0.3}
    sc = make_scenario(
        robots={"start": [[-2.0, 0.0], [-2.0, 0.5]], "comm_range": 3.0}, comm_zones=[jam], steps=4
    )
    r = sd.simulate(with_danger(sc, danger="realised"), "risk-neutral")
    assert r.robots["inside_comm_0"].all() and r.robots["sensor_ok"].all()
    assert not r.robots["delivered"].any()
    t = r.targets.sort_values("step")
    assert np.allclose(t["P_xx"], 1.0 + 0.05 * t["step"], rtol=0, atol=1e-12)


def test_none_adds_nothing_and_observe_changes_nothing_else():
    """``danger = "none"`` is the run as before (no column, same frames); ``"observe"``
    only adds its columns, whatever the source seed (the planner never sees the draw)."""
    sc = sd.load_scenario("paper-mixed")
    base = sd.simulate(sc, steps=4)
    assert base.danger_zones == [] and base.first_failure_step is None
    assert "danger" not in base.summary() and not any(
        c.startswith("inside_") or c in DANGER_COLUMNS for c in base.robots.columns
    )
    zones = ["sensing_0", "sensing_1", "comm_0"]
    for s in (0, 11):
        obs = sd.simulate(with_danger(sc, danger="observe"), steps=4, source_seed=s)
        assert obs.danger_zones == zones
        extra = [f"inside_{z}" for z in zones] + list(DANGER_COLUMNS)
        assert obs.robots.drop(columns=extra).equals(base.robots)
        for name in ("targets", "risk"):
            assert getattr(obs, name).equals(getattr(base, name))
        assert obs.steps.drop(columns="solve_ms").equals(base.steps.drop(columns="solve_ms"))


def test_run_record_holds_the_danger_settings_and_hash_is_unchanged_without():
    sc = with_danger(sd.load_scenario("paper-sensing-1"), danger="realised")
    a = sd.simulate(sc, steps=0, source_seed=1).record
    b = sd.simulate(sc, steps=0, source_seed=2).record
    assert a.danger["source_seed"] == 1 and a.settings_hash != b.settings_hash
    plain = sd.simulate("paper-sensing-1", steps=0).record
    assert plain.settings_hash == settings_hash(plain.in_force, plain.noise)


def test_realised_run_folder_reruns_identically(tmp_path):
    sc = with_danger(sd.load_scenario("paper-mixed"), danger="realised", source="per-step")
    r = sd.simulate(sc, steps=3, source_seed=5)
    r.save(tmp_path / "run")
    again = sd.rerun(tmp_path / "run")
    assert frames_differ(r, again) == []
    assert again.scenario.simulation.source_seed == 5
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["danger"]["mode"] == "realised" and summary["danger"]["source_seed"] == 5
