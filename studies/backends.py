"""Where a study's cells run: in this process, a local process pool, or Dask.

:func:`execute_cell` runs one cell and turns any exception into a recorded error row.
:class:`Executor` maps cells over the :class:`Backend` chosen — ``jobs`` local worker
processes (one BLAS thread each; ``jobs=1`` runs in this process), an existing Dask
scheduler, or a local Dask cluster of ``dask_workers`` processes (extra ``dask``) — and
yields each cell's frame as it finishes. Workers only compute; the caller writes the
results, so a remote cluster needs no shared file system.

Start-up is what limits the speed-up of a short study: importing the toolkit (cvxpy,
scipy.stats, pandas) takes 1.0–1.4 s, as long as two or three closed-loop cells. Local
workers therefore start from a *forkserver* on Linux: a single-threaded server process
imports :data:`WORKER_PRELOAD` once, and every worker is forked from it with those modules
loaded. Forking this (multi-threaded) process instead is unsafe — Python 3.12+ warns about
it and 3.14 no longer does it by default — and spawning imports the toolkit once per
worker. macOS and Windows spawn (macOS forbids forking a process that has used its system
frameworks, which the server's numpy does). Local Dask workers import the toolkit
while the cluster starts (``preload``). The numbers are in ``benchmarks/NOTES.md``.

Plugins (:func:`scp_dzone.problem.registry.load_plugins`) travel with every task:
:func:`execute_cell` imports them before running its cell, once per worker process (a
forked worker has them already, a spawned, forkserver or Dask worker imports them on its
first cell), so a formulation registered by a plugin is found in any worker. A plugin that
cannot be imported in a worker fails that worker's cells with the one-line error.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import sys
import time
import traceback
from collections.abc import Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from typing import Any

import pandas as pd
from threadpoolctl import threadpool_limits

from scp_dzone.errors import MissingExtraError, SettingsError
from scp_dzone.problem.registry import load_plugins

from .study import Cell, Study

__all__ = ["WORKER_PRELOAD", "Backend", "Executor", "execute_cell"]

#: Modules a local Dask worker imports when it starts (``Worker(preload=…)``).
DASK_PRELOAD = ("scp_dzone.studies",)
#: Modules the forkserver imports once, before forking the local pool's workers: every
#: study and formulation, and the libraries their first cell would otherwise import.
WORKER_PRELOAD = (
    "numpy",
    "scipy.stats",
    "pandas",
    "cvxpy",
    "clarabel",
    "threadpoolctl",
    "scp_dzone",
    "scp_dzone.formulations",
    "scp_dzone.studies.registry",
    "scp_dzone.studies.backends",
)
#: How long to wait for a Dask scheduler to answer before calling it unreachable.
SCHEDULER_TIMEOUT = "5s"
_THREAD_VARS = (
    "OMP_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "MKL_NUM_THREADS",
    "BLIS_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS",
    "NUMEXPR_NUM_THREADS",
)
#: pyarrow (imported by pandas) starts jemalloc's background purging thread on import, so a
#: forkserver that preloads pandas would be multi-threaded when it forks its workers (and
#: Python 3.12+ would warn). Its bundled jemalloc reads this variable; purging then happens
#: inline, which costs nothing measurable here.
_ARROW_ALLOCATOR = ("JE_ARROW_MALLOC_CONF", "background_thread:false")


def execute_cell(
    study: Study, cell: Cell, key: str, pkg_version: str, plugins: Sequence[str] = ()
) -> pd.DataFrame:
    """Run one cell and return its shard; never raises for an error inside the cell.

    ``plugins`` are imported first (once per process). A cell that raises, or whose
    plugins cannot be imported, gives one row with the cell parameters and ``error`` set to
    ``"Type: message"`` (and ``traceback``). Every row gets the cell parameters (where the
    frame lacks them), ``study``, ``cell`` (the key), ``version``, ``scenario_hash`` (empty
    when the cell has no scenario), ``error`` (empty on success) and ``elapsed_s``.
    """
    t0 = time.perf_counter()
    try:
        load_plugins(plugins)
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


@dataclass(frozen=True, kw_only=True)
class Backend:
    """Where the cells run: exactly one of ``jobs``, ``scheduler``, ``dask_workers``.

    ``jobs`` defaults to the number of cores when nothing is given. ``start_method`` (a
    :mod:`multiprocessing` start method: ``fork``, ``spawn``, ``forkserver``) starts the
    local pool's workers; default ``forkserver`` on Linux, else ``spawn``.
    """

    jobs: int | None = None
    scheduler: str | None = None
    dask_workers: int | None = None
    start_method: str | None = None

    def checked(self) -> Backend:
        given = [n for n in ("jobs", "scheduler", "dask_workers") if getattr(self, n) is not None]
        if len(given) > 1:
            rule = "give only one of --jobs, --scheduler, --dask-workers"
            raise SettingsError("backend", ", ".join(given), rule)
        for name in ("jobs", "dask_workers"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 1):
                raise SettingsError(f"--{name.replace('_', '-')}", v, "must be an integer >= 1")
        methods = multiprocessing.get_all_start_methods()
        if self.start_method is not None and self.start_method not in methods:
            rule = f"must be one of {', '.join(methods)}"
            raise SettingsError("start_method", self.start_method, rule)
        if not given:
            return Backend(jobs=os.cpu_count() or 1, start_method=self.start_method)
        return self

    @property
    def uses_dask(self) -> bool:
        return self.scheduler is not None or self.dask_workers is not None


@contextlib.contextmanager
def _single_thread_env() -> Iterator[None]:
    """One BLAS/OpenMP thread in every child started meanwhile (they read it at import),
    and no background thread in pyarrow's allocator (:data:`_ARROW_ALLOCATOR`)."""
    child = dict.fromkeys(_THREAD_VARS, "1")
    name, value = _ARROW_ALLOCATOR
    child[name] = os.environ.get(name, value)  # a user's own setting stays
    saved = {k: os.environ.get(k) for k in child}
    os.environ.update(child)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


Task = tuple[str, Cell]


def _start_method(chosen: str | None = None) -> str:
    """``chosen``, else ``forkserver`` on Linux, else ``spawn`` (module docstring).

    ``fork`` stays available on request; it copies this process with its threads (tqdm's
    monitor, the BLAS pool), which Python 3.12+ warns about.
    """
    if chosen is not None:
        return chosen
    return "forkserver" if sys.platform.startswith("linux") else "spawn"


def _context(method: str) -> multiprocessing.context.BaseContext:
    """The start method's context; a forkserver imports :data:`WORKER_PRELOAD` first.

    The preload only takes effect when the server starts (the first pool of a process); a
    module that fails to import there is skipped by :mod:`multiprocessing` and imported by
    the worker that needs it.
    """
    ctx = multiprocessing.get_context(method)
    if method == "forkserver":
        ctx.set_forkserver_preload(list(WORKER_PRELOAD))
    return ctx


def _one_blas_thread() -> None:
    """Worker initializer: one BLAS/OpenMP thread.

    A worker forked from this process, or from a forkserver started earlier without
    :func:`_single_thread_env`, inherits a BLAS loaded with one thread per core, for which
    the environment variables come too late; ``threadpoolctl`` sets the libraries' own
    thread counts. Kept for the worker's lifetime.
    """
    threadpool_limits(limits=1)


def _run_local(
    study: Study,
    tasks: Sequence[Task],
    backend: Backend,
    ver: str,
    plugins: Sequence[str],
) -> Iterator[pd.DataFrame]:
    jobs = backend.jobs
    if jobs == 1 or len(tasks) <= 1:
        for key, cell in tasks:
            yield execute_cell(study, cell, key, ver, plugins)
        return
    ctx = _context(_start_method(backend.start_method))
    # A spawned worker (and the forkserver, started at the first submit) imports numpy after
    # _single_thread_env has set the thread counts; a forked one gets them from the
    # initializer.
    with (
        _single_thread_env(),
        ProcessPoolExecutor(
            max_workers=min(jobs, len(tasks)), mp_context=ctx, initializer=_one_blas_thread
        ) as pool,
    ):
        futures = {pool.submit(execute_cell, study, c, k, ver, plugins): (k, c) for k, c in tasks}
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
        preload=list(DASK_PRELOAD),  # the import overlaps the cluster's start
    )
    return Client(cluster), cluster


def _run_dask(
    study: Study, tasks: Sequence[Task], client, ver: str, plugins: Sequence[str]
) -> Iterator[pd.DataFrame]:
    from distributed import as_completed as dask_completed

    futures = {
        client.submit(execute_cell, study, c, k, ver, plugins, key=f"{study.name}-{k}"): (k, c)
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


class Executor:
    """Runs cells on a :class:`Backend`; a context manager (closes a Dask client/cluster).

    Connecting happens on construction, so an unreachable scheduler is reported before
    any work: :class:`~scp_dzone.errors.SettingsError` (or
    :class:`~scp_dzone.errors.MissingExtraError` without the extra ``dask``).
    """

    def __init__(self, backend: Backend | None = None):
        self.backend = (backend or Backend()).checked()
        self._client = self._cluster = None
        if self.backend.uses_dask:
            self._client, self._cluster = _dask_client(self.backend)

    def describe(self) -> dict[str, Any]:
        """Where the cells run, for ``study.toml``: ``backend`` and ``workers``."""
        b = self.backend
        if b.scheduler is not None:
            workers = len(self._client.scheduler_info().get("workers", {}))
            return {"backend": f"dask scheduler {b.scheduler}", "workers": workers}
        if b.dask_workers is not None:
            return {"backend": "dask local cluster", "workers": b.dask_workers}
        if b.jobs == 1:
            return {"backend": "this process", "workers": 1}
        return {"backend": f"local pool ({_start_method(b.start_method)})", "workers": b.jobs}

    def map(
        self, study: Study, tasks: Sequence[Task], version: str, plugins: Sequence[str] = ()
    ) -> Iterator[pd.DataFrame]:
        """Each task's (key, cell) shard frame, in order of completion; every worker imports
        ``plugins`` (:func:`scp_dzone.problem.registry.load_plugins`) before its cells."""
        plugins = tuple(plugins)
        if self._client is not None:
            return _run_dask(study, tasks, self._client, version, plugins)
        return _run_local(study, tasks, self.backend, version, plugins)

    def close(self) -> None:
        if self._client is not None:
            self._client.close()
        if self._cluster is not None:
            self._cluster.close()
        self._client = self._cluster = None

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
