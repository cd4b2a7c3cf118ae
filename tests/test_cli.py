"""The scp-dzone command line: outputs, summaries and one-line errors with exit code 2."""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import pandas as pd
import pytest

import scp_dzone as sd
from scp_dzone.cli import main

FIXTURES = Path(__file__).parent / "fixtures"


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
    expected |= {"risk-neutral", "deterministic"}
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
    resolved = sd.parse_scenario(tomllib.loads((out / "scenario.toml").read_text()))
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
        (["run", "paper-mixed", "--steps", "-3"], "--steps = -3: must be >= 0"),
        (["run", "paper-mixed", "--formulation", "nope"], "unknown formulation 'nope'"),
        (["run", "paper-mixed", "--set", "shrink=3"], "shrink = 3"),
        (["run", "paper-mixed", "--set", "colour=1"], "colour = 1: not a setting"),
        (["run", "paper-mixed", "--set", "novalue"], "key=value"),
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
    assert r.stderr.strip().splitlines() == ["scp-dzone: error: --steps = -3: must be >= 0"]


def test_bad_scenario_file_is_one_line(tmp_path):
    bad = tmp_path / "bad.toml"
    text = sd.load_scenario("paper-sensing-1").to_toml().replace("radius = 2.0", "raduis = 2.0")
    bad.write_text(text)
    r = run_cli("run", str(bad))
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1
    assert "sensing_zones[0].radius" in r.stderr and "raduis" in r.stderr
