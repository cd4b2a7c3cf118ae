"""Formulation lookup by name, without importing the formulations layer.

The layers import only to their left (``scp_dzone → formulations → …``), yet
``Planner(scenario, formulation="paper-baseline")`` must find a class that lives in
``formulations``. Formulations are therefore published as package entry points in the group
``scp_dzone.formulations``: each entry is either one formulation class (with a ``name``
attribute) or a mapping name → class. The built-in package publishes its registry
(``scp_dzone.formulations.REGISTRY``) this way, and third-party packages can add their own.

Entry points are loaded once; the mappings they point to are kept as they are, not copied,
so a class added to such a mapping later in the process (``formulations.register(MyClass)``)
is found by the next lookup.

**Plugins.** A formulation may also live in a module that is installed nowhere: a *plugin*,
which registers its classes when imported (``scp_dzone.formulations.register``).
:func:`load_plugins` imports plugins given as dotted module names (importable from
``sys.path``, then the current directory) or as paths to ``.py`` files (imported under a
name derived from the resolved path, :func:`plugin_module_name`; the file's folder is not
added to ``sys.path``). The command line does it for ``--plugin MODULE`` and the
environment variable :data:`ENV_VAR`; a study passes the plugins this process loaded
(:func:`loaded_plugins`) to its workers, and a run records them in ``run.toml``. Loading is
idempotent: a plugin already imported in this process (or inherited by a forked worker) is
not imported again. Nothing else imports code: a scenario file or a run folder never does.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import os
import re
import sys
from collections.abc import Iterable, Mapping
from functools import cache
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any

from scp_dzone.errors import SettingsError, UnknownNameError

__all__ = [
    "ENV_VAR",
    "PLUGIN_HINT",
    "formulation_class",
    "formulation_names",
    "load_plugins",
    "loaded_plugins",
    "plugin_module_name",
    "plugin_of",
    "plugins_from_env",
    "resolve_formulation",
]

GROUP = "scp_dzone.formulations"
#: The environment variable listing plugins, separated by :data:`os.pathsep` (``:`` on
#: Linux and macOS, ``;`` on Windows).
ENV_VAR = "SCP_DZONE_PLUGINS"
#: What an unknown formulation's error suggests.
PLUGIN_HINT = "a plugin's formulation needs --plugin MODULE (or SCP_DZONE_PLUGINS)"

#: Every plugin imported in this process, in order: canonical spec (the resolved path of a
#: file, or the module name) → the name of the module in ``sys.modules``.
_LOADED: dict[str, str] = {}


@cache
def _sources() -> tuple[tuple[str, Any], ...]:
    """(entry-point name, loaded object) pairs: live mappings, or single classes."""
    return tuple((ep.name, ep.load()) for ep in entry_points(group=GROUP))


def _registry() -> dict[str, Any]:
    found: dict[str, Any] = {}
    for ep_name, obj in _sources():
        if isinstance(obj, Mapping):
            found.update(obj)
        else:
            found[getattr(obj, "name", ep_name)] = obj
    return found


def formulation_names() -> list[str]:
    """Every registered formulation name, sorted."""
    return sorted(_registry())


def formulation_class(name: str) -> type:
    """The formulation class registered as ``name``.

    Raises
    ------
    UnknownNameError
        If no installed package registers ``name``.
    """
    reg = _registry()
    if name not in reg:
        raise UnknownNameError("formulation", name, list(reg), hint=PLUGIN_HINT)
    return reg[name]


def resolve_formulation(formulation: str | type) -> type:
    """The class for a registered name, or the class itself (it need not be registered)."""
    if isinstance(formulation, type):
        return formulation
    return formulation_class(formulation)


# --------------------------------------------------------------------------- plugins
def _is_file_spec(spec: str) -> bool:
    return spec.endswith(".py") or "/" in spec or os.sep in spec


def plugin_module_name(path: str | Path) -> str:
    """The ``sys.modules`` name a plugin file is imported under: ``scp_dzone_plugin_`` + its
    stem + 8 hex digits of the SHA-256 of its resolved path (the same in every process)."""
    path = Path(path).resolve()
    stem = re.sub(r"\W", "_", path.stem)
    digest = hashlib.sha256(str(path).encode("utf-8")).hexdigest()[:8]
    return f"scp_dzone_plugin_{stem}_{digest}"


def _import_file(path: Path) -> str:
    name = plugin_module_name(path)
    if name in sys.modules:  # imported here before (or inherited by a forked worker)
        return name
    if not path.is_file():
        raise FileNotFoundError(f"no such file {str(path)!r}")
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:  # pragma: no cover - a .py always has a loader
        raise ImportError(f"no loader for {str(path)!r}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses and pickle look classes up by module name
    try:
        spec.loader.exec_module(module)
    except BaseException:
        sys.modules.pop(name, None)
        raise
    return name


def _import_dotted(name: str) -> str:
    """Import ``name`` from ``sys.path``, else from the current directory (which the console
    script does not put on ``sys.path``); the directory is not left on ``sys.path``."""
    importlib.invalidate_caches()  # a module written since the last import is seen
    try:
        importlib.import_module(name)
        return name
    except ModuleNotFoundError as exc:
        cwd = os.getcwd()
        top = name.partition(".")[0]
        if exc.name != top or cwd in sys.path or "" in sys.path:
            raise
    sys.path.append(cwd)
    try:
        importlib.import_module(name)
    finally:
        sys.path.remove(cwd)
    return name


def _canonical(spec: str, field: str) -> str:
    text = spec.strip()
    if _is_file_spec(text):
        if not text.endswith(".py"):
            rule = "must be a dotted module name or the path of a .py file"
            raise SettingsError(field, spec, rule)
        return str(Path(text).expanduser().resolve())
    if not text or not all(part.isidentifier() for part in text.split(".")):
        raise SettingsError(field, spec, "must be a dotted module name or the path of a .py file")
    return text


def load_plugins(specs: Iterable[str], *, field: str = "--plugin") -> list[str]:
    """Import plugin modules, which register formulations when imported.

    Parameters
    ----------
    specs : iterable of str
        Dotted module names (importable from ``sys.path`` or the current directory) or
        paths of ``.py`` files. Empty strings are skipped.
    field : str
        The option named in errors (``--plugin``, or :data:`ENV_VAR`).

    Returns
    -------
    list of str
        The canonical specs of ``specs`` (resolved file paths, module names), in order and
        without repeats: what :func:`loaded_plugins` then includes. A plugin already
        imported in this process is not imported again.

    Raises
    ------
    SettingsError
        ``field = 'SPEC': cannot import (Type: message)`` for a missing module or file and
        for a module that raises on import (which registered nothing then, as far as the
        module's code got), or a spec that is neither a module name nor a ``.py`` path.
    """
    done: list[str] = []
    for spec in specs:
        if not spec.strip():
            continue
        key = _canonical(spec, field)
        if key not in _LOADED:
            try:
                module = _import_file(Path(key)) if _is_file_spec(key) else _import_dotted(key)
            except (Exception, SystemExit) as exc:
                why = f"{type(exc).__name__}: {exc}".splitlines()[0]
                raise SettingsError(field, spec, f"cannot import ({why})") from None
            _LOADED[key] = module
        if key not in done:
            done.append(key)
    return done


def plugins_from_env(environ: Mapping[str, str] | None = None) -> list[str]:
    """The plugin specs of :data:`ENV_VAR` (``os.environ`` by default), split on
    :data:`os.pathsep`, blanks dropped."""
    text = (os.environ if environ is None else environ).get(ENV_VAR, "")
    return [s.strip() for s in text.split(os.pathsep) if s.strip()]


def loaded_plugins() -> list[str]:
    """The canonical specs of every plugin imported in this process, in order (what a run's
    ``run.toml`` and a study's ``study.toml`` record, and a study's workers import)."""
    return list(_LOADED)


def plugin_of(cls: type) -> str | None:
    """The canonical spec of the plugin that defines ``cls``, or None (installed code)."""
    module = getattr(cls, "__module__", None)
    if not isinstance(module, str):
        return None
    for spec, name in _LOADED.items():
        if module == name or module.startswith(name + "."):
            return spec
    return None
