"""Any registered formulation, with settings, is a variant of the ``formulations``,
``tradeoff`` and ``resilience`` studies, a plugin's included, in every kind of worker."""

from __future__ import annotations

import json
import multiprocessing
import os
import subprocess
import sys
import tomllib

import pandas as pd
import pytest

from scp_dzone.cli import main
from scp_dzone.errors import SettingsError, UnknownNameError
from scp_dzone.problem.registry import ENV_VAR, load_plugins
from scp_dzone.studies.compare import FORMULATIONS, TRADEOFF
from scp_dzone.studies.resilience import STUDY as RESILIENCE
from scp_dzone.studies.runner import Backend, run_study
from scp_dzone.studies.study import parse_grid_overrides
from scp_dzone.studies.variants import VARIANTS, Variant, parse_variant
from tests.plugin_support import PLUGIN_FORMULATION

#: One short run per variant.
SMALL = ["--set", "scenario=paper-mixed", "--set", "steps=2"]


def _code(argv: list[str]) -> int:
    try:
        return main(argv)
    except SystemExit as exc:
        return exc.code


def test_variant_texts_name_a_formulation_and_its_settings(plugin_file):
    assert parse_variant("multi-step:horizon=3") == Variant(
        "multi-step:horizon=3", "multi-step", {"horizon": 3}
    )
    v = parse_variant(" paper-baseline:surrogate=information:max_iterations=10 ")
    assert v.label == "paper-baseline:surrogate=information:max_iterations=10"
    assert v.settings == {"surrogate": "information", "max_iterations": 10}
    for name, (formulation, settings) in VARIANTS.items():  # the named variants stay
        assert parse_variant(name) == Variant(name, formulation, settings)
    with pytest.raises(UnknownNameError, match=f"'{PLUGIN_FORMULATION}'.*--plugin"):
        parse_variant(PLUGIN_FORMULATION)
    load_plugins([str(plugin_file)])
    assert parse_variant(f"{PLUGIN_FORMULATION}:shift=0.5").settings == {"shift": 0.5}
    for text, needle in [
        ("multi-step:horizn=3", "'horizn' is not a setting of multi-step"),
        ("multi-step:horizon=0", "horizon = 0: must be an integer >= 1"),
        ("multi-step:horizon", "must look like key=value"),
        ("multi-step:horizon=2:horizon=3", "'horizon' is given twice"),
        (f"{PLUGIN_FORMULATION}:shift=-1.0", "shift = -1.0: must be a float >= 0"),
        ("paper-baseline:max_iterations=0", "max_iterations = 0"),
        ("", "must be a formulation name"),
    ]:
        with pytest.raises(SettingsError, match=needle):
            parse_variant(text)


def test_set_splits_values_at_commas_outside_brackets_and_keeps_variant_texts():
    over = parse_grid_overrides(["formulation=multi-step:horizon=3, risk-neutral,x:t=(1, 2)"])
    assert over == {"formulation": ("multi-step:horizon=3", "risk-neutral", "x:t=(1, 2)")}
    assert parse_grid_overrides(["x=(1, 2),'a,b'"]) == {"x": ((1, 2), "a,b")}
    axes, _ = FORMULATIONS.grid(quick=True, overrides={"formulation": ("multi-step:horizon=2",)})
    assert axes["variant"] == ("multi-step:horizon=2",)
    assert FORMULATIONS.grid(quick=True)[0]["variant"] == tuple(VARIANTS)  # the default list
    with pytest.raises(SettingsError, match="names the axis 'variant'"):
        FORMULATIONS.grid(overrides={"variant": ("deterministic",), "formulation": ("x",)})


def test_a_bad_variant_is_one_line_before_any_cell(plugin_file, tmp_path, capsys):
    for study, text, needle in [
        ("formulations", "nope", "unknown formulation 'nope'"),
        ("formulations", PLUGIN_FORMULATION, f"unknown formulation '{PLUGIN_FORMULATION}'"),
        ("tradeoff", "multi-step:horizn=3", "'horizn' is not a setting of multi-step"),
        ("resilience", "paper-baseline:surrogate", "must look like key=value"),
    ]:
        out = tmp_path / study
        argv = ["study", "run", study, "--quick", "--jobs", "1", "--out", str(out)]
        assert _code([*argv, "--set", f"formulation=paper-baseline,{text}"]) == 2
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and needle in lines[0], lines
        assert not out.exists()


def test_formulations_study_runs_exactly_the_variants_given(plugin_file, tmp_path, capsys):
    out = tmp_path / "formulations"
    argv = ["study", "run", "formulations", "--quick", "--jobs", "1", "--out", str(out)]
    argv += ["--plugin", str(plugin_file), *SMALL]
    assert main([*argv, "--set", f"formulation=paper-baseline,{PLUGIN_FORMULATION}"]) == 0
    assert f"| paper-mixed | {PLUGIN_FORMULATION} " in capsys.readouterr().out
    res = pd.read_parquet(out / "results.parquet")
    assert list(res["variant"]) == ["paper-baseline", PLUGIN_FORMULATION]
    assert list(res["formulation"]) == ["paper-baseline", PLUGIN_FORMULATION]
    assert (res["error"] == "").all() and (res["steps"] == 2).all()
    table = pd.read_csv(out / "table.csv")
    assert list(table["variant"]) == ["paper-baseline", PLUGIN_FORMULATION]
    # The same formulation under another name plans the same runs.
    same = ["mean_trace", "rmse", "max_risk_ratio", "mean_iterations"]
    assert res[same].iloc[0].tolist() == res[same].iloc[1].tolist()
    doc = tomllib.loads((out / "study.toml").read_text())
    assert doc["plugins"] == [str(plugin_file.resolve())]


def test_a_variant_with_settings_runs_with_those_settings(plugin_file, tmp_path):
    text = f"{PLUGIN_FORMULATION}:shift=0.5:max_iterations=3"
    small = {"scenario": ("paper-sensing-1",), "eps": (0.3,), "steps": (2,)}
    runs = {
        "tradeoff": run_study(
            TRADEOFF,
            quick=True,
            out=tmp_path / "tradeoff",
            overrides={**small, "formulation": (text, "multi-step:horizon=2")},
            backend=Backend(jobs=1),
            plugins=[str(plugin_file)],
            progress=False,
        ),
        "resilience": run_study(
            RESILIENCE,
            quick=True,
            out=tmp_path / "resilience",
            overrides={**small, "formulation": (text,), "source_seed": (0,)},
            backend=Backend(jobs=1),  # no plugins=: those loaded here already
            progress=False,
        ),
    }
    for name, run in runs.items():
        assert run.ok, run.results["error"].tolist()
        rows = run.results[run.results["formulation"] == text]
        assert len(rows) >= 1, name  # resilience: an unaware and a failure-aware run
        for _, row in rows.iterrows():
            settings, engine = json.loads(row["settings"]), json.loads(row["engine"])
            assert settings["shift"] == 0.5 and settings["effort"] == "norm", name
            assert engine["max_iterations"] == 3, name
            assert row["mean_iterations" if name == "tradeoff" else "robot_steps"] > 0
        table = next(iter(run.tables.values()))
        assert text in set(table["formulation"]), name
        doc = tomllib.loads((run.out / "study.toml").read_text())
        assert doc["plugins"] == [str(plugin_file.resolve())]
    tradeoff = runs["tradeoff"].results.set_index("formulation")
    assert json.loads(tradeoff.loc["multi-step:horizon=2", "settings"])["horizon"] == 2
    assert (tradeoff["mean_iterations"] <= 3).loc[text]


@pytest.mark.parametrize("method", ["spawn", "forkserver"])
def test_spawned_workers_import_the_plugins(plugin_file, tmp_path, method):
    if method not in multiprocessing.get_all_start_methods():
        pytest.skip(f"no {method} on this platform")
    run = run_study(
        FORMULATIONS,
        quick=True,
        out=tmp_path,
        overrides={
            "formulation": ("paper-baseline", PLUGIN_FORMULATION),
            "scenario": ("paper-mixed",),
            "steps": (1,),
        },
        backend=Backend(jobs=2, start_method=method),
        plugins=[str(plugin_file)],
        progress=False,
    )
    assert run.timing["backend"] == f"local pool ({method})"
    assert run.ok, run.results["error"].tolist()
    assert list(run.results["variant"]) == ["paper-baseline", PLUGIN_FORMULATION]


def test_dask_workers_import_the_plugins(plugin_file, tmp_path):
    pytest.importorskip("distributed")
    run = run_study(
        FORMULATIONS,
        quick=True,
        out=tmp_path,
        overrides={
            "formulation": (PLUGIN_FORMULATION,),
            "scenario": ("paper-mixed",),
            "steps": (1,),
        },
        backend=Backend(dask_workers=1),
        plugins=[str(plugin_file)],
        progress=False,
    )
    assert run.ok, run.results["error"].tolist()


def test_study_with_a_plugin_in_a_fresh_process(plugin_file, tmp_path):
    out = tmp_path / "out"
    env = {k: v for k, v in os.environ.items() if k != ENV_VAR}
    # Every DeprecationWarning shown: Python 3.12+ warns when a multi-threaded process forks.
    cli = [sys.executable, "-W", "always::DeprecationWarning", "-m", "scp_dzone.cli"]
    cmd = [*cli, "study", "run", "formulations", "--quick"]
    cmd += ["--jobs", "2", "--out", str(out), "--plugin", str(plugin_file), *SMALL]
    cmd += ["--set", f"formulation={PLUGIN_FORMULATION},multi-step:horizon=2"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=tmp_path, env=env)
    assert r.returncode == 0, r.stderr
    assert "fork()" not in r.stderr, r.stderr
    if sys.platform.startswith("linux"):
        assert "local pool (forkserver)" in r.stdout
    res = pd.read_parquet(out / "results.parquet")
    assert list(res["variant"]) == [PLUGIN_FORMULATION, "multi-step:horizon=2"]
    assert (res["error"] == "").all()
