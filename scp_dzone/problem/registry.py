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
"""

from __future__ import annotations

from collections.abc import Mapping
from functools import cache
from importlib.metadata import entry_points
from typing import Any

from scp_dzone.errors import UnknownNameError

__all__ = ["formulation_class", "formulation_names", "resolve_formulation"]

GROUP = "scp_dzone.formulations"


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
        raise UnknownNameError("formulation", name, list(reg))
    return reg[name]


def resolve_formulation(formulation: str | type) -> type:
    """The class for a registered name, or the class itself (it need not be registered)."""
    if isinstance(formulation, type):
        return formulation
    return formulation_class(formulation)
