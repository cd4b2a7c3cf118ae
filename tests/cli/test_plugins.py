"""Plugins: a formulation in a module outside the repository, installed nowhere, reaches the
command line through ``--plugin`` and ``SCP_DZONE_PLUGINS``; run folders record it."""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib

import pytest

import scp_dzone as sd
from scp_dzone.cli import main
from scp_dzone.errors import SettingsError
from scp_dzone.problem.registry import (
    ENV_VAR,
    formulation_class,
    load_plugins,
    loaded_plugins,
    plugin_module_name,
    plugin_of,
)
from scp_dzone.reporting.runs import read_run_record
from tests.plugin_support import PLUGIN_FORMULATION


def _code(argv: list[str]) -> int:
    try:
        return main(argv)
    except SystemExit as exc:  # argparse's own errors
        return exc.code


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    return lines[0]


def _listed(text: str) -> set[str]:
    return {line.split()[0] for line in text.splitlines() if line.strip()}


def test_a_plugin_file_is_imported_once_under_a_name_of_its_own(plugin_file):
    assert PLUGIN_FORMULATION not in sd.formulation_names()
    before = set(sys.path)
    assert load_plugins([str(plugin_file)]) == [str(plugin_file.resolve())]
    cls = formulation_class(PLUGIN_FORMULATION)
    assert cls.__module__ == plugin_module_name(plugin_file) in sys.modules
    assert plugin_of(cls) == str(plugin_file.resolve())
    assert plugin_of(formulation_class("paper-baseline")) is None
    assert set(sys.path) == before  # the file's folder is not put on sys.path
    # Again, also by another spelling of the path: not imported twice (register would refuse).
    other = os.path.relpath(plugin_file)
    assert load_plugins([other, str(plugin_file)]) == [str(plugin_file.resolve())]
    assert loaded_plugins() == [str(plugin_file.resolve())]


def test_formulations_lists_the_plugins_names(plugin_file, capsys):
    assert main(["formulations"]) == 0
    assert PLUGIN_FORMULATION not in _listed(capsys.readouterr().out)
    assert main(["formulations", "--plugin", str(plugin_file)]) == 0
    out = capsys.readouterr().out
    assert _listed(out) == {*sd.formulation_names()} and PLUGIN_FORMULATION in _listed(out)
    line = next(ln for ln in out.splitlines() if ln.startswith(PLUGIN_FORMULATION))
    assert line.endswith(f"[plugin {plugin_file.resolve()}]")


def test_run_with_a_plugin_formulation_records_the_plugin(plugin_file, tmp_path, capsys):
    plain = tmp_path / "plain"  # before any plugin: the run records none
    assert main(["run", "paper-mixed", "--steps", "1", "--out", str(plain), "--no-figure"]) == 0
    assert tomllib.loads((plain / "run.toml").read_text())["plugins"] == []
    out = tmp_path / "run"
    argv = ["run", "paper-mixed", "--steps", "2", "--plugin", str(plugin_file)]
    argv += ["--formulation", PLUGIN_FORMULATION, "--set", "shift=0.5", "--out", str(out)]
    assert main([*argv, "--no-figure"]) == 0
    assert f"results: {out}/" in capsys.readouterr().out
    record = read_run_record(out)
    assert record.formulation == PLUGIN_FORMULATION and record.settings["shift"] == 0.5
    assert record.plugins == (str(plugin_file.resolve()),)
    doc = tomllib.loads((out / "run.toml").read_text())
    assert doc["plugins"] == [str(plugin_file.resolve())]
    assert sd.SimulationResult.load(out).record.plugins == record.plugins


def test_the_environment_variable_names_plugins_too(plugin_file, tmp_path, monkeypatch, capsys):
    missing = tmp_path / "absent.py"
    monkeypatch.setenv(ENV_VAR, os.pathsep.join(["", str(plugin_file), ""]))
    assert main(["formulations"]) == 0
    assert PLUGIN_FORMULATION in _listed(capsys.readouterr().out)
    out = tmp_path / "run"
    argv = ["run", "paper-mixed", "--steps", "1", "--formulation", PLUGIN_FORMULATION]
    assert main([*argv, "--out", str(out), "--no-figure"]) == 0
    assert read_run_record(out).plugins == (str(plugin_file.resolve()),)
    capsys.readouterr()
    monkeypatch.setenv(ENV_VAR, str(missing))
    assert _code(["scenarios"]) == 2
    line = _one_error_line(capsys)
    assert line.startswith(f"scp-dzone: error: {ENV_VAR} = '{missing}': cannot import")


def test_a_module_name_imports_from_the_current_directory(plugin_file, monkeypatch):
    monkeypatch.chdir(plugin_file.parent)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", os.getcwd())])
    assert load_plugins(["my_risk"]) == ["my_risk"]
    assert formulation_class(PLUGIN_FORMULATION).__module__ == "my_risk"
    assert os.getcwd() not in sys.path


@pytest.mark.parametrize(
    ("spec", "needle"),
    [
        ("nope", "--plugin = 'nope': cannot import (ModuleNotFoundError: No module named 'nope')"),
        ("{dir}/absent.py", "--plugin = '{dir}/absent.py': cannot import (FileNotFoundError"),
        ("{dir}/raises.py", "--plugin = '{dir}/raises.py': cannot import (ZeroDivisionError"),
        ("not a module", "must be a dotted module name or the path of a .py file"),
        ("{dir}/data.txt", "must be a dotted module name or the path of a .py file"),
    ],
)
def test_a_bad_plugin_is_one_line_exit_2_and_no_output(plugin_file, tmp_path, capsys, spec, needle):
    (tmp_path / "raises.py").write_text("x = 1 / 0\n")
    spec, needle = spec.format(dir=tmp_path), needle.format(dir=tmp_path)
    out = tmp_path / "run"
    argv = ["run", "paper-mixed", "--steps", "2", "--plugin", str(plugin_file)]
    argv += ["--plugin", spec, "--formulation", PLUGIN_FORMULATION, "--out", str(out)]
    assert _code(argv) == 2
    line = _one_error_line(capsys)
    assert line.startswith("scp-dzone: error: ") and needle in line
    assert not out.exists()
    with pytest.raises(SettingsError, match=r"cannot import|dotted module name"):
        load_plugins([spec])


def test_an_unknown_formulation_is_one_line_that_suggests_a_plugin(plugin_file, tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["run", "paper-mixed", "--formulation", PLUGIN_FORMULATION, "--out", str(out)]
    assert _code(argv) == 2
    line = _one_error_line(capsys)
    assert f"unknown formulation '{PLUGIN_FORMULATION}'" in line and "--plugin MODULE" in line
    assert not out.exists()


def test_a_rerun_names_the_missing_formulation_and_its_plugin(
    plugin_file, tmp_path, monkeypatch, capsys
):
    from scp_dzone import formulations
    from scp_dzone.problem import registry

    out = tmp_path / "run"
    argv = ["run", "paper-mixed", "--steps", "2", "--plugin", str(plugin_file)]
    argv += ["--formulation", PLUGIN_FORMULATION, "--out", str(out), "--no-figure"]
    assert main(argv) == 0
    capsys.readouterr()
    # A fresh process as far as the registry goes: the plugin's formulation is gone.
    del formulations.REGISTRY[PLUGIN_FORMULATION]
    monkeypatch.setattr(registry, "_LOADED", {})
    sys.modules.pop(plugin_module_name(plugin_file))
    again = tmp_path / "again"
    assert _code(["run", "--from", str(out), "--out", str(again)]) == 2
    line = _one_error_line(capsys)
    assert f"formulation = '{PLUGIN_FORMULATION}': is not registered" in line
    assert f"--plugin {plugin_file.resolve()}" in line
    assert not again.exists()
    rerun = ["run", "--from", str(out), "--out", str(again), "--plugin", str(plugin_file)]
    assert main([*rerun, "--no-figure"]) == 0
    assert "rerun identical" in capsys.readouterr().out


def test_plugins_in_a_fresh_process(plugin_file, tmp_path):
    """The console entry point in a new interpreter: nothing registered in this process."""
    out = tmp_path / "run"
    env = {**os.environ}
    env.pop(ENV_VAR, None)

    def cli(*args: str, **extra: str) -> subprocess.CompletedProcess:
        return subprocess.run(
            [sys.executable, "-m", "scp_dzone.cli", *args],
            capture_output=True,
            text=True,
            timeout=300,
            cwd=tmp_path,
            env={**env, **extra},
        )

    r = cli("formulations", "--plugin", str(plugin_file))
    assert r.returncode == 0 and PLUGIN_FORMULATION in _listed(r.stdout), r.stderr
    r = cli("formulations", **{ENV_VAR: str(plugin_file)})
    assert r.returncode == 0 and PLUGIN_FORMULATION in _listed(r.stdout), r.stderr
    r = cli("formulations")
    assert PLUGIN_FORMULATION not in _listed(r.stdout)
    argv = ["run", "paper-mixed", "--steps", "2", "--formulation", PLUGIN_FORMULATION]
    r = cli(*argv, "--out", str(out), "--no-figure", "--plugin", "plugin/my_risk.py")
    assert r.returncode == 0, r.stderr
    assert read_run_record(out).plugins == (str(plugin_file.resolve()),)
    r = cli(*argv, "--out", str(tmp_path / "none"), "--plugin", "nope")
    assert r.returncode == 2 and not (tmp_path / "none").exists()
    assert r.stderr.splitlines() == [
        "scp-dzone: error: --plugin = 'nope': cannot import "
        "(ModuleNotFoundError: No module named 'nope')"
    ]


@pytest.mark.parametrize(
    "argv",
    [
        ["run", "paper-mixed"],
        ["show", "paper-mixed"],
        ["formulations"],
        ["study", "run", "formulations"],
        ["study", "table", "formulations"],
        ["figures"],
    ],
)
def test_every_command_that_reaches_formulations_takes_plugin(argv):
    from scp_dzone.cli import build_parser

    args = build_parser().parse_args([*argv, "--plugin", "a.py", "--plugin", "b"])
    assert args.plugins == ["a.py", "b"]
