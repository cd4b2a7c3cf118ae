"""Failure-aware planning (scp_dzone.loop.aware): the groups, what each knows, the record, and
the guarantee: every executed step keeps each robot's exact risk at most its ε.

The guarantee is the team primitive's (scp_dzone.problem.team), checked here in the closed
loop: on realised-danger runs of every built-in and on random instances with random
failures, the exact risk of the true team after every step that every group planned from a
feasible start is at most ε (to the disk probability's accuracy).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pytest
from hypothesis import given
from hypothesis import strategies as st

import scp_dzone as sd
from scp_dzone.cli import main
from scp_dzone.errors import ScenarioError, SettingsError
from scp_dzone.loop.aware import GROUP, FailureAware, jammed_robots, plan_groups
from scp_dzone.loop.danger import DangerStep
from scp_dzone.loop.planner import Planner, next_positions
from scp_dzone.loop.simulate import RISK_TOL, SimulationResult, rerun, simulate
from scp_dzone.reporting.result import BENIGN_STATUSES
from scp_dzone.testing.instances import exact_risk_excess, random_instance

#: Statuses of a step whose every group planned from a feasible start (the guarantee's).
PLANNED = ("optimal", "max_iterations", "radius_min")


def realised(name_or_scenario, *, source="per-step", **sim) -> sd.Scenario:
    sc = sd.load_scenario(name_or_scenario)
    changes = {"danger": "realised", "source": source, **sim}
    return sc.replace(simulation=dataclasses.replace(sc.simulation, **changes))


def danger_step(sc, sensor_ok, jammed) -> DangerStep:
    """What the tracker would report: a lost sensor inside the first sensing disk, jamming
    as given."""
    L, K = len(sc.sensing_zones), len(sc.comm_zones)
    inside = np.zeros((sc.M, L + K), dtype=bool)
    if L:
        inside[:, 0] = ~np.asarray(sensor_ok)
    if K:
        inside[:, L] = jammed
    return DangerStep(inside=inside, sensor_ok=np.asarray(sensor_ok), delivered=sensor_ok & ~jammed)


# ----------------------------------------------------------------------- the groups


@given(st.lists(st.tuples(st.booleans(), st.booleans()), min_size=1, max_size=8))
def test_groups_partition_the_team_and_only_the_healthy_plan_together(flags):
    sensor_ok = np.array([f[0] for f in flags])
    jammed = np.array([f[1] for f in flags])
    groups = plan_groups(sensor_ok, jammed)
    assert sorted(np.concatenate(groups).tolist()) == list(range(len(flags)))
    healthy = np.flatnonzero(sensor_ok & ~jammed)
    for g in groups:
        if g.size > 1 or (g.size == 1 and g[0] in healthy):
            np.testing.assert_array_equal(g, healthy)
    assert [int(g[0]) for g in groups] == sorted(int(g[0]) for g in groups)


def test_jammed_robots_are_those_inside_a_comm_zone():
    sc = sd.load_scenario("paper-mixed")  # two sensing zones, one comm zone
    inside = np.zeros((3, 3), dtype=bool)
    inside[0, 0] = inside[1, 2] = True
    d = DangerStep(inside=inside, sensor_ok=np.ones(3, bool), delivered=np.ones(3, bool))
    np.testing.assert_array_equal(jammed_robots(sc, d), [False, True, False])


# ----------------------------------------------------------------------- what a group knows


def test_a_jammed_robot_knows_its_teammates_last_broadcasts_and_they_know_its():
    sc = realised("paper-mixed")
    aware = FailureAware(Planner(sc, failure_aware=True))
    x0 = np.array(sc.robots.start)
    z_hat = sc.target_positions(0)
    P = np.repeat(np.eye(2)[None], sc.N, axis=0)
    ok, none = np.ones(3, bool), np.zeros(3, bool)
    s0 = aware.plan(0, x0, z_hat, P, danger_step(sc, ok, none))
    x1 = next_positions(sc, x0, s0.u)
    jam = np.array([False, False, True])
    s1 = aware.plan(1, x1, z_hat, P, danger_step(sc, ok, jam))
    assert s1.info["groups"] == [[0, 1], [2]]
    np.testing.assert_array_equal(s1.info[GROUP], [0, 0, 2])
    # The pair sees robot 2 where it broadcast at step 0, one step stale, at its planned x_1.
    (k2,) = aware.outside_of(np.array([0, 1]), 2, x1, ok, jam)
    assert k2.index == 2 and k2.staleness == 2 - 0
    np.testing.assert_array_equal(k2.position, x0[2])
    np.testing.assert_allclose(k2.planned, x1[2])  # its plan of step 0 reached x_1
    # Robot 2 alone knows the others as of step 0, the last step it heard.
    k0, k1 = aware.outside_of(np.array([2]), 1, x1, ok, jam)
    assert (k0.staleness, k1.staleness) == (1, 1)
    np.testing.assert_array_equal(k0.position, x0[0])
    # The pair itself broadcast at step 1 and robot 2 did not.
    assert aware.log[0][-1].step == 1 and aware.log[2][-1].step == 0
    # Step 2: robot 0 is jammed, robot 2 free again. Robot 0 heard steps 0 and 1, and robot
    # 2 sent nothing at step 1: robot 0 knows it as of step 0. The pair (1, 2) knows robot 0
    # as of step 1 (robot 1 heard it then).
    x2 = next_positions(sc, x1, s1.u)
    jam0 = np.array([True, False, False])
    (k1, k2) = aware.outside_of(np.array([0]), 2, x2, ok, jam0)
    assert (k1.staleness, k2.staleness) == (1, 2)
    (k0,) = aware.outside_of(np.array([1, 2]), 2, x2, ok, jam0)
    assert k0.staleness == 1
    np.testing.assert_array_equal(k0.position, x1[0])


def test_a_lost_sensor_adds_nothing_and_a_lone_sensorless_robot_weighs_effort_only():
    sc = realised("paper-mixed")
    aware = FailureAware(Planner(sc, failure_aware=True))
    x = np.array(sc.robots.start)
    ok = np.array([True, False, True])
    out = aware.outside_of(np.array([0, 2]), 0, x, ok, np.zeros(3, bool))
    assert [(k.index, k.sensing, k.staleness) for k in out] == [(1, False, 0)]
    from scp_dzone.problem.team import local_scenario

    alone = local_scenario(
        sc, [1], aware.outside_of(np.array([1]), 0, x, ok, np.zeros(3, bool)), x=x, sensing=False
    )
    assert alone.weights.trace == 0.0


# ----------------------------------------------------------------------- the closed loop


def test_before_the_first_failure_the_aware_run_is_the_unaware_run():
    sc = realised("paper-sensing-1", source="per-run", source_seed=3)
    plain = simulate(sc, steps=45)
    aware = simulate(sc, steps=45, failure_aware=True)
    first = plain.first_failure_step
    assert first is not None and first == aware.first_failure_step
    keep = ["step", "robot", "x", "y", "ux", "uy"]
    before = plain.robots["step"] <= first
    pd.testing.assert_frame_equal(
        plain.robots.loc[before, keep], aware.robots.loc[before, keep], check_exact=True
    )
    assert (
        "group" not in plain.robots
        and (aware.robots.loc[before & (plain.robots["step"] > 0), "group"] == 0).all()
    )
    later = aware.robots[aware.robots["step"] > first + 1]
    assert (later.groupby("step")["group"].nunique() > 1).any()  # a robot planned alone


@pytest.mark.parametrize("name", sd.builtin_scenarios())
def test_every_executed_step_of_a_realised_builtin_keeps_exact_risk_below_eps(name):
    """Sources drawn afresh every step, so robots are hit often; every step that every group
    planned from a feasible start keeps every robot's exact risk (in the true team) ≤ ε."""
    sc = realised(name, source="per-step", sensor_failure="permanent", source_seed=1)
    r = simulate(sc, steps=20, failure_aware=True)
    status = r.steps.set_index("step")["status"]
    risk = r.risk[r.risk["step"] > 0]
    planned = risk[risk["step"].map(status).isin(PLANNED)]
    excess = planned["probability"] - planned["eps"]
    assert excess.max() <= RISK_TOL, planned.loc[excess.idxmax()].to_dict()
    assert len(planned) >= 0.5 * len(risk)
    assert not set(status) - {"initial", *PLANNED, *BENIGN_STATUSES, "escape"}


def _knowledge(rng, sc):
    ok = rng.random(sc.M) < 0.7
    jam = (rng.random(sc.M) < 0.4) if sc.comm_zones else np.zeros(sc.M, dtype=bool)
    return ok, jam


def _failure_loop(rng, sc, z_hat, P, steps):
    """A closed loop without the filter: random lost sensors (permanent) and jammed robots
    every step; asserts that every step every group planned from a feasible start keeps the
    true team's exact risk ≤ ε. Returns (steps checked, steps split, hazards learnt)."""
    aware = FailureAware(Planner(sc, failure_aware=True))
    x = np.array(sc.robots.start)
    ok = np.ones(sc.M, dtype=bool)
    checked = split = 0
    for t in range(steps):
        lost, jam = _knowledge(rng, sc)
        ok &= lost
        step = aware.plan(t, x, z_hat, P, danger_step(sc, ok, jam))
        x = next_positions(sc, x, step.u)
        split += len(step.info["groups"]) > 1
        if step.status in PLANNED:
            checked += 1
            assert exact_risk_excess(sc, x) <= RISK_TOL, (t, step.info["groups"])
    return checked, split, bool(aware.hazards)


def test_random_instances_with_random_failures_keep_exact_risk_below_eps():
    """Random binding instances, persistent sources (hazards learnt) or fresh ones."""
    rng = np.random.default_rng(7)
    total = np.zeros(3, dtype=int)
    for n in range(40):
        inst = random_instance(rng)
        if inst is None:
            continue
        sc, z_hat, P = inst
        sc = realised(sc, source=("per-run", "per-step")[n % 2])
        total += _failure_loop(rng, sc, z_hat, P, 4)
    checked, split, learnt = total
    assert checked >= 60 and split >= 30 and learnt >= 5, total


@pytest.mark.parametrize("name", sd.builtin_scenarios())
def test_builtins_with_random_failures_keep_exact_risk_below_eps(name):
    """Every built-in (the comm ones too, whose robots the realised runs above rarely jam)
    under random lost sensors and jamming, from its start and the true targets (sources
    drawn afresh: no hazards)."""
    rng = np.random.default_rng(3)
    sc = realised(name, source="per-step")
    P = np.repeat(sc.estimator.initial_cov * np.eye(2)[None], sc.N, axis=0)
    checked, split, _ = _failure_loop(rng, sc, sc.target_positions(0), P, 6)
    assert checked >= 3 and split >= 3, (checked, split)


def test_a_sensor_lost_to_a_persistent_source_leaves_a_clearance_the_team_keeps():
    """The source lies within r of where the sensor failed, so the others keep 2r from that
    point once they have been moved out (elastic steps), and no second sensor is lost."""
    sc = realised("paper-sensing-1", source="per-run", source_seed=10)
    r = simulate(sc, steps=60, failure_aware=True)
    rob = r.robots.set_index(["step", "robot"])
    lost = r.robots[~r.robots["sensor_ok"]]
    f, k = int(lost["step"].min()), int(lost.loc[lost["step"].idxmin(), "robot"])
    assert lost["robot"].nunique() == 1  # the other robot kept its sensor
    x_f = rob.loc[(f, k), ["x", "y"]].to_numpy(dtype=float)
    clearance = 2 * sc.sensing_zones[0].radius
    status = r.steps.set_index("step")["status"]
    settled = [s for s in range(f + 1, r.n_steps + 1) if status[s] == "optimal"]
    assert settled and status[settled[0] - 1] == "elastic"  # moved out first
    for s in range(settled[0], r.n_steps + 1):
        d = np.linalg.norm(rob.loc[(s, 1 - k), ["x", "y"]].to_numpy(dtype=float) - x_f)
        assert d >= clearance - 1e-6, (s, d)
    # The robot without a sensor (lost for good) keeps no clearance: effort only, it stays.
    u_lost = r.robots[(r.robots["robot"] == k) & (r.robots["step"] > f + 1)][["ux", "uy"]]
    assert np.abs(u_lost.to_numpy()).max() < 1e-6
    # The same failure with sources drawn afresh every step teaches nothing.
    sc2 = realised("paper-sensing-1", source="per-step")
    aware = FailureAware(Planner(sc2, failure_aware=True))
    inside = np.zeros((2, 1), dtype=bool)
    inside[0, 0] = True
    d = DangerStep(inside=inside, sensor_ok=np.array([False, True]), delivered=np.array([0, 1]))
    x0 = np.array(sc2.robots.start)
    aware.plan(0, x0, sc2.target_positions(0), np.repeat(np.eye(2)[None], 2, axis=0), d)
    assert aware.hazards == []


# ----------------------------------------------------------------------- the record


def test_an_aware_run_saves_loads_and_reruns_bit_for_bit(tmp_path):
    sc = realised("paper-mixed", source_seed=2)
    run = simulate(sc, steps=8, failure_aware=True)
    assert run.record.settings["failure_aware"] is True
    folder = run.save(tmp_path / "run")
    back = SimulationResult.load(folder)
    pd.testing.assert_frame_equal(back.robots, run.robots)
    assert back.robots["group"].dtype.kind == "i"
    again = rerun(folder)
    pd.testing.assert_frame_equal(again.robots, run.robots, check_exact=True)
    # An unaware run records no failure_aware and has no group column.
    plain = simulate(sc, steps=2)
    assert "failure_aware" not in plain.record.settings and "group" not in plain.robots


def test_the_planner_table_switches_it_on_and_keywords_override():
    sc = realised("paper-mixed")
    table = dataclasses.replace(sc.planner, settings={"failure_aware": True})
    sc = sc.replace(planner=table)
    assert Planner(sc).failure_aware and not Planner(sc, failure_aware=False).failure_aware
    assert Planner(sc, "exact-integral").failure_aware  # it applies to every formulation
    assert Planner(sc, failure_aware="true").failure_aware  # --set failure_aware=true


# ----------------------------------------------------------------------- errors


@pytest.mark.parametrize("danger", ["none", "observe"])
def test_failure_aware_without_realised_danger_is_one_line(danger, tmp_path, capsys):
    sc = realised("paper-mixed", danger=danger)
    with pytest.raises(SettingsError, match=rf'failure_aware = True: needs .*"{danger}"'):
        Planner(sc, failure_aware=True)
    d = sc.to_dict()
    d["planner"] = {"failure_aware": True}
    with pytest.raises(ScenarioError, match=r"planner\.failure_aware = True: needs"):
        sd.parse_scenario(d)
    path = tmp_path / "s.toml"
    path.write_text(sc.to_toml(), encoding="utf-8")
    argv = ["run", str(path), "--steps", "1", "--set", "failure_aware=true"]
    assert main([*argv, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "failure_aware" in err and not (tmp_path / "out").exists()


def test_bad_values_and_an_unsplittable_formulation_are_refused():
    sc = realised("paper-mixed")
    with pytest.raises(SettingsError, match="failure_aware = 1: must be true or false"):
        Planner(sc, failure_aware=1)
    d = sc.to_dict()
    d["planner"] = {"failure_aware": "yes"}
    with pytest.raises(ScenarioError, match="must be true or false"):
        sd.parse_scenario(d)
    pytest.importorskip("casadi")
    with pytest.raises(SettingsError, match="cannot be used with 'reference-nlp'"):
        Planner(sc, "reference-nlp", failure_aware=True)


def test_cli_runs_a_realised_scenario_failure_aware(tmp_path):
    path = tmp_path / "mixed.toml"
    path.write_text(realised("paper-mixed", source_seed=5).to_toml(), encoding="utf-8")
    out = tmp_path / "out"
    argv = ["run", str(path), "--steps", "12", "--set", "failure_aware=true", "--no-figure"]
    assert main([*argv, "--out", str(out)]) == 0
    run = SimulationResult.load(out)
    assert run.record.settings["failure_aware"] is True
    assert (run.robots.groupby("step")["group"].nunique() > 1).any()
