"""Run a study's cells in parallel, resumably, and write its folder.

Cells run on a :class:`~scp_dzone.studies.backends.Backend` (a local process pool by
default, or Dask); this process writes every shard.

The output folder::

    study.toml        grid, cells with their status, provenance, the plugins, the
                      last run's backend and timing (tomli-w)
    cells/KEY.parquet one shard per finished cell, KEY = cell_key(study, cell)
    results.parquet   every shard of the grid, concatenated in grid order
    table.md/.tex     every summary table; table.csv the main one, table-TITLE.csv the rest

Each shard is written to a temporary file and moved into place with :func:`os.replace`,
so an interrupted study (Ctrl-C, SIGKILL) leaves only whole shards; the next run reuses
them and computes the missing cells. Cells that failed are recorded (a shard with the
error) and retried by the next run. ``fresh=True`` moves an existing folder aside to
``NAME.previous-TIMESTAMP`` and recomputes everything: no earlier result is ever lost.
A folder holding another study, or the other of the quick and full grids, is refused.
``results.parquet`` and the tables describe the grid of the latest run (with other
``--set`` values, the shards of earlier grids stay in ``cells/``).

One process at a time writes a folder: :func:`study_lock` holds an operating-system lock
on the file ``.NAME.lock`` beside the folder ``NAME`` (:mod:`filelock`; the kernel drops
it when the process ends, even by SIGKILL) for the whole run, so a second run on the same
folder, a ``fresh`` one included, is refused before it writes anything — or, with
``wait=True``, starts when the first has finished and reuses its shards.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import os
import platform
import sys
import time
import tomllib
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import tomli_w
from filelock import FileLock, Timeout
from tqdm.auto import tqdm

from scp_dzone.errors import SettingsError
from scp_dzone.problem.registry import load_plugins, loaded_plugins
from scp_dzone.reporting.runs import library_versions

from .backends import Backend, Executor, execute_cell
from .study import Study, cell_key
from .tables import FAILED_TITLE, write_tables

__all__ = [
    "Backend",
    "StudyRun",
    "execute_cell",
    "load_results",
    "provenance",
    "run_study",
    "study_lock",
]

DEFAULT_ROOT = Path("out") / "studies"
#: Columns every row of ``results.parquet`` carries besides the cell parameters.
META_COLUMNS = ("study", "cell", "version", "scenario_hash", "error", "elapsed_s")


def provenance() -> dict[str, str]:
    """The versions a run records (:func:`scp_dzone.reporting.runs.library_versions`), and the
    platform."""
    return {**library_versions(), "platform": platform.platform()}


def default_out(name: str, quick: bool) -> Path:
    """``out/studies/NAME``, or ``NAME-quick`` for the quick grid."""
    return DEFAULT_ROOT / (f"{name}-quick" if quick else name)


# --------------------------------------------------------------------------- the folder
def lock_path(out: str | Path) -> Path:
    """The lock file of a study folder: ``.NAME.lock`` beside it (not inside, so that moving
    the folder aside with ``fresh`` keeps it locked)."""
    out = Path(os.path.abspath(out))  # "." or "x/.." name their folder too
    return out.parent / f".{out.name}.lock"


@contextlib.contextmanager
def study_lock(out: str | Path, *, wait: bool = False) -> Iterator[Path]:
    """Hold the lock of the study folder ``out`` while the block runs.

    Parameters
    ----------
    out : str or Path
        The study folder (it need not exist yet; its parent is created).
    wait : bool
        Block until another process releases the folder (one line on stderr says so)
        instead of refusing.

    Raises
    ------
    SettingsError
        ``--out = 'FOLDER': is being written by another study run …`` when another process
        holds the lock and ``wait`` is False.
    """
    out = Path(out)
    path = lock_path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    lock = FileLock(path)
    try:
        lock.acquire(timeout=0)
    except Timeout:
        if not wait:
            rule = "is being written by another study run; one run per folder (--wait to queue)"
            raise SettingsError("--out", str(out), rule) from None
        print(f"scp-dzone: waiting for the other study run writing {out}", file=sys.stderr)
        lock.acquire()
    try:
        yield path
    finally:
        lock.release()


def _atomic_write(path: Path, write) -> None:
    tmp = path.with_name(f".tmp-{os.getpid()}-{path.name}")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


# Shards are kept as Arrow tables: converting a frame once serves both its file and the
# final concatenation, which for 2 000 one-row shards took 0.27 s in Arrow against 6.6 s
# through pandas.concat (benchmarks/NOTES.md).
def _write_shard(cells_dir: Path, key: str, frame: pd.DataFrame) -> pa.Table:
    table = pa.Table.from_pandas(frame, preserve_index=False)
    _atomic_write(cells_dir / f"{key}.parquet", lambda p: pq.write_table(table, p))
    return table


def _read_shard(path: Path) -> pa.Table | None:
    try:
        return pq.read_table(path)
    except Exception:  # not a whole parquet file: recompute the cell
        return None


def _failed(table: pa.Table) -> bool:
    return any(e for e in table.column("error").to_pylist())


def _concat(tables: Sequence[pa.Table]) -> pd.DataFrame:
    """The shards as one frame: columns in order of first appearance, a column a shard
    lacks null there (as :func:`pandas.concat`)."""
    return pa.concat_tables(tables, promote_options="default").to_pandas()


def _toml_value(v: Any) -> Any:
    return v.item() if hasattr(v, "item") else v


def _write_study_toml(
    out: Path, study: Study, quick: bool, axes, cells, status, plugins, last_run=None
) -> None:
    now = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    doc = {
        "study": study.name,
        "description": study.description,
        "quick": quick,
        "written": now,
        "cells_total": len(cells),
        "cells_failed": sum(s == "failed" for s in status.values()),
        "cells_missing": sum(s == "missing" for s in status.values()),
        "provenance": provenance(),
        "plugins": list(plugins),
        **({"last_run": last_run} if last_run else {}),
        "axes": {k: [_toml_value(v) for v in vals] for k, vals in axes.items()},
        "cells": [
            {"key": k, "status": status[k], **{n: _toml_value(v) for n, v in c.items()}}
            for k, c in cells
        ],
    }
    _atomic_write(out / "study.toml", lambda p: p.write_bytes(tomli_w.dumps(doc).encode()))


def _check_folder(out: Path, study: Study, quick: bool) -> None:
    """Refuse a folder that holds another study, or the other (quick / full) grid."""
    path = out / "study.toml"
    if not path.is_file():
        return
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError):
        doc = {}
    held = (doc.get("study"), doc.get("quick"))
    if held != (study.name, quick):
        what = f"study {held[0]!r}" + (" (quick)" if held[1] else "")
        rule = f"holds {what}; choose another --out, or --fresh to move it aside"
        raise SettingsError("--out", str(out), rule)


def _move_aside(out: Path) -> Path:
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%S")
    target = out.with_name(f"{out.name}.previous-{stamp}")
    n = 1
    while target.exists():
        n += 1
        target = out.with_name(f"{out.name}.previous-{stamp}-{n}")
    out.rename(target)
    return target


@dataclass(kw_only=True, eq=False)
class StudyRun:
    """What :func:`run_study` produced.

    Attributes
    ----------
    out : Path
        The study folder.
    results : DataFrame
        ``results.parquet``: every cell of the grid.
    tables : dict of DataFrame
        The summary tables by title (``"failed cells"`` last when any failed).
    failed : list of str
        Keys of the cells that raised.
    computed : int
        Cells computed by this call (the rest were reused from earlier shards).
    moved_to : Path or None
        Where ``fresh=True`` moved an earlier folder.
    timing : dict
        Wall-clock seconds of this call: ``setup_s`` (grid, folder, connecting to Dask or
        starting its cluster), ``cells_s`` (from the first cell handed to the backend to
        the last shard written: the part that more workers shorten), ``total_s``; with
        ``backend``, ``workers`` and ``cells_computed``. All but ``total_s`` are also in
        ``study.toml`` under ``[last_run]``.
    """

    out: Path
    results: pd.DataFrame
    tables: dict[str, pd.DataFrame]
    failed: list[str] = field(default_factory=list)
    computed: int = 0
    moved_to: Path | None = None
    timing: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """True when every cell succeeded."""
        return not self.failed


def summary_tables(study: Study, results: pd.DataFrame) -> dict[str, pd.DataFrame]:
    """The study's tables from ``results`` (successful cells), plus a table of failed ones."""
    failed = results["error"].astype(str) != ""
    good = results[~failed]
    # One frame of every successful row, in grid order: what concatenating one frame per
    # cell gives, without 10 000 small frames to concatenate again.
    tables = dict(study.reduce([good.reset_index(drop=True)])) if len(good) else {}
    if failed.any():
        params = [c for c in results.columns if c not in (*META_COLUMNS, "traceback")]
        keep = [c for c in params if results.loc[failed, c].notna().any()]
        tables[FAILED_TITLE] = results.loc[failed, [*keep, "cell", "error"]].reset_index(drop=True)
    return tables


def run_study(
    study: Study,
    *,
    out: str | Path | None = None,
    quick: bool = False,
    overrides: Mapping[str, Sequence[Any]] | None = None,
    seeds: int | None = None,
    backend: Backend | None = None,
    fresh: bool = False,
    progress: bool | None = None,
    plugins: Sequence[str] | None = None,
    wait: bool = False,
) -> StudyRun:
    """Run the missing cells of a study's grid and write its folder (module docstring).

    Parameters
    ----------
    study : Study
    out : str or Path, optional
        The folder; default ``out/studies/NAME`` (``NAME-quick`` when ``quick``).
    quick : bool
        Use the quick grid.
    overrides, seeds
        Grid changes, see :meth:`~scp_dzone.studies.study.Study.grid`.
    backend : Backend, optional
        Default: a local pool with one worker per core.
    fresh : bool
        Move an existing folder aside and recompute every cell.
    progress : bool, optional
        Progress bar; default: when stderr is a terminal.
    plugins : sequence of str, optional
        Plugin modules (dotted names or ``.py`` paths) to import here first
        (:func:`scp_dzone.problem.registry.load_plugins`). Every plugin loaded in this
        process, these and earlier ones (``--plugin``), is recorded in ``study.toml`` and
        imported by every worker before its cells.
    wait : bool
        When another process is writing the folder (:func:`study_lock`), wait for it
        instead of refusing.

    Raises
    ------
    SettingsError
        Bad grid, a plugin that cannot be imported, bad backend options, an unreachable
        scheduler, or a folder another run is writing, before any work.
    MissingExtraError
        A Dask backend without the extra ``dask``.
    """
    t_start = time.perf_counter()
    load_plugins(plugins or ())  # the grid's check may need their formulations
    axes, cells = study.grid(quick=quick, overrides=overrides, seeds=seeds)
    out = Path(out) if out is not None else default_out(study.name, quick)
    with study_lock(out, wait=wait):  # held until the tables are written
        return _run_locked(study, out, quick, axes, cells, backend, fresh, progress, t_start)


def _run_locked(study, out, quick, axes, cells, backend, fresh, progress, t_start) -> StudyRun:
    """:func:`run_study` once the folder is locked."""
    from scp_dzone import __version__ as pkg_version

    plugins = loaded_plugins()
    with Executor(backend) as executor:  # an unreachable scheduler fails here
        moved = _move_aside(out) if fresh and out.exists() else None
        _check_folder(out, study, quick)
        cells_dir = out / "cells"
        cells_dir.mkdir(parents=True, exist_ok=True)
        for stale in cells_dir.glob(".tmp-*"):  # left by a killed run, never a result
            stale.unlink(missing_ok=True)
        keyed = [(cell_key(study.name, c), c) for c in cells]
        shards: dict[str, pa.Table] = {}
        for key, _ in keyed:
            path = cells_dir / f"{key}.parquet"
            table = _read_shard(path) if path.exists() else None
            if table is not None and not _failed(table):
                shards[key] = table
        todo = [(k, c) for k, c in keyed if k not in shards]
        status = {k: ("ok" if k in shards else "missing") for k, _ in keyed}
        _write_study_toml(out, study, quick, axes, keyed, status, plugins)

        hide = None if progress is None else not progress  # None: only on a terminal
        bar = tqdm(
            total=len(keyed),
            initial=len(keyed) - len(todo),
            unit="cell",
            desc=study.name,
            disable=hide,
        )
        timing = {**executor.describe(), "cells_computed": len(todo)}
        t_cells = time.perf_counter()
        timing["setup_s"] = round(t_cells - t_start, 3)
        try:
            for frame in executor.map(study, todo, pkg_version, plugins):
                key = str(frame["cell"].iloc[0])
                shards[key] = _write_shard(cells_dir, key, frame)
                status[key] = "failed" if frame["error"].iloc[0] else "ok"
                bar.update()
        finally:
            bar.close()
            timing["cells_s"] = round(time.perf_counter() - t_cells, 3)
            _write_study_toml(out, study, quick, axes, keyed, status, plugins, timing)

    results = _concat([shards[k] for k, _ in keyed])
    _atomic_write(out / "results.parquet", lambda p: results.to_parquet(p, index=False))
    tables = summary_tables(study, results)
    write_tables(out, tables)
    timing["total_s"] = round(time.perf_counter() - t_start, 3)
    failed = [k for k, _ in keyed if status[k] == "failed"]
    return StudyRun(
        out=out,
        results=results,
        tables=tables,
        failed=failed,
        computed=len(todo),
        moved_to=moved,
        timing=timing,
    )


def load_results(out: str | Path) -> pd.DataFrame:
    """``results.parquet`` of a study folder.

    Raises
    ------
    SettingsError
        If the folder has no results (the study was not run there).
    """
    path = Path(out) / "results.parquet"
    if not path.is_file():
        raise SettingsError("--out", str(out), "has no results.parquet; run the study first")
    return pd.read_parquet(path)
