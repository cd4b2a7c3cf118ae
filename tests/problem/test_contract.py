"""The planner's side of the formulation contract: the registry at run time, a class in
place of a name, the settings in force, the scenario's planner defaults, and the one-line
error for an unknown setting."""

from __future__ import annotations

import dataclasses
import tomllib

import numpy as np
import pytest
import tomli_w

import scp_dzone as sd
from scp_dzone import formulations
from scp_dzone.engine.settings import SCPSettings
from scp_dzone.formulations.risk_neutral import RiskNeutral
from scp_dzone.formulations.tracking import TrackingSettings
from scp_dzone.loop.planner import plain_settings
from scp_dzone.loop.simulate import prepare_rerun
from scp_dzone.testing.instances import bench_scenario, feasible_states, make_scenario


class _Renamed(RiskNeutral):
    """A formulation defined in a running process (a copy of risk-neutral)."""

    name = "renamed-for-test"


@dataclasses.dataclass(frozen=True, kw_only=True)
class _WithNoneSettings(TrackingSettings):
    """risk-neutral's settings and one that defaults to None (derived, say, from the
    scenario)."""

    label: str | None = None


class _WithNone(RiskNeutral):
    """A formulation with a setting that defaults to None."""

    name = "with-none-for-test"
    Settings = _WithNoneSettings


def test_register_at_run_time_is_seen_at_once():
    assert _Renamed.name not in sd.formulation_names()
    formulations.register(_Renamed)
    try:
        assert _Renamed.name in sd.formulation_names()
        planner = sd.Planner(bench_scenario(), formulation=_Renamed.name)
        assert isinstance(planner.formulation, _Renamed) and planner.name == _Renamed.name
        with pytest.raises(ValueError, match="taken"):
            formulations.register(_Renamed)
    finally:
        del formulations.REGISTRY[_Renamed.name]
    assert _Renamed.name not in sd.formulation_names()


def test_a_class_in_place_of_a_name_needs_no_registration():
    sc = bench_scenario()
    a = sd.Planner(sc, formulation=_Renamed)
    b = sd.Planner(sc, formulation="risk-neutral")
    x, z, P = feasible_states(sc, 1)[0]
    np.testing.assert_array_equal(a.plan(x, z, P).u, b.plan(x, z, P).u)
    assert a.name == "renamed-for-test"


@pytest.mark.parametrize(
    ("name", "kw"),
    [
        ("paper-baseline", {}),
        ("multi-step", {"horizon": 2, "max_iterations": 12}),
        ("exact-integral", {"start": "iterate", "radius_init": 0.1}),
        ("deterministic", {"effort": "squared", "fallback_solvers": ("SCS",)}),
        ("reference-nlp", {"tol": 1e-9}),
    ],
)
def test_settings_in_force_are_complete_toml_ready_and_reproduce_the_planner(name, kw):
    sc = bench_scenario()
    rec = sd.Planner(sc, formulation=name, **kw).settings_in_force()
    assert rec["formulation"] == name
    planner = sd.Planner(sc, formulation=name, **kw)
    derived = {f for f in SCPSettings.field_names() if getattr(planner.settings, f) is None}
    assert set(rec["engine"]) == SCPSettings.field_names() - derived  # defaults included
    assert derived <= {"radius_init", "radius_max"}  # from the scenario's u_max
    for key, value in kw.items():
        section = "engine" if key in SCPSettings.field_names() else "settings"
        assert rec[section][key] == (list(value) if isinstance(value, tuple) else value)
    tomli_w.dumps(rec)  # plain values only
    again = sd.Planner(sc, formulation=rec["formulation"], **rec["engine"], **rec["settings"])
    assert again.settings_in_force() == rec


def test_the_scenario_names_the_default_formulation_and_its_settings():
    sc = make_scenario(planner={"formulation": "multi-step", "horizon": 2, "max_iterations": 7})
    p = sd.Planner(sc)
    assert p.name == "multi-step" and p.formulation.horizon == 2
    assert p.settings.max_iterations == 7
    # keyword settings override the table
    assert sd.Planner(sc, horizon=4).formulation.horizon == 4
    # another formulation takes the table's settings it accepts (engine ones here), not horizon
    other = sd.Planner(sc, formulation="paper-baseline")
    assert other.name == "paper-baseline" and other.settings.max_iterations == 7
    assert (
        other.settings_in_force()["settings"]
        == sd.Planner(make_scenario(), formulation="paper-baseline").settings_in_force()["settings"]
    )
    # no table, no name: paper-baseline
    assert sd.Planner(bench_scenario()).name == "paper-baseline"
    # a table that names no formulation sets paper-baseline's defaults
    table = make_scenario(planner={"max_iterations": 5})
    assert sd.Planner(table).settings.max_iterations == 5
    assert sd.Planner(table, formulation="risk-neutral").settings.max_iterations == 5
    # a model setting the scenario's objective needs (an imported config's effort) carries over
    squared = make_scenario(planner={"effort": "squared"})
    for name in ("risk-neutral", "deterministic", "exact-integral", "multi-step"):
        assert sd.Planner(squared, formulation=name).formulation.settings.effort == "squared"
    # a class in place of the name the table gives takes the table's settings too
    named = make_scenario(planner={"formulation": "risk-neutral", "max_iterations": 4})
    assert sd.Planner(named, formulation=RiskNeutral).settings.max_iterations == 4


def test_unknown_setting_lists_the_engine_and_formulation_keys():
    with pytest.raises(sd.SettingsError) as err:
        sd.Planner(bench_scenario(), formulation="risk-neutral", horizon=3)
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith("horizon = 3: not a setting of 'risk-neutral'")
    for key in ("effort", "surrogate", "curvature", "max_iterations", "slack_penalty"):
        assert key in msg
    with pytest.raises(sd.SettingsError, match=r"engine settings: .*infeasible"):
        sd.Planner(bench_scenario(), formulation="reference-nlp", curvature="none")


@pytest.mark.parametrize("label", [None, "given"])
def test_a_setting_that_defaults_to_none_is_recorded_by_its_absence_and_restored(label, tmp_path):
    """TOML has no null: a setting at None is left out of the settings in force and of
    run.toml, and the rerun restores it as None; a value given is recorded and restored."""
    sc = bench_scenario()
    kw = {} if label is None else {"label": label}
    formulations.register(_WithNone)
    try:
        planner = sd.Planner(sc, formulation=_WithNone.name, **kw)
        assert planner.formulation.settings.label == label
        in_force = planner.settings_in_force()
        assert ("label" in in_force["settings"]) == (label is not None)
        run = sd.simulate(sc, _WithNone.name, steps=1, seed=0, **kw)
        folder = run.save(tmp_path / "run")
        written = tomllib.loads((folder / "run.toml").read_text())["settings"]
        assert written == in_force["settings"] and written.get("label") == label
        again = prepare_rerun(folder).planner
        assert again.formulation.settings == planner.formulation.settings
        assert again.formulation.settings.label == label
        assert again.settings_in_force() == in_force
    finally:
        del formulations.REGISTRY[_WithNone.name]


def test_a_setting_at_none_is_recorded_only_when_none_is_its_default():
    """Left out, a setting takes its default on a rerun: a None that is not the default
    could not be restored, so recording it is a one-line error naming the setting."""

    @dataclasses.dataclass(frozen=True, kw_only=True)
    class Loose:
        level: int | None = 3
        derived: float | None = None

    assert plain_settings(Loose()) == {"level": 3}
    assert plain_settings(Loose(derived=0.5)) == {"level": 3, "derived": 0.5}
    with pytest.raises(sd.SettingsError, match=r"^level = None: cannot be recorded") as err:
        plain_settings(Loose(level=None))
    assert "\n" not in str(err.value)
