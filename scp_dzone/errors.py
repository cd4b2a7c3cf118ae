"""Typed errors of the toolkit, in one place.

A *user* error (bad scenario file, bad setting, unknown name) is one line that names the
field, the offending value and the rule; the CLI prints it and exits with code 2. Solver
trouble inside a simulation is never raised to the caller: the engine recovers and records
it (see :mod:`scp_dzone.engine.scp`), so :class:`SolverError` only escapes from explicit single
solves when every fallback has failed.
"""

from __future__ import annotations

__all__ = [
    "MISSING",
    "MissingExtraError",
    "ScenarioError",
    "ScpDzoneError",
    "SettingsError",
    "SolverError",
    "UnknownNameError",
]


class ScpDzoneError(Exception):
    """Base class of every error raised on purpose by scp_dzone."""


class ScenarioError(ScpDzoneError, ValueError):
    """A scenario file or object breaks the schema.

    Parameters
    ----------
    field : str
        Dotted path of the offending entry, e.g. ``"sensing_zones[0].radius"``.
    value : object
        The value found (``None`` when the entry is missing).
    rule : str
        The rule it breaks, phrased so that ``"<field> = <value>: <rule>"`` reads well.
    source : str, optional
        The file or built-in name, prefixed to the message when given.
    """

    def __init__(self, field: str, value: object, rule: str, source: str | None = None):
        self.field, self.value, self.rule, self.source = field, value, rule, source
        where = f"{source}: " if source else ""
        shown = "missing" if value is MISSING else f"= {value!r}"
        super().__init__(f"{where}{field} {shown}: {rule}")


class SettingsError(ScpDzoneError, ValueError):
    """A planner, formulation or engine setting is invalid (same one-line form)."""

    def __init__(self, field: str, value: object, rule: str):
        self.field, self.value, self.rule = field, value, rule
        super().__init__(f"{field} = {value!r}: {rule}")


class UnknownNameError(ScpDzoneError, KeyError):
    """A name (formulation, built-in scenario, solver) is not registered.

    ``hint``, when given, ends the line (e.g. how to register a plugin's formulation).
    """

    def __init__(self, kind: str, name: str, known: list[str], hint: str | None = None):
        self.kind, self.name, self.known, self.hint = kind, name, list(known), hint
        tail = f"; {hint}" if hint else ""
        super().__init__(f"unknown {kind} {name!r}; known: {', '.join(sorted(known))}{tail}")

    def __str__(self) -> str:  # KeyError would quote the whole message
        return self.args[0]


class SolverError(ScpDzoneError, RuntimeError):
    """Every solver and fallback failed on an explicit, single solve."""


class MissingExtraError(ScpDzoneError, ImportError):
    """An optional dependency is needed; the message names the extra to install."""

    def __init__(self, feature: str, extra: str, package: str):
        super().__init__(
            f"{feature} needs the optional package {package!r}: pip install 'scp_dzone[{extra}]'"
        )


class _Missing:
    def __repr__(self) -> str:
        return "missing"


#: Sentinel value for :class:`ScenarioError` when a required entry is absent (shown as
#: ``field missing`` instead of ``field = …``).
MISSING = _Missing()
