"""Where the figures get their data: run folders, study results, or fresh quick runs.

Every figure reads through the two functions here, so that pointing the figures at other
data (the ``paper-sensing`` / ``paper-comm`` study outputs, say) changes this module only.

- :func:`load_runs` returns one :class:`~scp_dzone.reporting.result.SimulationResult` per
  scenario name: taken from a mapping given by the caller (results or run folders), read
  from ``RESULTS/NAME/`` (a folder written by ``scp-dzone run NAME --out RESULTS/NAME``),
  or simulated with ``paper-baseline`` when no results are given (``quick``: fewer steps).
  Simulations are cached per process, so figures that share runs share the work.
- :func:`load_study` returns a study's ``results.parquet`` as a DataFrame, from
  ``RESULTS/NAME/`` or ``RESULTS/NAME-quick/`` (the layout of ``scp-dzone study run``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from functools import lru_cache
from pathlib import Path

import pandas as pd

from scp_dzone.errors import SettingsError
from scp_dzone.loop.simulate import SimulationResult, simulate
from scp_dzone.reporting.runs import RUN_FILE
from scp_dzone.scenario import load_scenario
from scp_dzone.studies.registry import get_study
from scp_dzone.studies.runner import run_study

__all__ = [
    "COMM_SETTINGS",
    "DEFAULT_STUDIES",
    "FORMULATION",
    "MIXED",
    "QUICK_STEPS",
    "SENSING_SETTINGS",
    "check_runs",
    "load_runs",
    "load_study",
    "study_file",
]

#: The paper's three sensing settings (Fig. bm_typeI_qualitative rows) and comm settings.
SENSING_SETTINGS = ("paper-sensing-1", "paper-sensing-2", "paper-sensing-3")
COMM_SETTINGS = ("paper-comm-1", "paper-comm-2", "paper-comm-3")
MIXED = "paper-mixed"
FORMULATION = "paper-baseline"
#: Steps of a quick run (a full run uses the scenario's own ``steps``).
QUICK_STEPS = 30
#: Where ``scp-dzone study run`` writes by default.
DEFAULT_STUDIES = Path("out") / "studies"

Runs = Mapping[str, SimulationResult | str | Path] | str | Path | None


@lru_cache(maxsize=32)
def _simulated(name: str, steps: int, seed: int) -> SimulationResult:
    return simulate(name, FORMULATION, steps=steps, seed=seed)


def _folder(name: str, runs) -> Path | None:
    """The run folder of ``name`` that ``runs`` points to, or None when it gives a result."""
    if isinstance(runs, Mapping):
        item = runs[name]
        return None if isinstance(item, SimulationResult) else Path(item)
    return Path(runs) / name


def check_runs(names: Sequence[str], runs: Runs = None) -> None:
    """Raise :class:`~scp_dzone.errors.SettingsError` unless ``runs`` provides every name (cheap: no
    reading).

    With ``runs=None`` the names must be loadable scenarios (they will be simulated).
    """
    for name in names:
        if runs is None:
            load_scenario(name)
            continue
        if isinstance(runs, Mapping) and name not in runs:
            raise SettingsError("runs", sorted(runs), f"has no entry for scenario {name!r}")
        folder = _folder(name, runs)
        if folder is not None and not (folder / RUN_FILE).is_file():
            rule = f"must be a run folder of {name} (from `scp-dzone run {name} --out ...`)"
            raise SettingsError("results", str(folder), rule)


def load_runs(
    names: Sequence[str], runs: Runs = None, *, quick: bool = False, seed: int = 0
) -> dict[str, SimulationResult]:
    """One result per scenario name, in the order given.

    Parameters
    ----------
    names : sequence of str
        Scenario names (built-in or files).
    runs : mapping, str or Path, optional
        A mapping ``name -> SimulationResult | run folder``, or a folder holding one run
        folder per name (``RESULTS/NAME``). None: simulate each name with ``paper-baseline``.
    quick : bool
        Simulated runs take :data:`QUICK_STEPS` steps instead of the scenario's ``steps``.
    seed : int
        Seed of simulated runs.

    Raises
    ------
    SettingsError
        When ``runs`` lacks a name or a folder is not a run folder (checked before reading).
    """
    check_runs(names, runs)
    out = {}
    for name in names:
        if runs is None:
            steps = QUICK_STEPS if quick else load_scenario(name).steps
            out[name] = _simulated(name, steps, seed)
            continue
        folder = _folder(name, runs)
        out[name] = runs[name] if folder is None else SimulationResult.load(folder)
    return out


def study_file(name: str, results: str | Path | None = None, *, quick: bool = False) -> Path:
    """Path of study ``name``'s ``results.parquet`` under ``results`` (or the default).

    ``quick`` prefers ``NAME-quick`` over ``NAME``; either is taken when only one exists.

    Raises
    ------
    SettingsError
        When neither exists, naming the command that makes it.
    """
    root = DEFAULT_STUDIES if results is None else Path(results)
    order = [f"{name}-quick", name] if quick else [name, f"{name}-quick"]
    for folder in order:
        path = root / folder / "results.parquet"
        if path.is_file():
            return path
    if (root / "results.parquet").is_file() and root.name in (name, f"{name}-quick"):
        return root / "results.parquet"  # --results pointed at the study folder itself
    rule = f"has no {name}/results.parquet: run `scp-dzone study run {name}` first"
    raise SettingsError("results", str(root), rule)


def ensure_study(name: str, *, quick: bool = False) -> Path:
    """Study ``name``'s results under :data:`DEFAULT_STUDIES`, running its quick study
    there first when neither ``NAME`` nor ``NAME-quick`` exists (what ``scp-dzone figures``
    and ``make figures`` do on a clean checkout). A study whose cells fail is an error: a
    figure of a partial grid would silently misreport it."""
    try:
        return study_file(name, quick=quick)
    except SettingsError:
        pass
    print(f"{name}: no results under {DEFAULT_STUDIES}, running its quick study")
    run = run_study(get_study(name), quick=True, out=DEFAULT_STUDIES / f"{name}-quick")
    if not run.ok:
        rule = "the quick study has failed cells: see its table"
        raise SettingsError("results", str(DEFAULT_STUDIES / f"{name}-quick"), rule)
    return study_file(name, quick=True)


def load_study(
    name: str, results: str | Path | pd.DataFrame | None = None, *, quick: bool = False
) -> pd.DataFrame:
    """Study ``name``'s ``results.parquet``, without the rows of failed cells.

    ``results`` is a folder as in :func:`study_file`, the ``.parquet`` file itself, or a
    DataFrame. A failed cell is a row whose ``error`` is not empty (the study runner
    records it so); it carries no metrics and is left out.
    """
    if isinstance(results, pd.DataFrame):
        frame = results
    elif results is not None and Path(results).suffix == ".parquet":
        if not Path(results).is_file():
            raise SettingsError("results", str(results), "no such file")
        frame = pd.read_parquet(results)
    else:
        frame = pd.read_parquet(study_file(name, results, quick=quick))
    if "error" in frame.columns:
        frame = frame[frame["error"].fillna("").astype(str) == ""]
    return frame
