"""The scp-dzone command line: outputs, summaries and one-line errors with exit code 2."""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import cvxpy as cp
import numpy as np
import pandas as pd
import pytest

import scp_dzone as sd
from scp_dzone.cli import main
from scp_dzone.loop.simulate import RunSetup
from scp_dzone.reporting.runs import read_run_record

FIXTURES = Path(__file__).parents[1] / "fixtures"


def run_cli(*args: str) -> subprocess.CompletedProcess:
    """Run the real console entry point in a subprocess (no traceback may escape)."""
    return subprocess.run(
        [sys.executable, "-m", "scp_dzone.cli", *args], capture_output=True, text=True, timeout=300
    )


def test_scenarios_lists_every_builtin(capsys):
    assert main(["scenarios"]) == 0
    out = capsys.readouterr().out
    for name in sd.builtin_scenarios():
        assert name in out


def test_formulations_lists_the_registry(capsys):
    expected = {"paper-baseline", "multi-step", "exact-integral", "reference-nlp"}
    expected |= {"risk-neutral", "deterministic", "cantelli", "bonferroni", "decentralised"}
    assert set(sd.formulation_names()) == expected
    assert main(["formulations"]) == 0
    listed = {line.split()[0] for line in capsys.readouterr().out.splitlines() if line.strip()}
    assert listed == expected


def test_run_writes_every_output(tmp_path, capsys):
    out = tmp_path / "run"
    assert (
        main(
            [
                "run",
                "paper-sensing-1",
                "--steps",
                "3",
                "--seed",
                "2",
                "--out",
                str(out),
                "--no-figure",
            ]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "mean trace" in text and "sensing_0" in text and "eps 0.2" in text
    robots = pd.read_parquet(out / "robots.parquet")
    targets = pd.read_parquet(out / "targets.parquet")
    steps = pd.read_parquet(out / "steps.parquet")
    assert {"step", "robot", "x", "y", "ux", "uy", "p_sensing_0"} <= set(robots.columns)
    assert {"step", "target", "x", "y", "x_hat", "y_hat", "P_xx", "P_xy", "P_yy"} <= set(
        targets.columns
    )
    assert {"step", "trace", "objective", "iterations", "solve_ms", "status"} <= set(steps.columns)
    assert len(steps) == 4 and steps.step.tolist() == [0, 1, 2, 3]
    assert len(robots) == 4 * 2
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == 3 and summary["seed"] == 2
    assert "estimate RMSE" in text and "mean NEES" in text and "benign events" in text
    assert summary["rmse"] > 0 and summary["mean_nees"] > 0
    resolved = sd.parse_scenario(tomllib.loads((out / "scenario.toml").read_text()))
    # The scenario as run: the steps run and the seed (the built-in has 60 steps, seed 0).
    assert (resolved.steps, resolved.simulation.seed) == (3, 2)
    run_toml = tomllib.loads((out / "run.toml").read_text())
    assert (run_toml["formulation"], run_toml["seed"], run_toml["steps"]) == (
        "paper-baseline",
        2,
        3,
    )
    defaults = sd.SCPSettings()
    for key, value in run_toml["engine"].items():
        expected = getattr(defaults, key)
        assert value == (list(expected) if isinstance(expected, tuple) else expected), key
    assert run_toml["versions"]["numpy"] == np.__version__
    assert run_toml["versions"]["cvxpy"] == cp.__version__
    assert (
        resolved.to_dict()["sensing_zones"]
        == sd.load_scenario("paper-sensing-1").to_dict()["sensing_zones"]
    )


def test_run_passes_settings_and_writes_a_figure(tmp_path):
    out = tmp_path / "fig"
    assert (
        main(
            [
                "run",
                "paper-mixed",
                "--steps",
                "2",
                "--out",
                str(out),
                "--set",
                "max_iterations=2",
                "--set",
                "curvature='none'",
            ]
        )
        == 0
    )
    steps = pd.read_parquet(out / "steps.parquet")
    assert steps.iterations.iloc[1:].max() <= 2
    assert (out / "trajectories.png").stat().st_size > 10_000


def test_a_builtin_runs_failure_aware_under_realised_danger(tmp_path):
    out = tmp_path / "aware"
    args = ["run", "paper-mixed", "--steps", "3", "--out", str(out), "--no-figure"]
    assert main([*args, "--set", "danger=realised", "--set", "failure_aware=true"]) == 0
    ran = sd.load_scenario(out / "scenario.toml")
    assert ran.simulation.danger == "realised"
    assert read_run_record(out).planner_settings()["failure_aware"] is True
    robots = pd.read_parquet(out / "robots.parquet")
    # Every robot planned in some group at every step after the start (-1: the start).
    assert (robots.loc[robots.step > 0, "group"] >= 0).all()
    assert (robots.loc[robots.step == 0, "group"] == -1).all()


def test_import_config_writes_a_valid_scenario(tmp_path, capsys):
    dest = tmp_path / "imported.toml"
    assert main(["import-config", str(FIXTURES / "authors_config.json"), "-o", str(dest)]) == 0
    sc = sd.load_scenario(dest)
    assert sc.shape == (3, 3, 2, 1)


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["run", "no-such-scenario"], "unknown scenario 'no-such-scenario'"),
        (["run", "missing.toml"], "no such scenario file"),
        (["run", "paper-mixed", "--steps", "-3"], "--steps = -3: must be an integer >= 1"),
        (["run", "paper-mixed", "--steps", "0"], "--steps = 0: must be an integer >= 1"),
        (["run", "paper-mixed", "--formulation", "nope"], "unknown formulation 'nope'"),
        (["run", "paper-mixed", "--set", "shrink=3"], "shrink = 3"),
        (["run", "paper-mixed", "--set", "colour=1"], "colour = 1: not a setting"),
        (["run", "paper-mixed", "--set", "novalue"], "key=value"),
        (["run", "paper-mixed", "--set", "danger=always"], "danger = 'always': must be one of"),
        (["run", "paper-mixed", "--set", "failure_aware=true"], 'needs [simulation] danger = "'),
        (["show", str(FIXTURES / "authors_config.json")], "not valid TOML"),
    ],
)
def test_bad_input_is_one_line_and_exit_code_2(args, needle, capsys):
    # argparse's own errors exit through SystemExit; ours return the code
    try:
        code = main(args)
    except SystemExit as exc:
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert needle in lines[0]


def test_console_entry_point_prints_no_traceback():
    r = run_cli("run", "paper-mixed", "--steps", "-3")
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        "scp-dzone: error: --steps = -3: must be an integer >= 1"
    ]


def test_bad_scenario_file_is_one_line(tmp_path):
    bad = tmp_path / "bad.toml"
    text = sd.load_scenario("paper-sensing-1").to_toml().replace("radius = 2.0", "raduis = 2.0")
    bad.write_text(text)
    r = run_cli("run", str(bad))
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1
    assert "sensing_zones[0].radius" in r.stderr and "raduis" in r.stderr


# ------------------------------------------------------------------ run folders and rules


def snapshot(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` with its bytes: equal snapshots mean nothing was written."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def exit_code(args: list[str]) -> int:
    try:
        return main(args)
    except SystemExit as exc:  # argparse's own errors
        return int(exc.code)


def one_error_line(capsys) -> str:
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1, err
    return err[0]


@pytest.fixture
def no_simulation(monkeypatch):
    """Fail the test if a simulation starts: the rules must be checked before."""

    def refuse(self, **kwargs):
        raise AssertionError("a simulation started before the output rules were checked")

    monkeypatch.setattr(RunSetup, "run", refuse)


def test_default_folders_are_per_run_and_never_clobbered(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    base = ["run", "paper-sensing-1", "--steps", "2", "--no-figure"]
    assert main(base) == 0
    assert main([*base, "--set", "max_iterations=3"]) == 0
    assert main([*base, "--seed", "1"]) == 0
    folders = sorted(p.name for p in (tmp_path / "out" / "runs").iterdir())
    assert len(folders) == 3
    for name in folders:
        rec = read_run_record(tmp_path / "out" / "runs" / name)
        assert name == f"paper-sensing-1-paper-baseline-{rec.settings_hash}-s{rec.seed}"
    capsys.readouterr()
    before = snapshot(tmp_path)
    assert exit_code(base) == 2  # the same run again: its folder is not empty
    assert "is not empty; pass --force" in one_error_line(capsys)
    assert snapshot(tmp_path) == before
    assert main([*base, "--force"]) == 0


def test_run_from_a_run_folder_reproduces_it(tmp_path, capsys):
    first = tmp_path / "first"
    noise = ["--set", "actuation_noise=0.03", "--set", "localization_noise=0.02"]
    args = ["--steps", "5", "--seed", "4", *noise, "--set", "max_iterations=6"]
    assert main(["run", "paper-mixed", *args, "--out", str(first), "--no-figure"]) == 0
    capsys.readouterr()
    again = tmp_path / "again"
    assert main(["run", "--from", str(first), "--out", str(again), "--no-figure"]) == 0
    assert f"rerun identical to {first}/" in capsys.readouterr().out
    # Bit for bit (exact comparison), apart from the wall-clock column solve_ms.
    for name in ("steps", "robots", "targets", "risk"):
        a, b = (pd.read_parquet(d / f"{name}.parquet") for d in (first, again))
        if name == "steps":
            a, b = a.drop(columns="solve_ms"), b.drop(columns="solve_ms")
        pd.testing.assert_frame_equal(a, b, check_exact=True)
    assert (first / "scenario.toml").read_text() == (again / "scenario.toml").read_text()
    assert read_run_record(first).in_force == read_run_record(again).in_force
    # Default output of --from: the sibling RUN_DIR-rerun.
    assert main(["run", "--from", str(first), "--no-figure"]) == 0
    assert (tmp_path / "first-rerun" / "run.toml").is_file()


@pytest.mark.parametrize(
    ("make", "args", "needle"),
    [
        ("file", ["run", "paper-mixed", "--out", "{file}"], "is an existing file"),
        ("file", ["run", "paper-mixed", "--out", "{file}/sub"], "lies under the file"),
        ("file", ["demo", "--out", "{file}"], "is an existing file"),
        ("used", ["run", "paper-mixed", "--out", "{used}"], "is not empty; pass --force"),
        ("run", ["demo", "--out", "{run}"], "is not empty; pass --force"),
        ("run", ["run", "--from", "{run}", "--out", "{run}"], "is the folder being rerun"),
        ("run", ["run", "--from", "{run}", "--steps", "3"], "--from reruns a saved run"),
        ("run", ["run", "paper-mixed", "--from", "{run}"], "drop scenario"),
        ("used", ["run", "--from", "{used}"], "has no run.toml: not a complete run folder"),
        ("none", ["run"], "give a scenario"),
        ("none", ["run", "paper-mixed", "--steps", "0"], "--steps = 0: must be an integer >= 1"),
    ],
)
def test_output_rules_are_one_line_before_any_simulation(
    make, args, needle, tmp_path, capsys, no_simulation
):
    paths = {"file": tmp_path / "file", "used": tmp_path / "used", "run": tmp_path / "run"}
    paths["file"].write_text("keep me")
    paths["used"].mkdir()
    (paths["used"] / "notes.txt").write_text("keep me too")
    simulate_and_save_small_run(paths["run"])
    before = snapshot(tmp_path)
    args = [a.format(**{k: str(v) for k, v in paths.items()}) for a in args]
    assert exit_code(args) == 2
    line = one_error_line(capsys)
    assert line.startswith("scp-dzone: error: ") and needle in line, line
    assert snapshot(tmp_path) == before


def simulate_and_save_small_run(folder: Path) -> None:
    sd.simulate("paper-sensing-1", steps=1).save(folder)


def test_demo_replaces_only_its_own_folder(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out)]) == 0
    assert (out / "trajectories.png").is_file() and (out / "run.toml").is_file()
    assert main(["demo", "--out", str(out)]) == 0  # an earlier demo: replaced
    capsys.readouterr()
    other = tmp_path / "other"
    simulate_and_save_small_run(other)
    before = snapshot(other)
    assert exit_code(["demo", "--out", str(other)]) == 2
    assert "is not empty; pass --force" in one_error_line(capsys)
    assert snapshot(other) == before


def test_console_entry_point_refuses_a_file_as_output(tmp_path):
    target = tmp_path / "results.txt"
    target.write_text("precious")
    r = run_cli("run", "paper-mixed", "--steps", "2", "--out", str(target))
    assert r.returncode == 2
    assert r.stderr.splitlines() == [
        f"scp-dzone: error: --out = '{target}': is an existing file, not a folder"
    ]
    assert r.stdout == "" and target.read_text() == "precious"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results.txt"]


def test_planner_table_of_a_scenario_file_and_its_overrides(tmp_path):
    text = sd.load_scenario("paper-sensing-1").to_toml()
    path = tmp_path / "tabled.toml"
    path.write_text(text + '\n[planner]\nformulation = "multi-step"\nhorizon = 2\n')
    base = ["run", str(path), "--steps", "1", "--no-figure"]
    assert main([*base, "--out", str(tmp_path / "a")]) == 0
    a = read_run_record(tmp_path / "a")
    assert a.formulation == "multi-step" and a.settings["horizon"] == 2
    assert main([*base, "--set", "horizon=3", "--out", str(tmp_path / "b")]) == 0
    assert read_run_record(tmp_path / "b").settings["horizon"] == 3
    # Another formulation: the table's settings are not its own, its defaults apply.
    assert main([*base, "--formulation", "paper-baseline", "--out", str(tmp_path / "c")]) == 0
    c = read_run_record(tmp_path / "c")
    assert c.formulation == "paper-baseline" and "horizon" not in c.settings
    assert c.engine == sd.Planner("paper-sensing-1").settings_in_force()["engine"]
