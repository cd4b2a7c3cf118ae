"""Scenario files are lossless: load → dump → load is the identity for every field.

The generators below are keyed by (dataclass, field) and the list of fields is read from
the dataclasses themselves, so a field added to any scenario dataclass without a generator
fails :func:`test_every_scenario_field_has_a_generator`, and one whose generator leaves it
at its default fails the round-trip test.
"""

from __future__ import annotations

import ast
import dataclasses
import math
import pickle
import tomllib
import typing
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import scp_dzone as sd
from scp_dzone.maths.sensing import SensorModel
from scp_dzone.maths.sources import DISTRIBUTIONS
from scp_dzone.scenario import model as scenario_model
from scp_dzone.scenario.model import (
    CommZone,
    Dynamics,
    Estimator,
    PlannerDefaults,
    Robots,
    Scenario,
    SensingZone,
    Simulation,
    Target,
    Weights,
)
from tests.conftest import make_scenario


def _classes(root: type) -> set[type]:
    """Every dataclass reachable from ``root`` through its fields' type hints."""
    seen: set[type] = set()

    def walk(tp: typing.Any) -> None:
        if dataclasses.is_dataclass(tp) and isinstance(tp, type):
            if tp not in seen:
                seen.add(tp)
                for hint in typing.get_type_hints(tp, vars(scenario_model)).values():
                    walk(hint)
        for arg in typing.get_args(tp):
            walk(arg)

    walk(root)
    return seen


# ------------------------------------------------------------------- generators


def _num(lo: float, hi: float, *, avoid: float | None = None) -> st.SearchStrategy[float]:
    s = st.floats(lo, hi, allow_nan=False, allow_infinity=False)
    return s if avoid is None else s.filter(lambda v: v != avoid)


def _point(lo: float = -5.0, hi: float = 5.0) -> st.SearchStrategy[list[float]]:
    return st.lists(_num(lo, hi), min_size=2, max_size=2)


@st.composite
def _cov(draw) -> list[list[float]]:
    a, c = draw(_num(0.001, 2.0)), draw(_num(0.001, 2.0))
    b = draw(_num(-0.9, 0.9)) * math.sqrt(a * c)
    return [[a, b], [b, c]]


@st.composite
def _workspace(draw) -> list[list[float]]:
    lo = [draw(_num(-10.0, 5.0)) for _ in range(2)]
    return [[v, v + draw(_num(0.01, 20.0))] for v in lo]


_matrix = st.lists(st.lists(_num(-2.0, 2.0), min_size=2, max_size=2), min_size=2, max_size=2)
_eps = _num(0.001, 0.999)
_key = st.from_regex(r"[a-z][a-z0-9_]{0,10}", fullmatch=True).filter(lambda k: k != "formulation")
_scalar = st.one_of(
    st.integers(-(10**6), 10**6),
    st.floats(allow_nan=False),
    st.booleans(),
    st.text(st.characters(blacklist_categories=("Cs",)), max_size=8),
)
_setting = st.one_of(
    _scalar, st.lists(_scalar, max_size=3), st.lists(st.lists(_scalar), max_size=2)
)


def _per_robot_eps(M: int) -> st.SearchStrategy:
    return st.one_of(_eps, st.lists(_eps, min_size=M, max_size=M))


#: A zone's true source law; :func:`_with_law` keeps the keys of one law (a mixture of the
#: first len(weights) means and covs, its mean and cov left out: they are its moments).
_LAW = {
    "distribution": st.sampled_from(DISTRIBUTIONS),
    "dof": _num(2.01, 100.0),
    "weights": st.lists(_num(0.05, 1.0), min_size=1, max_size=3),
    "means": st.lists(_point(), min_size=3, max_size=3),
    "covs": st.lists(_cov(), min_size=3, max_size=3),
}


def _with_law(zone: dict[str, typing.Any], law: str) -> dict[str, typing.Any]:
    z = {k: v for k, v in zone.items() if k not in _LAW}
    z["distribution"] = law
    if law == "student-t":
        z["dof"] = zone["dof"]
    if law == "mixture":
        K, total = len(zone["weights"]), sum(zone["weights"])
        del z["mean"], z["cov"]
        z["weights"] = [w / total for w in zone["weights"]]
        z["means"], z["covs"] = zone["means"][:K], zone["covs"][:K]
    return z


#: One generator per field: a strategy, or a function of the robot count M for the
#: entries whose shape depends on it. Tables are built from these in :func:`_scenario`.
GENERATORS: dict[type, dict[str, typing.Any]] = {
    Scenario: {
        "name": st.text(st.characters(blacklist_categories=("Cs",)), min_size=1).filter(
            lambda s: s != "scenario"
        ),
        "dt": _num(0.01, 5.0),
        "steps": st.integers(1, 10**6),
        "robots": Robots,
        "estimator": Estimator,
        "sensor": SensorModel,
        "weights": Weights,
        "targets": Target,
        "sensing_zones": SensingZone,
        "comm_zones": CommZone,
        "dynamics": Dynamics,
        "simulation": Simulation,
        "planner": PlannerDefaults,
    },
    Robots: {
        "start": lambda M: st.lists(_point(), min_size=M, max_size=M),
        "u_max": _num(0.01, 3.0, avoid=0.3),
        "comm_range": _num(0.1, 5.0),
        "min_separation": _num(0.01, 3.0),
        "workspace": _workspace(),
    },
    Estimator: {
        "process_noise": _num(1e-4, 2.0, avoid=0.05),
        "initial_cov": _num(1e-3, 9, avoid=1),
    },
    SensorModel: {
        "range_peak": _num(0.1, 50.0, avoid=15.0),
        "range_decay": _num(0.0, 2.0, avoid=0.2),
        "bearing_peak": _num(0.1, 50.0, avoid=15.0),
        "bearing_decay": _num(0.0, 2.0, avoid=0.2),
        "min_range": _num(0.01, 3.0, avoid=sd.scenario.SCENARIO_MIN_RANGE),
    },
    Weights: {"trace": _num(0.0, 10.0, avoid=2.0), "effort": _num(0.0, 1.0, avoid=0.01)},
    Target: {  # the two motions share the table; each motion reads its own fields
        "motion": st.sampled_from(sorted(scenario_model.MOTION_FIELDS)),
        "start": _point(),
        "velocity": _point(-1.0, 1.0),
        "center": _point(),
        "radius": _num(0.05, 3.0),
        "speed": _num(-1.0, 1.0),
        "phase": _num(-3.0, 3.0, avoid=0.0),
        "initial_mean": _point(),
    },
    SensingZone: {
        "mean": _point(),
        "cov": _cov(),
        "radius": _num(0.05, 3.0),
        "eps": _per_robot_eps,
        **_LAW,
    },
    CommZone: {
        "mean": _point(),
        "cov": _cov(),
        "delta": _num(0.01, 2.0),
        "eps": _per_robot_eps,
        **_LAW,
    },
    Dynamics: {"Phi": _matrix, "Lambda": _matrix},
    Simulation: {
        "seed": st.integers(1, 2**40),
        "localization_noise": _num(1e-6, 1.0),
        "actuation_noise": _num(1e-6, 1.0),
        "danger": st.sampled_from(["observe", "realised"]),
        "source": st.just("per-step"),
        "sensor_failure": st.just("while-inside"),
        "source_seed": st.integers(1, 2**40),
    },
    PlannerDefaults: {
        "formulation": st.sampled_from(sd.formulation_names()),
        "settings": st.dictionaries(_key, _setting, min_size=1, max_size=4),
    },
}


def _strategy(gen: typing.Any, M: int) -> st.SearchStrategy:
    return gen(M) if callable(gen) and not isinstance(gen, st.SearchStrategy) else gen


@st.composite
def _table(draw, cls: type, M: int, skip: tuple[str, ...] = ()) -> dict[str, typing.Any]:
    return {
        k: draw(_strategy(g, M))
        for k, g in GENERATORS[cls].items()
        if k not in skip and not isinstance(g, type)
    }


@st.composite
def _target(draw, motion: str) -> dict[str, typing.Any]:
    t = draw(_table(Target, 1))
    keep = {"motion", "initial_mean", *scenario_model.MOTION_FIELDS[motion]}
    return {**{k: v for k, v in t.items() if k in keep}, "motion": motion}


@st.composite
def _scenario(draw) -> dict[str, typing.Any]:
    """A scenario dictionary with every field of every table set (both motions, both zone
    kinds, every source law, per-robot ε, a [planner] table)."""
    M = draw(st.integers(1, 4))
    d = draw(_table(Scenario, M))
    for key, cls in (("robots", Robots), ("estimator", Estimator), ("sensor", SensorModel)):
        d[key] = draw(_table(cls, M))
    for key, cls in (("weights", Weights), ("dynamics", Dynamics), ("simulation", Simulation)):
        d[key] = draw(_table(cls, M))
    motions = [
        "constant-velocity",
        "circle",
        *draw(st.lists(st.sampled_from(["circle"]), max_size=2)),
    ]
    d["targets"] = [draw(_target(m)) for m in motions]
    for key, cls in (("sensing_zones", SensingZone), ("comm_zones", CommZone)):
        zones = draw(st.lists(_table(cls, M), min_size=2, max_size=3))
        laws = ["student-t", "mixture", *(z["distribution"] for z in zones[2:])]
        d[key] = [_with_law(z, law) for z, law in zip(zones, laws, strict=True)]
    if M > 1:  # ε per robot, not all equal, in at least one zone
        d["sensing_zones"][0]["eps"] = [0.05 + 0.9 * i / (M - 1) for i in range(M)]
    p = draw(_table(PlannerDefaults, M))
    d["planner"] = {"formulation": p["formulation"], **p["settings"]}
    return d


# ------------------------------------------------------------------- checks


def _defaults() -> dict[type, dict[str, typing.Any]]:
    """Each field's value when its TOML entry is absent (None: the entry is required)."""
    minimal = make_scenario()
    out: dict[type, dict[str, typing.Any]] = {}
    for cls in _classes(Scenario):
        found = {
            Scenario: minimal,
            Robots: minimal.robots,
            Estimator: minimal.estimator,
            SensorModel: minimal.sensor,
            Weights: minimal.weights,
            Dynamics: minimal.dynamics,
            Simulation: minimal.simulation,
            PlannerDefaults: minimal.planner,
        }.get(cls)
        out[cls] = {}
        for f in dataclasses.fields(cls):
            if found is not None and f.name not in ("name", "dt", "steps", "robots", "targets"):
                out[cls][f.name] = getattr(found, f.name)
            elif f.default is not dataclasses.MISSING:
                out[cls][f.name] = f.default
    return out


DEFAULTS = _defaults()


def _equal(a: typing.Any, b: typing.Any) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.shape(a) == np.shape(b) and bool(np.array_equal(a, b))
    return a == b


def _instances(obj: typing.Any, found: dict[type, list]) -> None:
    if dataclasses.is_dataclass(obj):
        found.setdefault(type(obj), []).append(obj)
        for f in dataclasses.fields(obj):
            _instances(getattr(obj, f.name), found)
    elif isinstance(obj, tuple):
        for x in obj:
            _instances(x, found)


def _assert_every_field_set(s: Scenario) -> None:
    found: dict[type, list] = {}
    _instances(s, found)
    assert set(found) == _classes(Scenario)
    for cls, objs in found.items():
        for name, default in DEFAULTS[cls].items():
            set_somewhere = any(not _equal(getattr(o, name), default) for o in objs)
            assert set_somewhere, f"{cls.__name__}.{name} left at its default {default!r}"


def test_every_scenario_field_has_a_generator():
    for cls in _classes(Scenario):
        names = {f.name for f in dataclasses.fields(cls)}
        assert set(GENERATORS.get(cls, {})) == names, cls.__name__


@given(_scenario())
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_load_dump_load_is_the_identity_and_dump_is_stable(d):
    s = sd.parse_scenario(d)
    _assert_every_field_set(s)
    text = s.to_toml()
    again = sd.parse_scenario(tomllib.loads(text))
    assert again == s
    assert again.to_toml() == text
    # Scenarios travel to process-pool and Dask workers: pickling must keep every field.
    assert pickle.loads(pickle.dumps(s)) == s


def test_saved_min_range_and_comm_range_survive():
    """The loss that made a rerun differ: ``[sensor] min_range`` was not written."""
    s = make_scenario(sensor={"min_range": 1.0}, robots={"comm_range": 2.5})
    again = sd.parse_scenario(tomllib.loads(s.to_toml()))
    assert again.sensor.min_range == 1.0 and again.robots.comm_range == 2.5


@pytest.mark.parametrize("name", sd.builtin_scenarios())
def test_builtins_round_trip(name):
    s = sd.load_scenario(name)
    again = sd.parse_scenario(tomllib.loads(s.to_toml()), name=name)
    assert again == s and again.to_toml() == s.to_toml()


def test_equality_compares_arrays_by_value():
    a, b = make_scenario(), make_scenario()
    assert a == b and hash(a) == hash(b) and a is not b
    moved = make_scenario(robots={"start": [[-2.0, 1e-12]]})
    assert moved != a
    circle = {"motion": "circle", "center": [0.0, 0.0], "radius": 1.0, "speed": 0.1}
    assert make_scenario(targets=[circle]) != make_scenario(targets=[{**circle, "phase": 1.0}])
    assert make_scenario(planner={"horizon": 2}) != make_scenario(planner={"horizon": 3})
    assert a != "not a scenario"


def test_circle_given_by_start_writes_its_phase():
    circle = {"motion": "circle", "center": [1.0, 0.0], "radius": 2.0, "speed": 0.1}
    s = make_scenario(targets=[{**circle, "start": [1.0, 2.0]}])
    assert s.targets[0].phase == pytest.approx(math.pi / 2)
    d = s.to_dict()["targets"][0]
    assert "start" not in d and d["phase"] == s.targets[0].phase
    assert sd.parse_scenario(tomllib.loads(s.to_toml())) == s


def test_scenario_modules_import_without_a_circle():
    """The model does not import the parser or the importers, and no scenario module hides
    an import inside a function."""
    pkg = Path(sd.__file__).parent / "scenario"
    edges = {}
    for name in ("load", "model", "validation", "authors"):
        tree = ast.parse((pkg / f"{name}.py").read_text(encoding="utf-8"))
        top = {n for n in tree.body if isinstance(n, ast.Import | ast.ImportFrom)}
        nested = [
            n for n in ast.walk(tree) if isinstance(n, ast.Import | ast.ImportFrom) and n not in top
        ]
        assert not nested, f"scenario/{name}.py imports inside a function"
        edges[name] = {
            n.module.removeprefix("scp_dzone.scenario.")
            for n in top
            if isinstance(n, ast.ImportFrom) and (n.module or "").startswith("scp_dzone.scenario.")
        }
    assert "load" not in edges["model"]
    assert not {"authors", "followup"} & (edges["model"] | edges["load"])
    assert not {"load", "model"} & edges["validation"]


def test_zone_built_in_code_gets_one_eps_per_robot():
    z = SensingZone(mean=np.zeros(2), cov=np.eye(2), radius=1.0, eps=0.2)
    s = make_scenario().replace(sensing_zones=(z,))
    assert s.sensing_zones[0].eps.shape == (1,) and s.sensing_zones[0].eps[0] == 0.2
