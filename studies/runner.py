"""Run a study's cells in parallel, resumably, and write its folder.

Backends: a local process pool (``jobs`` workers, one BLAS thread each; ``jobs=1`` runs
in this process), an existing Dask cluster (``scheduler`` address) or a local Dask
cluster (``dask_workers``), the latter two with the extra ``dask``. Workers only compute;
this process writes every shard, so a remote cluster needs no shared file system.

The output folder::

    study.toml        grid, cells with their status, provenance (tomli-w)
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
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import multiprocessing
import os
import platform
import time
import tomllib
import traceback
from collections.abc import Iterator, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import pandas as pd
import tomli_w
from tqdm.auto import tqdm

from scp_dzone.errors import MissingExtraError, SettingsError

from .study import Cell, Study, cell_key
from .tables import FAILED_TITLE, write_tables

__all__ = ["Backend", "StudyRun", "execute_cell", "load_results", "provenance", "run_study"]

DEFAULT_ROOT = Path("out") / "studies"
#: How long to wait for a Dask scheduler to answer before calling it unreachable.
SCHEDULER_TIMEOUT = "5s"
#: Columns every row of ``results.parquet`` carries besides the cell parameters.
META_COLUMNS = ("study", "cell", "version", "scenario_hash", "error", "elapsed_s")
_THREAD_VARS = (
    "OMP_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "MKL_NUM_THREADS",
    "BLIS_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS",
    "NUMEXPR_NUM_THREADS",
)
_PACKAGES = ("scp_dzone", "numpy", "scipy", "cvxpy", "clarabel", "osqp", "pandas", "pyarrow")


def provenance() -> dict[str, str]:
    """Versions of the package and of the numerical stack, Python and the platform."""
    out = {}
    for name in _PACKAGES:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "not installed"
    out["python"] = platform.python_version()
    out["platform"] = platform.platform()
    return out


def default_out(name: str, quick: bool) -> Path:
    """``out/studies/NAME``, or ``NAME-quick`` for the quick grid."""
    return DEFAULT_ROOT / (f"{name}-quick" if quick else name)


# ----------------------------------------------------------------------------- one cell
def execute_cell(study: Study, cell: Cell, key: str, pkg_version: str) -> pd.DataFrame:
    """Run one cell and return its shard; never raises for an error inside the cell.

    A cell that raises gives one row with the cell parameters and ``error`` set to
    ``"Type: message"`` (and ``traceback``). Every row gets the cell parameters (where the
    frame lacks them), ``study``, ``cell`` (the key), ``version``, ``scenario_hash`` (empty
    when the cell has no scenario), ``error`` (empty on success) and ``elapsed_s``.
    """
    t0 = time.perf_counter()
    try:
        frame = study.run_cell(dict(cell))
        if not isinstance(frame, pd.DataFrame) or frame.empty:
            raise TypeError(f"run_cell returned {type(frame).__name__} without rows")
        frame = frame.reset_index(drop=True)
        error, trace = "", ""
    except Exception as exc:  # recorded, the other cells go on
        frame = pd.DataFrame(index=[0])
        error = f"{type(exc).__name__}: {exc}".splitlines()[0]
        trace = traceback.format_exc(limit=-4)
    frame = frame.copy()
    for k, v in cell.items():
        if k not in frame.columns:
            frame[k] = v
    frame = frame[[*cell, *(c for c in frame.columns if c not in cell)]]  # parameters first
    if "scenario_hash" not in frame.columns:
        frame["scenario_hash"] = ""
    frame["study"], frame["cell"], frame["version"] = study.name, key, pkg_version
    frame["error"], frame["traceback"] = error, trace
    frame["elapsed_s"] = time.perf_counter() - t0
    return frame


# ------------------------------------------------------------------------------ backends
@dataclass(frozen=True, kw_only=True)
class Backend:
    """Where the cells run: exactly one of ``jobs``, ``scheduler``, ``dask_workers``.

    ``jobs`` defaults to the number of cores when nothing is given.
    """

    jobs: int | None = None
    scheduler: str | None = None
    dask_workers: int | None = None

    def checked(self) -> Backend:
        given = [n for n in ("jobs", "scheduler", "dask_workers") if getattr(self, n) is not None]
        if len(given) > 1:
            rule = "give only one of --jobs, --scheduler, --dask-workers"
            raise SettingsError("backend", ", ".join(given), rule)
        for name in ("jobs", "dask_workers"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 1):
                raise SettingsError(f"--{name.replace('_', '-')}", v, "must be an integer >= 1")
        if not given:
            return Backend(jobs=os.cpu_count() or 1)
        return self

    @property
    def uses_dask(self) -> bool:
        return self.scheduler is not None or self.dask_workers is not None


@contextlib.contextmanager
def _single_thread_env() -> Iterator[None]:
    """One BLAS/OpenMP thread in every child started meanwhile (they read it at import)."""
    saved = {k: os.environ.get(k) for k in _THREAD_VARS}
    os.environ.update(dict.fromkeys(_THREAD_VARS, "1"))
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


Task = tuple[str, Cell]


def _run_local(study: Study, tasks: Sequence[Task], jobs: int, ver: str) -> Iterator[pd.DataFrame]:
    if jobs == 1 or len(tasks) <= 1:
        for key, cell in tasks:
            yield execute_cell(study, cell, key, ver)
        return
    # spawn: a clean interpreter per worker (no forked solver or thread state), which
    # imports numpy after _single_thread_env has set the thread counts.
    ctx = multiprocessing.get_context("spawn")
    with _single_thread_env(), ProcessPoolExecutor(max_workers=jobs, mp_context=ctx) as pool:
        futures = {pool.submit(execute_cell, study, c, k, ver): (k, c) for k, c in tasks}
        try:
            for fut in as_completed(futures):
                key, cell = futures[fut]
                try:
                    yield fut.result()
                except Exception as exc:  # the worker process died (crash, out of memory)
                    yield _lost_cell(study, cell, key, ver, exc)
        except BaseException:
            pool.shutdown(wait=False, cancel_futures=True)
            raise


def _lost_cell(study: Study, cell: Cell, key: str, ver: str, exc: BaseException) -> pd.DataFrame:
    frame = pd.DataFrame([dict(cell)])
    frame["scenario_hash"], frame["study"], frame["cell"] = "", study.name, key
    frame["version"] = ver
    frame["error"] = f"{type(exc).__name__}: {exc}".splitlines()[0] or type(exc).__name__
    frame["traceback"], frame["elapsed_s"] = "", float("nan")
    return frame


def _dask_client(backend: Backend):
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise MissingExtraError("running a study on Dask", "dask", "distributed") from None
    if backend.scheduler is not None:
        try:
            return Client(backend.scheduler, timeout=SCHEDULER_TIMEOUT), None
        except (OSError, TimeoutError, ValueError) as exc:
            why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise SettingsError("--scheduler", backend.scheduler, f"unreachable ({why})") from None
    cluster = LocalCluster(
        n_workers=backend.dask_workers,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
    )
    return Client(cluster), cluster


def _run_dask(study: Study, tasks: Sequence[Task], client, ver: str) -> Iterator[pd.DataFrame]:
    from distributed import as_completed as dask_completed

    futures = {
        client.submit(execute_cell, study, c, k, ver, key=f"{study.name}-{k}"): (k, c)
        for k, c in tasks
    }
    try:
        for fut in dask_completed(list(futures)):
            key, cell = futures[fut]
            try:
                yield fut.result()
            except Exception as exc:  # the worker died or the cluster lost the task
                yield _lost_cell(study, cell, key, ver, exc)
    except BaseException:
        client.cancel(list(futures))
        raise


# --------------------------------------------------------------------------- the folder
def _atomic_write(path: Path, write) -> None:
    tmp = path.with_name(f".tmp-{os.getpid()}-{path.name}")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _write_shard(cells_dir: Path, key: str, frame: pd.DataFrame) -> None:
    _atomic_write(cells_dir / f"{key}.parquet", lambda p: frame.to_parquet(p, index=False))


def _read_shard(path: Path) -> pd.DataFrame | None:
    try:
        return pd.read_parquet(path)
    except Exception:  # not a whole parquet file: recompute the cell
        return None


def _toml_value(v: Any) -> Any:
    return v.item() if hasattr(v, "item") else v


def _write_study_toml(out: Path, study: Study, quick: bool, axes, cells, status) -> None:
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
    """

    out: Path
    results: pd.DataFrame
    tables: dict[str, pd.DataFrame]
    failed: list[str] = field(default_factory=list)
    computed: int = 0
    moved_to: Path | None = None

    @property
    def ok(self) -> bool:
        """True when every cell succeeded."""
        return not self.failed


def summary_tables(study: Study, results: pd.DataFrame) -> dict[str, pd.DataFrame]:
    """The study's tables from ``results`` (successful cells), plus a table of failed ones."""
    failed = results["error"].astype(str) != ""
    good = results[~failed]
    frames = [g.reset_index(drop=True) for _, g in good.groupby("cell", sort=False)]
    tables = dict(study.reduce(frames)) if frames else {}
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
        Grid changes, see :meth:`Study.grid`.
    backend : Backend, optional
        Default: a local pool with one worker per core.
    fresh : bool
        Move an existing folder aside and recompute every cell.
    progress : bool, optional
        Progress bar; default: when stderr is a terminal.

    Raises
    ------
    SettingsError
        Bad grid, bad backend options or an unreachable scheduler, before any work.
    MissingExtraError
        A Dask backend without the extra ``dask``.
    """
    from scp_dzone import __version__ as pkg_version

    axes, cells = study.grid(quick=quick, overrides=overrides, seeds=seeds)
    backend = (backend or Backend()).checked()
    client = cluster = None
    if backend.uses_dask:
        client, cluster = _dask_client(backend)  # an unreachable scheduler fails here
    try:
        out = Path(out) if out is not None else default_out(study.name, quick)
        moved = _move_aside(out) if fresh and out.exists() else None
        _check_folder(out, study, quick)
        cells_dir = out / "cells"
        cells_dir.mkdir(parents=True, exist_ok=True)
        for stale in cells_dir.glob(".tmp-*"):  # left by a killed run, never a result
            stale.unlink(missing_ok=True)
        keyed = [(cell_key(study.name, c), c) for c in cells]
        shards: dict[str, pd.DataFrame] = {}
        for key, _ in keyed:
            path = cells_dir / f"{key}.parquet"
            frame = _read_shard(path) if path.exists() else None
            if frame is not None and not (frame["error"].astype(str) != "").any():
                shards[key] = frame
        todo = [(k, c) for k, c in keyed if k not in shards]
        status = {k: ("ok" if k in shards else "missing") for k, _ in keyed}
        _write_study_toml(out, study, quick, axes, keyed, status)

        hide = None if progress is None else not progress  # None: only on a terminal
        bar = tqdm(total=len(keyed), initial=len(keyed) - len(todo), unit="cell",
                   desc=study.name, disable=hide)  # fmt: skip
        try:
            if client is not None:
                stream = _run_dask(study, todo, client, pkg_version)
            else:
                stream = _run_local(study, todo, backend.jobs, pkg_version)
            for frame in stream:
                key = str(frame["cell"].iloc[0])
                _write_shard(cells_dir, key, frame)
                shards[key] = frame
                status[key] = "failed" if frame["error"].iloc[0] else "ok"
                bar.update()
        finally:
            bar.close()
            _write_study_toml(out, study, quick, axes, keyed, status)
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()

    results = pd.concat([shards[k] for k, _ in keyed], ignore_index=True)
    _atomic_write(out / "results.parquet", lambda p: results.to_parquet(p, index=False))
    tables = summary_tables(study, results)
    write_tables(out, tables)
    failed = [k for k, _ in keyed if status[k] == "failed"]
    return StudyRun(out=out, results=results, tables=tables, failed=failed,
                    computed=len(todo), moved_to=moved)  # fmt: skip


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
