"""The study runner: cell keys, grids, resume after SIGKILL, Dask, failures, tables, CLI."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from scp_dzone.cli import main as cli_main
from scp_dzone.errors import SettingsError
from scp_dzone.studies import registry
from scp_dzone.studies.paper import SENSING
from scp_dzone.studies.runner import Backend, run_study
from scp_dzone.studies.study import cell_key, parse_grid_overrides
from scp_dzone.studies.tightness import STUDY as TIGHTNESS
from tests.studies.support import THREADS, TOY

ROOT = Path(__file__).resolve().parents[2]
#: Columns that measure wall time, so differ between two identical runs: the runner's
#: elapsed_s and each study's own (paper-sensing: median_ms, p95_ms).
WALL_CLOCK = ["elapsed_s", *SENSING.wall_clock, *TIGHTNESS.wall_clock]


def _comparable(df: pd.DataFrame) -> pd.DataFrame:
    df = df.drop(columns=[c for c in WALL_CLOCK if c in df.columns])
    keys = ["cell", "row"] if "row" in df.columns else ["cell", *df.columns[:3]]
    return df.sort_values(keys).reset_index(drop=True)[sorted(df.columns)]


def _shards(out: Path) -> list[Path]:
    return [p for p in (out / "cells").glob("*.parquet") if not p.name.startswith(".tmp-")]


def test_cell_key_is_sha256_of_canonical_json():
    cell = {"b": 1.5, "a": "x", "seed": 3}
    text = json.dumps(
        {"study": "s", "cell": dict(sorted(cell.items()))}, sort_keys=True, separators=(",", ":")
    )
    assert cell_key("s", cell) == hashlib.sha256(text.encode()).hexdigest()[:16]
    assert cell_key("s", dict(reversed(list(cell.items())))) == cell_key("s", cell)
    assert cell_key("s", {**cell, "seed": 4}) != cell_key("s", cell)
    assert cell_key("t", cell) != cell_key("s", cell)


def test_grid_overrides_are_checked_before_any_work():
    over = parse_grid_overrides(["x=1, 2", "delay=0.5"])
    assert over == {"x": (1, 2), "delay": (0.5,)}
    axes, cells = TOY.grid(quick=True, overrides=over, seeds=3)
    assert axes["seed"] == (0, 1, 2) and len(cells) == 2 * 3
    with pytest.raises(SettingsError, match="not an axis"):
        TOY.grid(overrides={"y": (1,)})
    with pytest.raises(SettingsError, match="type"):
        TOY.grid(overrides={"x": ("a",)})
    with pytest.raises(SettingsError, match="must be an integer"):
        TOY.grid(overrides={"x": (1.5,)})
    # One type per axis, so that equal values give equal cell keys.
    assert TOY.grid(overrides={"x": (2.0,)})[1] == TOY.grid(overrides={"x": (2,)})[1]
    assert TOY.grid(overrides={"delay": (0,)})[0]["delay"] == (0.0,)
    with pytest.raises(SettingsError, match="key=v1,v2"):
        parse_grid_overrides(["x"])
    with pytest.raises(SettingsError, match="must be one of"):
        TIGHTNESS.grid(overrides={"kind": ("radar",)})
    with pytest.raises(SettingsError, match="open interval"):
        TIGHTNESS.grid(overrides={"eps": (1.5,)})


def test_resume_after_sigkill_equals_an_uninterrupted_run(tmp_path):
    ref = run_study(SENSING, quick=True, out=tmp_path / "ref", backend=Backend(jobs=1))
    total = len(ref.results)
    out = tmp_path / "killed"
    cli = [sys.executable, "-m", "scp_dzone.cli"]
    cmd = [*cli, "study", "run", "paper-sensing", "--quick", "--jobs", "1", "--out", str(out)]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while not _shards(out) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    done = len(_shards(out))
    assert 1 <= done < total, "the kill must land mid-run"
    assert not (out / "results.parquet").exists()

    again = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr
    assert f"({total - done} computed now, {done} reused)" in again.stdout
    res = pd.read_parquet(out / "results.parquet")
    assert res["cell"].is_unique and len(res) == total
    pd.testing.assert_frame_equal(_comparable(res), _comparable(ref.results))


def test_dask_local_cluster_gives_the_local_pool_results(tmp_path):
    distributed = pytest.importorskip("distributed")
    over = {"kind": ("sensing",), "eps": (0.2,)}
    pool = run_study(
        TIGHTNESS, quick=True, overrides=over, out=tmp_path / "pool", backend=Backend(jobs=2)
    )
    with distributed.LocalCluster(
        processes=True, n_workers=2, threads_per_worker=1, host="127.0.0.1", dashboard_address=None
    ) as cluster:
        dask = run_study(
            TIGHTNESS,
            quick=True,
            overrides=over,
            out=tmp_path / "dask",
            backend=Backend(scheduler=cluster.scheduler_address),
        )
    assert dask.ok and pool.ok and dask.computed == pool.computed == 6
    pd.testing.assert_frame_equal(_comparable(dask.results), _comparable(pool.results))
    # --dask-workers: a local cluster of the runner's own.
    own = run_study(TOY, quick=True, out=tmp_path / "own", backend=Backend(dask_workers=2))
    ref = run_study(TOY, quick=True, out=tmp_path / "ref", backend=Backend(jobs=1))
    assert own.computed == 8
    pd.testing.assert_frame_equal(_comparable(own.results), _comparable(ref.results))


def test_failing_cell_is_recorded_and_the_others_complete(tmp_path):
    run = run_study(
        TOY, quick=True, overrides={"fail_at": (2,)}, out=tmp_path, backend=Backend(jobs=1)
    )
    res = run.results
    bad = res[res["error"] != ""]
    assert sorted(bad["seed"]) == [0, 1] and set(bad["x"]) == {2}
    assert bad["error"].str.startswith("ValueError: toy cell x = 2 fails on purpose").all()
    good = res[res["error"] == ""]
    assert good["cell"].nunique() == 6 and (good["square"] == good["x"] ** 2).all()
    assert len(run.failed) == 2 and not run.ok
    assert list(run.tables["failed cells"]["x"]) == [2, 2]
    assert (tmp_path / "table-failed-cells.csv").is_file()
    assert "2 cell(s) failed" in (tmp_path / "table.md").read_text()
    # The next run retries exactly the failed cells (which fail again).
    again = run_study(
        TOY, quick=True, overrides={"fail_at": (2,)}, out=tmp_path, backend=Backend(jobs=1)
    )
    assert again.computed == 2 and sorted(again.failed) == sorted(run.failed)
    assert again.results["cell"].nunique() == 8


def test_cli_exit_codes_and_one_line_errors(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(registry._REGISTRY, "toy", TOY)
    out = str(tmp_path / "toy")
    assert cli_main(["study", "run", "toy", "--jobs", "1", "--set", "fail_at=1", "--out", out]) == 1
    err = capsys.readouterr().err
    assert "fails on purpose" in err
    assert cli_main(["study", "table", "toy", "--out", out, "--format", "csv"]) == 0
    assert capsys.readouterr().out == (tmp_path / "toy" / "table.csv").read_text()
    for argv, needle in [
        (["study", "run", "nope"], "unknown study 'nope'"),
        (["study", "run", "toy", "--set", "y=1"], "--set = 'y': is not an axis"),
        (["study", "run", "toy", "--set", "x=a"], "--set x = 'a': must be of the axis' type"),
        (["study", "table", "toy", "--out", str(tmp_path / "none")], "has no results.parquet"),
        (["study", "run", "toy", "--scheduler", "tcp://127.0.0.1:1"], "unreachable"),
    ]:
        assert cli_main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and needle in err, err
    with pytest.raises(SystemExit) as exc:
        cli_main(["study", "run", "toy", "--jobs", "0"])
    assert exc.value.code == 2


def test_resume_recomputes_only_missing_cells_and_fresh_moves_aside(tmp_path):
    first = run_study(TOY, quick=True, out=tmp_path / "t", backend=Backend(jobs=1))
    assert first.computed == 8
    victim = sorted(_shards(tmp_path / "t"))[3]
    victim.unlink()
    (tmp_path / "t" / "cells" / ".tmp-99-half.parquet").write_bytes(b"PAR1 half written")
    second = run_study(TOY, quick=True, out=tmp_path / "t", backend=Backend(jobs=1))
    assert second.computed == 1 and not list((tmp_path / "t" / "cells").glob(".tmp-*"))
    pd.testing.assert_frame_equal(_comparable(second.results), _comparable(first.results))
    with pytest.raises(SettingsError, match="holds study 'toy' \\(quick\\)"):
        run_study(TOY, quick=False, out=tmp_path / "t", backend=Backend(jobs=1))
    with pytest.raises(SettingsError, match="holds study 'toy'"):
        run_study(TIGHTNESS, quick=True, out=tmp_path / "t", backend=Backend(jobs=1))
    fresh = run_study(TOY, quick=True, out=tmp_path / "t", backend=Backend(jobs=1), fresh=True)
    assert fresh.computed == 8 and fresh.moved_to is not None
    old = pd.read_parquet(fresh.moved_to / "results.parquet")
    pd.testing.assert_frame_equal(_comparable(old), _comparable(first.results))


def test_study_toml_records_grid_and_provenance(tmp_path):
    import tomllib

    run_study(TOY, quick=True, out=tmp_path, backend=Backend(jobs=1), seeds=1)
    doc = tomllib.loads((tmp_path / "study.toml").read_text())
    assert doc["study"] == "toy" and doc["quick"] is True
    assert doc["axes"]["seed"] == [0] and doc["cells_total"] == 4 == len(doc["cells"])
    assert {c["status"] for c in doc["cells"]} == {"ok"}
    for pkg in ("scp_dzone", "numpy", "scipy", "cvxpy", "clarabel"):
        assert doc["provenance"][pkg]
    res = pd.read_parquet(tmp_path / "results.parquet")
    assert set(res["cell"]) == {c["key"] for c in doc["cells"]}
    assert (res["version"] == doc["provenance"]["scp_dzone"]).all()
    last = doc["last_run"]
    assert last["backend"] == "this process" and last["workers"] == 1
    assert last["cells_computed"] == 4 and last["cells_s"] >= 0 and last["setup_s"] >= 0


def test_pool_workers_run_one_blas_thread_and_leave_the_parent_alone(tmp_path):
    from threadpoolctl import threadpool_info

    before = [lib["num_threads"] for lib in threadpool_info()]
    run = run_study(THREADS, out=tmp_path, backend=Backend(jobs=2), progress=False)
    assert run.ok and run.timing["workers"] == 2
    assert (run.results["max_threads"] == 1).all()
    assert (run.results["pid"] != os.getpid()).all()
    assert [lib["num_threads"] for lib in threadpool_info()] == before


def test_a_folder_being_written_is_refused_or_waited_for(tmp_path, capsys):
    out = tmp_path / "toy"
    # A real second process runs the toy study with slow cells (16 cells of 0.15 s).
    cmd = [sys.executable, "-m", "tests.studies.support", str(out), "0.15", "1"]
    same = {"overrides": {"delay": (0.15,)}, "backend": Backend(jobs=1), "progress": False}
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        while not _shards(out) and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.01)
        assert proc.poll() is None and _shards(out), "the other run must be mid-way"
        before = sorted(p.name for p in tmp_path.iterdir())
        for fresh in (False, True):
            with pytest.raises(SettingsError, match="is being written by another study run"):
                run_study(TOY, out=out, fresh=fresh, **same)
        # The CLI says it in one line, exit 2, before touching the folder.
        code = cli_main(["study", "run", "paper-sensing", "--quick", "--out", str(out)])
        err = capsys.readouterr().err.strip()
        assert code == 2 and len(err.splitlines()) == 1
        assert str(out) in err and "another study run" in err and "--wait" in err
        assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing moved aside
        assert proc.poll() is None, "the refusals must not wait for the other run"

        waited = run_study(TOY, out=out, wait=True, **same)
        assert "waiting for the other study run" in capsys.readouterr().err
        assert proc.wait(timeout=120) == 0, proc.stderr.read()
    finally:
        proc.kill()
        proc.wait()
    # It started once the other had finished: every shard was the other run's, whole.
    assert waited.ok and waited.computed == 0
    assert len(waited.results) == 3 * len(TOY.grid(overrides=same["overrides"])[1])
