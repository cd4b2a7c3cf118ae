"""Run folders: the provenance record ``run.toml``, the folder names, the output rules.

A run folder holds the tidy frames of one closed-loop run (``robots``, ``targets``,
``steps``, ``risk`` as parquet), the scenario as run (``scenario.toml``), ``summary.json``
and ``run.toml``: the formulation, every engine and formulation setting in force (defaults
included), the noise levels, seed, steps, the realised-danger settings, the plugins the
process had loaded (``--plugin``, :func:`scp_dzone.problem.registry.load_plugins`), and the
versions of the package and of the numerical libraries. Those two TOML files are everything
needed to rerun it (:func:`scp_dzone.loop.simulate.rerun`, ``scp-dzone run --from``).

Rules that keep results from being lost or clobbered, all checked before a simulation
starts (:func:`check_output_dir`):

- an output folder that is an existing file, or lies under one, is an error;
- a non-empty folder is only written with ``force`` (then only the run's own files are
  replaced; anything else in the folder is left alone);
- the default folder is ``out/runs/<scenario>-<formulation>-<hash>-s<seed>``
  (:func:`default_run_dir`), with the hash of the settings in force, so that runs that
  differ in formulation, settings, noise or seed never share a folder.

A folder is written by :func:`write_run_folder`: into a temporary sibling first, moved into
place when complete, ``run.toml`` last. A folder without ``run.toml`` is therefore never
mistaken for a finished run.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import re
import shutil
import tempfile
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

import tomli_w

from scp_dzone.errors import SettingsError
from scp_dzone.problem.registry import loaded_plugins

__all__ = [
    "DANGER_DEFAULTS",
    "DEFAULT_RUNS_DIR",
    "RUN_FILE",
    "RUN_FILES",
    "RunRecord",
    "check_output_dir",
    "default_run_dir",
    "library_versions",
    "read_run_record",
    "settings_hash",
    "write_run_folder",
]

#: The provenance file; its presence marks a complete run folder (it is written last).
RUN_FILE = "run.toml"
#: Every file a run may write into its folder (``--force`` replaces exactly these).
RUN_FILES = (
    "robots.parquet",
    "targets.parquet",
    "steps.parquet",
    "risk.parquet",
    "scenario.toml",
    "summary.json",
    "trajectories.png",
    "trace.png",
    "risk.png",
    RUN_FILE,
)
#: Root of the default run folders.
DEFAULT_RUNS_DIR = Path("out") / "runs"
#: Version of the ``run.toml`` layout.
RUN_FORMAT = 1
#: Distributions whose versions a run records (their numerics decide the results).
_LIBRARIES = ("scp_dzone", "numpy", "scipy", "cvxpy", "clarabel", "osqp", "pandas", "pyarrow")
_NOISE_KEYS = ("localization_noise", "actuation_noise")
#: ``[simulation]`` danger settings a run record holds (:mod:`scp_dzone.loop.danger`), defaults.
DANGER_DEFAULTS = {
    "danger": "none",
    "source": "per-run",
    "sensor_failure": "permanent",
    "source_seed": 0,
}


def library_versions() -> dict[str, str]:
    """Versions of Python, the package and the numerical libraries, as strings."""
    out = {"python": platform.python_version()}
    for name in _LIBRARIES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def settings_hash(
    in_force: Mapping[str, Any],
    noise: Mapping[str, float],
    danger: Mapping[str, Any] | None = None,
) -> str:
    """8 hex digits of SHA-256 over the settings in force, the noise levels and, when
    ``danger`` is not ``"none"``, the danger settings (so that runs without realised
    danger keep the hash they always had).

    Parameters
    ----------
    in_force : mapping
        ``{"formulation": ..., "engine": {...}, "settings": {...}}`` as returned by
        :meth:`scp_dzone.loop.planner.Planner.settings_in_force`.
    noise : mapping
        ``localization_noise`` and ``actuation_noise`` of the run.
    danger : mapping, optional
        The keys of :data:`DANGER_DEFAULTS`.
    """
    payload = {"planner": dict(in_force), "noise": {k: float(noise[k]) for k in _NOISE_KEYS}}
    if danger is not None and danger.get("danger", "none") != "none":
        payload["danger"] = {k: danger[k] for k in DANGER_DEFAULTS}
    text = json.dumps(payload, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:8]


@dataclass(frozen=True, kw_only=True)
class RunRecord:
    """Everything ``run.toml`` holds about a run besides its scenario.

    Attributes
    ----------
    formulation : str
        Registered formulation name.
    engine, settings : mapping
        Engine (:class:`~scp_dzone.engine.settings.SCPSettings`) and formulation settings in force,
        defaults included, as plain TOML values.
    seed, steps : int
        Seed of all noise and the control steps run.
    localization_noise, actuation_noise : float
        The noise standard deviations used.
    versions : mapping
        Library versions of the machine that produced the run (:func:`library_versions`).
    danger : mapping
        ``danger, source, sensor_failure, source_seed`` of the run (:data:`DANGER_DEFAULTS`
        when absent, as in a ``run.toml`` written before realised danger existed).
    plugins : tuple of str
        The plugins loaded in the process that made the run (resolved ``.py`` paths or
        module names, :func:`~scp_dzone.problem.registry.loaded_plugins` by default): what a
        rerun must load again (``--plugin``) when the formulation is one of theirs. Empty
        when absent from ``run.toml``.
    """

    formulation: str
    engine: Mapping[str, Any] = field(default_factory=dict)
    settings: Mapping[str, Any] = field(default_factory=dict)
    seed: int
    steps: int
    localization_noise: float = 0.0
    actuation_noise: float = 0.0
    versions: Mapping[str, str] = field(default_factory=library_versions)
    danger: Mapping[str, Any] = field(default_factory=lambda: dict(DANGER_DEFAULTS))
    plugins: tuple[str, ...] = field(default_factory=lambda: tuple(loaded_plugins()))

    @property
    def in_force(self) -> dict[str, Any]:
        """``{"formulation", "engine", "settings"}``, the form of ``settings_in_force()``."""
        return {
            "formulation": self.formulation,
            "engine": dict(self.engine),
            "settings": dict(self.settings),
        }

    @property
    def noise(self) -> dict[str, float]:
        return {
            "localization_noise": self.localization_noise,
            "actuation_noise": self.actuation_noise,
        }

    @property
    def settings_hash(self) -> str:
        """:func:`settings_hash` of this run (the middle of its default folder name)."""
        return settings_hash(self.in_force, self.noise, self.danger)

    def planner_settings(self) -> dict[str, Any]:
        """Engine and formulation settings as keywords for a planner (TOML arrays, which
        the settings dataclasses hold as tuples, become tuples again)."""
        merged = {**self.engine, **self.settings}
        return {k: tuple(v) if isinstance(v, list) else v for k, v in merged.items()}

    def to_dict(self) -> dict[str, Any]:
        """The ``run.toml`` document."""
        return {
            "format": RUN_FORMAT,
            "formulation": self.formulation,
            "seed": int(self.seed),
            "steps": int(self.steps),
            "settings_hash": self.settings_hash,
            "noise": self.noise,
            "engine": dict(self.engine),
            "settings": dict(self.settings),
            "versions": dict(self.versions),
            "danger": dict(self.danger),
            "plugins": list(self.plugins),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], *, source: str) -> RunRecord:
        """Parse a ``run.toml`` document; a missing or mistyped entry is a SettingsError."""

        def entry(key: str, kind: type | tuple[type, ...], where: Mapping = d) -> Any:
            v = where.get(key)
            if not isinstance(v, kind) or isinstance(v, bool):
                need = f"must be {_kind_name(kind)}"
                raise SettingsError(
                    f"{source}: {key}", v, need if key in where else f"missing; {need}"
                )
            return v

        if d.get("format", RUN_FORMAT) != RUN_FORMAT:
            rule = f"unsupported layout (this version reads format {RUN_FORMAT})"
            raise SettingsError(f"{source}: format", d.get("format"), rule)
        values = {
            "formulation": entry("formulation", str),
            "seed": entry("seed", int),
            "steps": entry("steps", int),
        }
        noise = entry("noise", dict)
        for key in _NOISE_KEYS:
            values[key] = float(entry(key, (int, float), noise))
        for key in ("engine", "settings", "versions"):
            values[key] = entry(key, dict)
        danger = d.get("danger", {})
        if not isinstance(danger, dict):
            raise SettingsError(f"{source}: danger", danger, "must be a table")
        values["danger"] = {**DANGER_DEFAULTS}
        for key, default in DANGER_DEFAULTS.items():
            if key in danger:
                values["danger"][key] = entry(key, type(default), danger)
        plugins = d.get("plugins", [])
        if not isinstance(plugins, list) or not all(isinstance(p, str) for p in plugins):
            raise SettingsError(f"{source}: plugins", plugins, "must be an array of strings")
        values["plugins"] = tuple(plugins)
        return cls(**values)

    def version_differences(self) -> list[str]:
        """``"numpy 2.4.6 -> 2.4.7"`` for each library whose version differs here."""
        here = library_versions()
        return [
            f"{k} {v} -> {here.get(k, 'not installed')}"
            for k, v in self.versions.items()
            if here.get(k) != v
        ]


def _kind_name(kind: type | tuple[type, ...]) -> str:
    names = {dict: "a table", str: "a string", int: "an integer", float: "a number"}
    kinds = kind if isinstance(kind, tuple) else (kind,)
    return " or ".join(dict.fromkeys(names[k] for k in kinds))


def write_run_toml(record: RunRecord, path: Path) -> None:
    """Write ``record`` as TOML to ``path`` (tomli-w)."""
    path.write_bytes(tomli_w.dumps(record.to_dict()).encode("utf-8"))


def read_run_record(run_dir: str | Path, *, name: str = "run_dir") -> RunRecord:
    """Read ``run_dir/run.toml``.

    Raises
    ------
    SettingsError
        When ``run_dir`` is not a folder, has no ``run.toml`` (not a run folder, or one whose
        writing did not finish) or the file is malformed; the message names ``name``.
    """
    folder = Path(run_dir)
    if not folder.is_dir():
        raise SettingsError(name, str(folder), "is not a folder")
    path = folder / RUN_FILE
    if not path.is_file():
        rule = f"has no {RUN_FILE}: not a complete run folder"
        raise SettingsError(name, str(folder), rule)
    try:
        d = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise SettingsError(name, str(path), f"not valid TOML ({exc})") from None
    return RunRecord.from_dict(d, source=str(path))


def default_run_dir(
    scenario: str, record: RunRecord, *, root: str | Path = DEFAULT_RUNS_DIR
) -> Path:
    """``root/<scenario>-<formulation>-<settings hash>-s<seed>``.

    Characters other than letters, digits, ``.``, ``_`` and ``-`` in the scenario name are
    replaced by ``_`` so that the name is one path component.
    """
    safe = re.sub(r"[^A-Za-z0-9._-]", "_", scenario) or "scenario"
    return Path(root) / f"{safe}-{record.formulation}-{record.settings_hash}-s{record.seed}"


def check_output_dir(
    out: str | Path, *, force: bool, name: str = "--out", force_hint: str = "--force"
) -> Path:
    """Refuse an output folder that would lose or clobber something; returns it as a Path.

    Raises
    ------
    SettingsError
        ``out`` is an existing file or lies under one; or it is a non-empty folder and
        ``force`` is false; or the nearest existing folder above it is not writable.
    """
    out = Path(out)
    for p in (out, *out.parents):
        if p.exists() and not p.is_dir():
            if p == out:
                raise SettingsError(name, str(out), "is an existing file, not a folder")
            raise SettingsError(name, str(out), f"lies under the file {str(p)!r}")
    if out.is_dir() and any(out.iterdir()) and not force:
        rule = f"is not empty; pass {force_hint} to replace its run files, or choose another {name}"
        raise SettingsError(name, str(out), rule)
    existing = next(p for p in (out, *out.parents, Path(".")) if p.exists())
    if not os.access(existing, os.W_OK | os.X_OK):
        raise SettingsError(name, str(out), f"cannot be written ({str(existing)!r} is read-only)")
    return out


def write_run_folder(
    out: str | Path, write: Callable[[Path], None], *, force: bool, name: str = "out_dir"
) -> Path:
    """Write a run folder so that an interrupted write never looks complete.

    ``write(folder)`` writes the run's files into a fresh temporary sibling of ``out``; they
    are then moved into place: by one rename when ``out`` is missing or empty, else
    (``force``) file by file after removing the old ``run.toml``, with the run files the
    new run did not write removed (a stale figure) and ``run.toml`` moved last.

    Parameters
    ----------
    out : path
        Destination folder (:func:`check_output_dir` rules apply).
    write : callable
        Writes the run's files, ``run.toml`` included, into the folder it is given.
    force : bool
        Allow replacing the run files of a non-empty folder.
    name : str
        Field named in errors.
    """
    out = check_output_dir(out, force=force, name=name, force_hint="force=True")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    try:
        write(tmp)
        if not out.exists() or not any(out.iterdir()):
            if out.exists():
                out.rmdir()
            os.replace(tmp, out)
            return out
        (out / RUN_FILE).unlink(missing_ok=True)
        written = {p.name for p in tmp.iterdir()}
        for stale in set(RUN_FILES) - written:
            (out / stale).unlink(missing_ok=True)
        for fname in sorted(written - {RUN_FILE}) + [RUN_FILE] * (RUN_FILE in written):
            os.replace(tmp / fname, out / fname)
        tmp.rmdir()
        return out
    finally:
        if tmp.exists():  # only the temporary folder this call made
            shutil.rmtree(tmp)
