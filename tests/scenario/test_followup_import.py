"""The follow-up's YAML configs (tests/fixtures/followup, verbatim) import and run.

Each value lands where their code puts it (scp_dzone.scenario.followup's docstring names
the files), every mapping that is not one-to-one is a note, and an unknown key is refused
with a hint.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

import scp_dzone as sd
from scp_dzone.cli import main
from scp_dzone.errors import ScenarioError
from scp_dzone.scenario.followup import convert_followup_config, import_followup_config

FIXTURES = Path(__file__).parents[1] / "fixtures" / "followup"
CONFIGS = sorted(FIXTURES.glob("exp*.yaml"))
#: Statuses of a planned step that is not a fallback (the studies' rule).
RECOVERED = ["optimal", "elastic", "max_iterations", "radius_min"]


def _load(path: Path) -> dict:
    return yaml.safe_load(path.read_text(encoding="utf-8"))


def test_all_eight_fixtures_are_there():
    assert [p.stem for p in CONFIGS] == [f"exp{i}" for i in (1, 10, 2, 3, 4, 5, 6, 7)]


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.stem)
def test_each_config_maps_its_values_and_runs_closed_loop(path):
    cfg = _load(path)
    pb, zn = cfg["Problem"], cfg["Zones"]
    res = import_followup_config(path)
    sc = res.scenario
    M, N, L, K = len(pb["robotID"]), len(pb["targetID"]), zn["nTypeI"], zn["nTypeII"]
    assert sc.shape == (M, N, L, K)
    np.testing.assert_array_equal(sc.robots.start, np.array(pb["robotStartPos"])[:M])
    assert sc.dt == pb["dt"] and sc.robots.u_max == pb["u_bounds"][1]
    np.testing.assert_array_equal(sc.robots.workspace, pb["x_bounds"])
    assert sc.robots.min_separation == pb["min_dist"] and sc.robots.comm_range == pb["max_dist"]
    assert (sc.weights.effort, sc.weights.trace) == tuple(pb["weights"][:2])
    assert sc.planner.settings["effort"] == "squared"
    for j, t in enumerate(sc.targets):
        np.testing.assert_array_equal(t.velocity, pb["targetStartVel"][j])
    for k, z in enumerate(sc.sensing_zones):
        np.testing.assert_array_equal(np.diag(z.cov), zn["typeI_cov"][k])
        assert z.radius == zn["typeI_delta"][k] and np.all(z.eps == zn["eps1"])
    for k, z in enumerate(sc.comm_zones):
        assert z.delta == zn["typeII_delta"][k]
        np.testing.assert_allclose(z.eps, 1 - zn["eps2"])  # their eps2 is a confidence
    keys = {n.key for n in res.notes}
    assert {"Problem.N", "Problem.weights", "Zones.attack_*", "failures"} <= keys
    # Their replanning around attacks: failure-aware planning on realised danger (for their
    # central solver; their per-robot solvers are the decentralised mode).
    central = pb["use_cent_solver"] is not False
    assert sc.planner.settings.get("failure_aware", False) is central
    sim = sc.simulation
    assert (sim.danger, sim.source, sim.sensor_failure) == ("realised", "per-step", "while-inside")
    assert sd.Planner(sc).failure_aware is central
    assert ("Problem.task_assignment_matrix" in keys) == bool(
        np.any(np.array(pb["task_assignment_matrix"]) != 1)
    )
    assert ("Zones.eps2" in keys) == (K > 0)
    steps = sd.simulate(sc, steps=3).steps  # a few closed-loop steps, no fallback
    assert len(steps) == 4
    assert steps["status"].iloc[1:].isin(RECOVERED).all(), steps["status"].tolist()
    assert np.all(steps["violation"].iloc[1:] == 0)


def test_unknown_keys_are_refused_with_a_hint():
    cfg = _load(FIXTURES / "exp1.yaml")
    cfg["Problem"]["min_dsit"] = cfg["Problem"].pop("min_dist")
    with pytest.raises(ScenarioError, match=r"Problem\.min_dist.*found unknown key 'min_dsit'"):
        convert_followup_config(cfg)
    cfg = _load(FIXTURES / "exp1.yaml")
    cfg["Zones"]["attack_dtt"] = 1.0
    with pytest.raises(ScenarioError, match=r"Zones\.attack_dtt.*did you mean 'attack_dt'"):
        convert_followup_config(cfg)


def test_cli_dispatches_by_file_type(tmp_path, capsys):
    out = tmp_path / "exp3.toml"
    assert main(["import-config", str(FIXTURES / "exp3.yaml"), "-o", str(out)]) == 0
    err = capsys.readouterr().err
    assert "note: Zones.eps2: 0.9 is a confidence" in err
    assert sd.load_scenario(out).comm_zones[0].eps[0] == pytest.approx(0.1)
    bad = tmp_path / "bad.yaml"
    bad.write_text("Problem: [unclosed\n", encoding="utf-8")
    assert main(["import-config", str(bad)]) == 2
    assert capsys.readouterr().err.count("\n") == 1


@pytest.mark.parametrize(
    ("table", "key", "value", "field"),
    [
        ("Problem", "u_bounds", [-1.0, 0.5], "Problem.u_bounds"),
        ("Problem", "x_bounds", [[2.0, -2.0], [-2.0, 2.0]], "Problem.x_bounds"),
        ("Problem", "weights", [0.05, 10.0], "Problem.weights"),
        ("Problem", "robot_dyn_type", "second_order_dynamics", "Problem.robot_dyn_type"),
        ("Problem", "robotID", 2, "Problem.robotID"),
        ("Zones", "eps2", 1.0, "Zones.eps2"),
        ("Zones", "typeI_delta", [], "Zones.typeI_delta"),
    ],
)
def test_entries_the_toolkit_cannot_represent_are_one_line_errors(table, key, value, field):
    cfg = _load(FIXTURES / "exp1.yaml")
    cfg[table][key] = value
    with pytest.raises(ScenarioError, match=field.replace(".", r"\.")) as err:
        convert_followup_config(cfg)
    assert "\n" not in str(err.value)


def test_more_stages_become_multi_step_with_the_trace_at_the_last():
    """N FORCES stages: stage 1 is the current position, the trace is at stage N only."""
    cfg = _load(FIXTURES / "exp1.yaml")
    cfg["Problem"]["N"] = 4
    sc = convert_followup_config(cfg).scenario
    assert sc.planner.formulation == "multi-step"
    assert sc.planner.settings == {
        "horizon": 3,
        "stage_cost": "terminal",
        "effort": "squared",
        "failure_aware": True,
    }
    planner = sd.Planner(sc)
    assert planner.formulation.horizon == 3
