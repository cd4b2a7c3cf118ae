"""Run provenance and folder rules: run.toml round trip, folder names, refusing to clobber."""

from __future__ import annotations

import re

import pytest

import scp_dzone.reporting.runs as runs
from scp_dzone.errors import SettingsError
from scp_dzone.reporting.runs import (
    RUN_FILE,
    RunRecord,
    check_output_dir,
    default_run_dir,
    library_versions,
    read_run_record,
    settings_hash,
    write_run_folder,
    write_run_toml,
)

ENGINE = {"max_iterations": 30, "fallback_solvers": ["CLARABEL", "SCS"], "fast_resolve": True}


def record(**changes) -> RunRecord:
    values = {
        "formulation": "paper-baseline",
        "engine": ENGINE,
        "settings": {"effort": "norm"},
        "seed": 3,
        "steps": 20,
        **changes,
    }
    return RunRecord(**values)


def snapshot(folder) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def test_run_toml_round_trips(tmp_path):
    rec = record(localization_noise=0.1, settings={"effort": "squared", "fd_step": 1e-5})
    write_run_toml(rec, tmp_path / RUN_FILE)
    back = read_run_record(tmp_path)
    assert back == rec
    assert back.versions == library_versions() and "python" in back.versions
    assert back.planner_settings()["fallback_solvers"] == ("CLARABEL", "SCS")  # tuples again
    assert {"numpy", "scipy", "cvxpy", "clarabel", "scp_dzone"} <= set(back.versions)


def test_malformed_run_toml_names_the_entry(tmp_path):
    (tmp_path / RUN_FILE).write_text('formulation = "paper-baseline"\nseed = "three"\n')
    with pytest.raises(SettingsError, match=r"run\.toml: seed = 'three': must be an integer"):
        read_run_record(tmp_path)
    (tmp_path / RUN_FILE).write_text('formulation = "paper-baseline"\nseed = 1\nsteps = 2\n')
    with pytest.raises(SettingsError, match=r"noise = None: missing; must be a table"):
        read_run_record(tmp_path)
    (tmp_path / RUN_FILE).write_text("format = 99\n")
    with pytest.raises(SettingsError, match="format = 99: unsupported layout"):
        read_run_record(tmp_path)
    (tmp_path / RUN_FILE).write_text("seed = [")
    with pytest.raises(SettingsError, match="not valid TOML"):
        read_run_record(tmp_path, name="--from")


def test_version_differences_name_the_library(monkeypatch):
    rec = record()
    here = dict(rec.versions)
    monkeypatch.setattr(runs, "library_versions", lambda: {**here, "numpy": "0.0.1"})
    assert rec.version_differences() == [f"numpy {here['numpy']} -> 0.0.1"]


def test_settings_hash_separates_every_setting_but_not_the_seed():
    base = record()
    assert re.fullmatch(r"[0-9a-f]{8}", base.settings_hash)
    assert record(seed=9).settings_hash == base.settings_hash  # the seed has its own suffix
    different = [
        record(formulation="multi-step"),
        record(engine={**ENGINE, "max_iterations": 29}),
        record(settings={"effort": "squared"}),
        record(actuation_noise=0.01),
    ]
    assert len({r.settings_hash for r in [base, *different]}) == 5
    # The same settings listed in another order are the same settings.
    shuffled = dict(reversed(list(ENGINE.items())))
    assert record(engine=shuffled).settings_hash == base.settings_hash
    assert base.settings_hash == settings_hash(base.in_force, base.noise)


def test_default_run_dir_names_scenario_formulation_hash_and_seed(tmp_path):
    rec = record()
    path = default_run_dir("paper-mixed", rec, root=tmp_path)
    assert path == tmp_path / f"paper-mixed-paper-baseline-{rec.settings_hash}-s3"
    assert default_run_dir("my scenario/2", rec).name.startswith("my_scenario_2-")
    assert default_run_dir("x", rec).parent == runs.DEFAULT_RUNS_DIR


def test_check_output_dir_rules(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(SettingsError, match="is an existing file"):
        check_output_dir(tmp_path / "file", force=True)
    with pytest.raises(SettingsError, match="lies under the file"):
        check_output_dir(tmp_path / "file" / "a" / "b", force=True)
    (tmp_path / "used").mkdir()
    (tmp_path / "used" / "x").write_text("x")
    with pytest.raises(SettingsError, match=r"--out = .*used.*: is not empty; pass --force"):
        check_output_dir(tmp_path / "used", force=False)
    assert check_output_dir(tmp_path / "used", force=True) == tmp_path / "used"
    (tmp_path / "empty").mkdir()
    for ok in ("empty", "new", "new/deeper"):
        assert check_output_dir(tmp_path / ok, force=False) == tmp_path / ok
    assert snapshot(tmp_path) == {"file": b"x", "used/x": b"x"}  # checks write nothing


def test_failed_overwrite_leaves_the_old_run_untouched(tmp_path):
    def good(folder):
        (folder / "steps.parquet").write_text("old")
        (folder / RUN_FILE).write_text("old")

    def broken(folder):
        (folder / "steps.parquet").write_text("new")
        raise OSError("disk full")

    out = write_run_folder(tmp_path / "run", good, force=False)
    before = snapshot(tmp_path)
    with pytest.raises(OSError, match="disk full"):
        write_run_folder(out, broken, force=True)
    assert snapshot(tmp_path) == before
    assert [p.name for p in tmp_path.iterdir()] == ["run"]  # the temporary is removed
