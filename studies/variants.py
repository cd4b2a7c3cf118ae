"""Variants: a registered formulation with its settings, named by one text.

The ``formulations``, ``tradeoff`` and ``resilience`` studies take a *variant text* on their
formulation axis (``--set formulation=…``, ``--set variant=…`` in ``formulations``):

- ``NAME``: a registered formulation (:func:`scp_dzone.problem.registry.formulation_names`,
  plugins included) with its default settings;
- ``NAME:KEY=VALUE[:KEY=VALUE…]``: the same with engine or formulation settings, each
  value a Python literal where it parses, else a string (as ``scp-dzone run --set``), e.g.
  ``multi-step:horizon=3`` or ``paper-baseline:surrogate=information:max_iterations=10``;
- one of the named variants of :data:`VARIANTS` (``multi-step-H3``, ``information``, …),
  which take precedence over the rule above.

Colons, equals signs and hyphens pass through the shell unquoted and through ``--set``'s
comma-separated lists (:func:`~scp_dzone.studies.study.parse_grid_overrides`), so a variant
needs no quoting. The text itself is the variant's label in the frames and the tables.
:func:`parse_variant` checks the name and the settings (names and values) before any cell
runs; a bad text is one line naming it.
"""

from __future__ import annotations

import ast
import dataclasses
import json
from dataclasses import dataclass, field
from typing import Any

from scp_dzone.engine.settings import SCPSettings
from scp_dzone.errors import SettingsError
from scp_dzone.problem.registry import formulation_class

__all__ = ["SEPARATOR", "VARIANTS", "Variant", "parse_variant", "settings_columns"]

#: Separates the formulation name and each ``KEY=VALUE`` of a variant text.
SEPARATOR = ":"

#: Named variants: name → (formulation, settings). The default variants of the
#: ``formulations`` study, in its order; every study taking variants accepts these names.
VARIANTS: dict[str, tuple[str, dict]] = {
    "paper-baseline": ("paper-baseline", {}),
    "multi-step-H3": ("multi-step", {"horizon": 3}),
    "multi-step-H5": ("multi-step", {"horizon": 5}),
    "exact-integral": ("exact-integral", {}),
    "information": ("paper-baseline", {"surrogate": "information"}),
    "risk-neutral": ("risk-neutral", {}),
    "deterministic": ("deterministic", {}),
    "reference-nlp": ("reference-nlp", {}),
}


@dataclass(frozen=True)
class Variant:
    """A parsed variant text.

    Attributes
    ----------
    label : str
        The text, stripped: the variant's label in frames and tables.
    formulation : str
        The registered formulation name.
    settings : dict
        Engine and formulation settings by name (empty for the defaults).
    """

    label: str
    formulation: str
    settings: dict[str, Any] = field(default_factory=dict)


def _literal(text: str) -> Any:
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text


def _split(text: str, field_name: str) -> tuple[str, dict[str, Any]]:
    name, *items = (part.strip() for part in text.split(SEPARATOR))
    settings: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key.isidentifier():
            rule = f"setting {item!r} must look like key=value (NAME:KEY=VALUE:KEY=VALUE...)"
            raise SettingsError(field_name, text, rule)
        if key in settings:
            raise SettingsError(field_name, text, f"setting {key!r} is given twice")
        settings[key] = _literal(raw.strip())
    return name, settings


def _check_settings(cls: type, settings: dict[str, Any], text: str, field_name: str) -> None:
    """Names and values of ``settings`` for ``cls``, without a scenario: the engine's
    fields build an :class:`~scp_dzone.engine.settings.SCPSettings`, the rest the class'
    ``Settings`` dataclass (each validates itself)."""
    engine_keys = SCPSettings.field_names()
    own_cls = getattr(cls, "Settings", None)
    own_keys = {f.name for f in dataclasses.fields(own_cls)} if own_cls is not None else set()
    for key in settings:
        if key not in engine_keys and key not in own_keys:
            known = ", ".join(sorted(own_keys)) or "none"
            rule = f"{key!r} is not a setting of {cls.name} (its own: {known}; or the engine's)"
            raise SettingsError(field_name, text, rule)
    engine = {k: v for k, v in settings.items() if k in engine_keys}
    own = {k: v for k, v in settings.items() if k not in engine_keys}
    try:
        SCPSettings(**engine)
        if own_cls is not None:
            own_cls(**own)
    except (SettingsError, TypeError, ValueError) as exc:
        raise SettingsError(field_name, text, str(exc).splitlines()[0]) from None


def parse_variant(text: Any, *, field_name: str = "--set formulation") -> Variant:
    """The formulation and settings a variant text names (module docstring).

    Parameters
    ----------
    text : str
        ``NAME``, ``NAME:KEY=VALUE[:KEY=VALUE…]`` or a key of :data:`VARIANTS`.
    field_name : str
        The field named in errors.

    Returns
    -------
    Variant

    Raises
    ------
    UnknownNameError
        The formulation is not registered (the message suggests ``--plugin``).
    SettingsError
        The text is empty or malformed, or a setting is unknown to the formulation or has a
        value its settings refuse.
    """
    if not isinstance(text, str) or not text.strip():
        rule = "must be a formulation name, NAME:KEY=VALUE:..., or a named variant"
        raise SettingsError(field_name, text, rule)
    label = text.strip()
    if label in VARIANTS:
        name, settings = VARIANTS[label]
        settings = dict(settings)
    else:
        name, settings = _split(label, field_name)
    cls = formulation_class(name)
    _check_settings(cls, settings, label, field_name)
    return Variant(label=label, formulation=name, settings=settings)


def settings_columns(run) -> dict[str, str]:
    """The settings a run had in force, as frame columns: ``settings`` (the formulation's
    own, defaults included) and ``engine`` (every engine setting), each as canonical JSON,
    and ``settings_hash`` (:attr:`~scp_dzone.reporting.runs.RunRecord.settings_hash`)."""
    record = run.record

    def text(d) -> str:
        return json.dumps(dict(d), sort_keys=True, separators=(",", ":"))

    return {
        "settings": text(record.settings),
        "engine": text(record.engine),
        "settings_hash": record.settings_hash,
    }
