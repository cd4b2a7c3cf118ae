"""The follow-up's ``use_cent_solver = false`` (exp6) imports as ``decentralised``."""

from __future__ import annotations

from pathlib import Path

import yaml

import scp_dzone as sd
from scp_dzone.scenario.followup import convert_followup_config

FIXTURES = Path(__file__).parents[1] / "fixtures" / "followup"


def _cfg(name: str) -> dict:
    return yaml.safe_load((FIXTURES / f"{name}.yaml").read_text(encoding="utf-8"))


def test_their_per_robot_solvers_map_to_decentralised_with_a_note():
    cfg = _cfg("exp6")
    assert cfg["Problem"]["use_cent_solver"] is False
    res = convert_followup_config(cfg, source="exp6.yaml")
    table = res.scenario.planner
    assert table.formulation == "decentralised"
    assert table.settings["base"] == "paper-baseline" and table.settings["effort"] == "squared"
    (note,) = [n for n in res.notes if n.key == "Problem.use_cent_solver"]
    assert "decentralised" in str(note)
    planner = sd.Planner(res.scenario)
    assert planner.name == "decentralised"
    assert planner.formulation.settings.base_kwargs() == {"effort": "squared"}
    assert planner.formulation.groups.formulation(res.scenario).settings.effort == "squared"


def test_a_central_config_keeps_the_centralised_planner():
    cfg = _cfg("exp6")
    cfg["Problem"]["use_cent_solver"] = True
    res = convert_followup_config(cfg, source="exp6.yaml")
    assert res.scenario.planner.formulation in (None, "multi-step")
    assert "Problem.use_cent_solver" not in {n.key for n in res.notes}


def test_a_horizon_config_keeps_its_horizon_in_the_base():
    cfg = _cfg("exp6")
    cfg["Problem"]["N"] = 4  # stages: a horizon of 3
    res = convert_followup_config(cfg, source="exp6.yaml")
    table = res.scenario.planner
    assert table.formulation == "decentralised" and table.settings["base"] == "multi-step"
    planner = sd.Planner(res.scenario)
    assert planner.formulation.horizon == 3
