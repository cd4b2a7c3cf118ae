"""Scenario schema: loading, validation errors, round trips, built-ins, authors' config."""

from __future__ import annotations

import copy
import math
import tomllib

import numpy as np
import pytest

import scp_dzone as sd
from scp_dzone import risk
from tests.conftest import BASE, make_scenario


def _with(path: str, value):
    """BASE with the entry at dotted ``path`` set (``None`` deletes it)."""
    d = copy.deepcopy(BASE)
    d["sensing_zones"] = [
        {"mean": [3.0, 3.0], "cov": [[0.1, 0.0], [0.0, 0.1]], "radius": 1.0, "eps": 0.1}
    ]
    node = d
    keys = path.replace("]", "").replace("[", ".").split(".")
    for k in keys[:-1]:
        node = node[int(k)] if k.isdigit() else node[k]
    last = keys[-1]
    if value is None:
        del node[last]
    else:
        node[int(last) if last.isdigit() else last] = value
    return d


@pytest.mark.parametrize(
    ("path", "value", "field", "rule"),
    [
        ("sensing_zones[0].eps", 0.0, "sensing_zones[0].eps", "open interval (0, 1)"),
        ("sensing_zones[0].eps", 1.0, "sensing_zones[0].eps", "open interval (0, 1)"),
        ("sensing_zones[0].radius", -1.0, "sensing_zones[0].radius", "> 0"),
        ("sensing_zones[0].cov", [[1.0, 0.5], [0.4, 1.0]], "sensing_zones[0].cov", "symmetric"),
        (
            "sensing_zones[0].cov",
            [[1.0, 2.0], [2.0, 1.0]],
            "sensing_zones[0].cov",
            "positive definite",
        ),
        ("sensing_zones[0].cov", [[1.0, 0.0, 0.0]], "sensing_zones[0].cov", "shape (2, 2)"),
        ("sensing_zones[0].mean", [1.0, math.nan], "sensing_zones[0].mean", "finite"),
        ("dt", 0.0, "dt", "> 0"),
        ("dt", math.inf, "dt", "finite"),
        ("steps", 0, "steps", ">= 1"),
        ("steps", 2.5, "steps", "integer"),
        ("robots.start", [[0.0, 0.0, 1.0]], "robots.start", "shape (M, 2)"),
        ("robots.start", [], "robots.start", "rows"),
        ("robots.u_max", -0.1, "robots.u_max", "> 0"),
        ("robots", None, "robots", "required"),
        ("targets[0].motion", "zigzag", "targets[0].motion", "'circle'"),
        ("targets[0].velocity", None, "targets[0].velocity", "required"),
        ("targets", [], "targets", "at least 1"),
    ],
)
def test_validation_names_field_value_and_rule(path, value, field, rule):
    with pytest.raises(sd.ScenarioError) as exc:
        sd.parse_scenario(_with(path, value))
    msg = str(exc.value)
    assert exc.value.field == field
    assert rule in msg
    assert "\n" not in msg


def test_typo_in_key_is_caught_with_a_hint():
    d = _with("sensing_zones[0].radius", None)
    d["sensing_zones"][0]["raduis"] = 1.0
    with pytest.raises(sd.ScenarioError, match="raduis"):
        sd.parse_scenario(d)
    d = copy.deepcopy(BASE)
    d["weights"] = {"trace": 1.0, "efort": 0.1}
    with pytest.raises(sd.ScenarioError, match=r"weights\.efort .*did you mean 'effort'"):
        sd.parse_scenario(d)


def test_unknown_top_level_table_is_an_error():
    d = copy.deepcopy(BASE)
    d["sensors"] = {}
    with pytest.raises(sd.ScenarioError, match="sensors"):
        sd.parse_scenario(d)


def test_comm_zones_require_comm_range():
    d = copy.deepcopy(BASE)
    d["comm_zones"] = [{"mean": [0.0, 0.0], "cov": [[0.1, 0], [0, 0.1]], "delta": 0.5, "eps": 0.2}]
    with pytest.raises(sd.ScenarioError, match="comm_range"):
        sd.parse_scenario(d)


def test_eps_above_half_is_accepted_and_quantile_negative():
    sc = sd.parse_scenario(_with("sensing_zones[0].eps", 0.7))
    assert sc.sensing_zones[0].eps.tolist() == [0.7]
    assert risk.risk_quantile(0.7) < 0


TWO_ROBOTS = {"start": [[-2.0, 0.0], [2.0, 0.0]], "u_max": 0.3, "comm_range": 1.2}
ZONE = {"mean": [0.0, 3.0], "cov": [[0.1, 0.0], [0.0, 0.1]], "radius": 1.0}
JAMMER = {"mean": [0.0, -3.0], "cov": [[0.01, 0.0], [0.0, 0.01]], "delta": 0.5}


@pytest.mark.parametrize(("eps", "expected"), [(0.2, [0.2, 0.2]), ([0.05, 0.4], [0.05, 0.4])])
def test_eps_is_a_read_only_array_per_robot_for_both_zone_kinds(eps, expected):
    sc = make_scenario(
        robots=TWO_ROBOTS,
        sensing_zones=[{**ZONE, "eps": eps}],
        comm_zones=[{**JAMMER, "eps": eps}],
    )
    for z in (*sc.sensing_zones, *sc.comm_zones):
        assert z.eps.dtype == float and z.eps.shape == (2,) and z.eps.tolist() == expected
        assert not z.eps.flags.writeable
    # the file keeps one number when every robot shares it, else the list
    text = sc.to_toml()
    assert text.count("eps = 0.2\n") == (2 if eps == 0.2 else 0)
    assert sd.parse_scenario(tomllib.loads(text)) == sc


@pytest.mark.parametrize("kind", ["sensing_zones", "comm_zones"])
@pytest.mark.parametrize(
    ("eps", "rule"),
    [
        ([0.1, 0.2, 0.3], "list of M = 2 numbers"),
        ([0.1], "list of M = 2 numbers"),
        ([0.1, 1.0], "open interval (0, 1)"),
        ([0.1, "x"], "array of numbers"),
        ("0.1", "finite number or a list"),
    ],
)
def test_per_robot_eps_of_wrong_length_or_range_is_one_line_naming_the_zone(kind, eps, rule):
    zone = {**(ZONE if kind == "sensing_zones" else JAMMER), "eps": eps}
    with pytest.raises(sd.ScenarioError) as exc:
        make_scenario(robots=TWO_ROBOTS, **{kind: [zone]})
    assert exc.value.field == f"{kind}[0].eps"
    assert rule in str(exc.value) and "\n" not in str(exc.value)


def test_per_robot_eps_is_checked_when_a_scenario_is_built_in_code():
    sc = make_scenario(robots=TWO_ROBOTS, sensing_zones=[{**ZONE, "eps": 0.2}])
    z = sc.sensing_zones[0]
    three = sd.scenario.SensingZone(mean=z.mean, cov=z.cov, radius=z.radius, eps=[0.1] * 3)
    with pytest.raises(sd.ScenarioError, match=r"sensing_zones\[0\]\.eps .*M = 2"):
        sc.replace(sensing_zones=(three,))
    one = sd.scenario.SensingZone(mean=z.mean, cov=z.cov, radius=z.radius, eps=0.3)
    assert sc.replace(sensing_zones=(one,)).sensing_zones[0].eps.tolist() == [0.3, 0.3]


def test_planner_table_is_optional_and_read_only():
    assert make_scenario().planner == sd.scenario.PlannerDefaults()
    assert make_scenario().planner.formulation is None and not make_scenario().planner.settings
    sc = make_scenario(
        planner={
            "formulation": "multi-step",
            "horizon": 3,
            "effort": "squared",
            "fallback_solvers": ["SCS", "CLARABEL"],
            "trust_radius": 0.25,
            "warm_start": True,
        }
    )
    assert sc.planner.formulation == "multi-step"
    assert dict(sc.planner.settings) == {
        "horizon": 3,
        "effort": "squared",
        "fallback_solvers": ("SCS", "CLARABEL"),
        "trust_radius": 0.25,
        "warm_start": True,
    }
    with pytest.raises(TypeError):
        sc.planner.settings["horizon"] = 4  # type: ignore[index]
    again = sd.parse_scenario(tomllib.loads(sc.to_toml()))
    assert again.planner == sc.planner and again == sc
    # settings only, no formulation: the table still round-trips
    only = make_scenario(planner={"max_iterations": 7})
    assert only.planner.formulation is None
    assert sd.parse_scenario(tomllib.loads(only.to_toml())).planner == only.planner


@pytest.mark.parametrize(
    ("planner", "field", "rule"),
    [
        ({"formulation": ""}, "planner.formulation", "non-empty string"),
        ({"formulation": 3}, "planner.formulation", "non-empty string"),
        ({"nested": {"a": 1}}, "planner.nested", "number, string, boolean or array"),
        ({"rows": [{"a": 1}]}, "planner.rows", "number, string, boolean or array"),
    ],
)
def test_planner_values_must_be_toml_scalars_or_arrays(planner, field, rule):
    with pytest.raises(sd.ScenarioError) as exc:
        make_scenario(planner=planner)
    assert exc.value.field == field and rule in str(exc.value)


def test_defaults_and_shapes(tiny):
    assert tiny.shape == (1, 1, 0, 0)
    np.testing.assert_array_equal(tiny.dynamics.Lambda, 0.75 * np.eye(2))
    assert tiny.sensor.range_peak == 15.0 and tiny.weights.trace == 2.0
    assert tiny.simulation.actuation_noise == 0.0
    assert not tiny.robots.start.flags.writeable  # frozen all the way down


def test_circle_motion_is_counter_clockwise_at_the_given_speed():
    sc = make_scenario(
        targets=[
            {"motion": "circle", "center": [1.0, 2.0], "radius": 0.5, "speed": 0.1, "phase": 0.0}
        ]
    )
    tg = sc.targets[0]
    np.testing.assert_allclose(tg.position(0.0), [1.5, 2.0])
    quarter = (math.pi / 2) * 0.5 / 0.1
    np.testing.assert_allclose(tg.position(quarter), [1.0, 2.5], atol=1e-12)
    # arc length over a short time equals speed * t
    a, b = tg.position(1.0), tg.position(1.001)
    assert np.linalg.norm(b - a) == pytest.approx(0.1 * 0.001, rel=1e-6)


def test_circle_start_must_lie_on_circle_and_agree_with_phase():
    circ = {"motion": "circle", "center": [0.0, 0.0], "radius": 1.0, "speed": 0.1}
    sc = make_scenario(targets=[{**circ, "start": [0.0, 1.0]}])
    assert sc.targets[0].phase == pytest.approx(math.pi / 2)
    with pytest.raises(sd.ScenarioError, match="must lie on the circle"):
        make_scenario(targets=[{**circ, "start": [0.0, 2.0]}])
    with pytest.raises(sd.ScenarioError, match="disagrees"):
        make_scenario(targets=[{**circ, "start": [0.0, 1.0], "phase": 0.0}])


@pytest.mark.parametrize("name", sd.builtin_scenarios())
def test_builtin_round_trips_through_toml(name):
    sc = sd.load_scenario(name)
    again = sd.parse_scenario(__import__("tomllib").loads(sc.to_toml()))
    assert again.to_dict() == sc.to_dict()


@pytest.mark.parametrize("name", sd.builtin_scenarios())
def test_builtins_start_feasible_and_targets_cross_a_zone(name):
    """Every built-in starts with all robots satisfying every deterministic constraint, and
    some target comes within a zone's clearance during the run (the zones matter): the
    radius plus the widest γ = Φ⁻¹(1 − ε)·√λ_max(Σ) for a sensing zone (a robot on such a
    path must leave it), δ·c_max for a comm zone."""
    sc = sd.load_scenario(name)
    x = sc.robots.start
    for z in sc.sensing_zones:
        assert np.all(risk.sensing_margin(x, z.mean, z.cov, z.radius, z.eps) > 0)
    if sc.comm_zones:
        c = risk.comm_radius(x, sc.robots.comm_range)
        for z in sc.comm_zones:
            assert np.all(risk.comm_margin(x, c, z.mean, z.cov, z.delta, z.eps) > 0)
    paths = np.stack([sc.target_positions(k) for k in range(sc.steps + 1)])  # (T, N, 2)
    close = []
    for z in sc.sensing_zones:
        gamma = risk.risk_quantile(z.eps.min()) * np.sqrt(np.linalg.eigvalsh(z.cov).max())
        close.append(np.linalg.norm(paths - z.mean, axis=-1).min() < z.radius + max(gamma, 0))
    for z in sc.comm_zones:
        close.append(np.linalg.norm(paths - z.mean, axis=-1).min() < z.delta * sc.robots.comm_range)
    assert any(close)


def test_paper_study_settings_match_the_paper():
    s1, s2, s3 = (sd.load_scenario(f"paper-sensing-{i}") for i in (1, 2, 3))
    assert s1.shape == (2, 2, 1, 0) and s1.sensing_zones[0].radius == 2.0
    assert (s1.weights.trace, s1.weights.effort) == (2.0, 0.01)
    assert s2.sensing_zones[0].cov[0, 0] > s1.sensing_zones[0].cov[0, 0]
    assert np.all(s3.sensing_zones[0].eps < s1.sensing_zones[0].eps)
    c1, c2, c3 = (sd.load_scenario(f"paper-comm-{i}") for i in (1, 2, 3))
    assert c1.shape == (4, 2, 0, 1) and c1.weights.effort == 0.002
    assert all(t.motion == "circle" for t in c1.targets)
    assert c2.comm_zones[0].cov[0, 0] > c1.comm_zones[0].cov[0, 0]
    assert c3.comm_zones[0].eps.tolist() == [0.02] * 4
    mixed = sd.load_scenario("paper-mixed")
    assert mixed.shape == (3, 3, 2, 1)
    assert sorted(t.motion for t in mixed.targets) == [
        "circle",
        "constant-velocity",
        "constant-velocity",
    ]


def test_load_scenario_from_path_and_errors(tmp_path):
    p = tmp_path / "mine.toml"
    p.write_text(sd.load_scenario("paper-mixed").to_toml().replace('name = "paper-mixed"\n', ""))
    assert sd.load_scenario(p).name == "mine"  # defaults to the file stem
    with pytest.raises(sd.ScenarioError, match="no such scenario file"):
        sd.load_scenario(tmp_path / "missing.toml")
    with pytest.raises(sd.UnknownNameError, match="paper-mixed"):
        sd.load_scenario("no-such-builtin")
    bad = tmp_path / "bad.toml"
    bad.write_text("dt = = 1")
    with pytest.raises(sd.ScenarioError) as exc:
        sd.load_scenario(bad)
    assert str(exc.value).startswith(f"file = {str(bad)!r}: not valid TOML (")
    folder = tmp_path / "runs.toml"
    folder.mkdir()
    for d in (folder, tmp_path):
        with pytest.raises(sd.ScenarioError, match="is a directory, not a scenario file"):
            sd.load_scenario(d)


def test_rows_message_says_x_y():
    with pytest.raises(sd.ScenarioError, match=r"must be a list of \[x, y\] rows"):
        sd.parse_scenario(_with("robots.start", [1.0, 2.0]))
