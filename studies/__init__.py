"""Pandas-driven experiments: a study is a grid of cells mapped to tidy DataFrames.

Run them with ``scp-dzone study run NAME`` or from Python::

    from scp_dzone.studies import get_study, run_study, Backend
    run = run_study(get_study("tightness"), quick=True, backend=Backend(jobs=2))
    run.tables["half-space bound / exact probability"]

Modules: :mod:`~scp_dzone.studies.study` (the model, cell keys), :mod:`.backends`
(this process, a local pool or Dask), :mod:`.runner` (resumable shards, the folder),
:mod:`.tables` (Markdown, LaTeX, CSV), :mod:`.metrics` (metrics of a closed-loop run),
:mod:`.variants` (a formulation with its settings as one text), the studies
:mod:`.tightness`, :mod:`.paper`, :mod:`.compare`, :mod:`.performance`,
:mod:`.resilience` and :mod:`.registry`. Names are imported lazily so that the
``scp-dzone`` command line loads this package's CLI without the studies.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = [
    "Backend",
    "Study",
    "StudyRun",
    "cell_key",
    "get_study",
    "load_results",
    "register",
    "run_study",
    "study_names",
]

_WHERE = {
    "Backend": "backends",
    "StudyRun": "runner",
    "load_results": "runner",
    "run_study": "runner",
    "Study": "study",
    "cell_key": "study",
    "get_study": "registry",
    "register": "registry",
    "study_names": "registry",
}


def __getattr__(name: str) -> Any:
    if name not in _WHERE:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
