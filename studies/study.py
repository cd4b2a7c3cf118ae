"""The study model: a named grid of cells, a function per cell, a reduction to tables.

A *cell* is a plain dict of JSON scalars (scenario × formulation × setting overrides × seed,
or a static study's own parameters). A study declares its grid as *axes* — name → tuple of
values — that expand to cells (the Cartesian product unless the study says otherwise), a
``run_cell(cell) -> DataFrame`` and a ``reduce(frames) -> {title: DataFrame}``. The runner
(:mod:`scp_dzone.studies.runner`) maps cells to frames; nothing here runs anything.

Cells are identified by :func:`cell_key`, a SHA-256 of the canonical JSON of the study name
and the cell, so the same cell always lands in the same shard file.
"""

from __future__ import annotations

import ast
import hashlib
import itertools
import json
import math
import numbers
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import pandas as pd

from scp_dzone.errors import SettingsError

__all__ = [
    "Cell",
    "Study",
    "canonical_json",
    "cell_key",
    "check_integers",
    "parse_grid_overrides",
    "product_cells",
]

#: A cell: setting name → JSON scalar.
Cell = dict[str, Any]
Axes = dict[str, tuple[Any, ...]]


def check_integers(cell: Cell, minimums: Mapping[str, int]) -> None:
    """Each ``cell[key]`` an integer (not a bool) of at least ``minimums[key]``: the count
    axes of a grid (steps, seeds, sizes), one line naming the ``--set`` key otherwise."""
    for key, low in minimums.items():
        v = cell[key]
        if isinstance(v, bool) or not isinstance(v, numbers.Integral) or v < low:
            raise SettingsError(f"--set {key}", v, f"must be an integer >= {low}")


def canonical_json(obj: Any) -> str:
    """JSON with sorted keys and no whitespace: equal dicts give equal text."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


def cell_key(study: str, cell: Mapping[str, Any]) -> str:
    """Stable 16-hex-digit name of a cell: SHA-256 of the canonical JSON of study and cell."""
    text = canonical_json({"study": study, "cell": dict(cell)})
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


def product_cells(axes: Axes) -> list[Cell]:
    """Every combination of the axis values, the first axis varying slowest."""
    names = list(axes)
    return [dict(zip(names, combo, strict=True)) for combo in itertools.product(*axes.values())]


def _scalar_ok(v: Any) -> bool:
    if isinstance(v, str | bool):
        return True
    return isinstance(v, numbers.Real) and math.isfinite(v)


def _kind(v: Any) -> str:
    if isinstance(v, bool):
        return "bool"
    if isinstance(v, numbers.Integral):
        return "int"
    if isinstance(v, numbers.Real):
        return "number"
    return "str"


@dataclass(frozen=True, kw_only=True)
class Study:
    """A registered experiment.

    Attributes
    ----------
    name : str
        Registry name (``scp-dzone study run NAME``).
    description : str
        One line, shown by ``scp-dzone study list``.
    axes : callable
        ``axes(quick: bool) -> {name: tuple of values}``: the default grid, full or quick.
    run_cell : callable
        ``run_cell(cell) -> DataFrame``: one cell's tidy rows. Module-level (it is pickled
        to the workers).
    reduce : callable
        ``reduce(frames) -> {title: DataFrame}``: the summary tables from the rows of the
        successful cells (each row carrying its cell's parameters as columns), given as a
        sequence of frames to concatenate — the runner passes one frame of every such row
        in grid order. The first table is the main one (``table.csv``).
    expand : callable
        ``expand(axes) -> list of cells``; default :func:`product_cells`.
    choices : mapping
        Allowed values per axis (checked against ``--set`` values before any work).
    check : callable, optional
        ``check(cell)`` raises :class:`~scp_dzone.errors.SettingsError` for a bad cell;
        called on every cell before any work starts.
    aliases : mapping
        Other names ``--set`` accepts for an axis: alias → axis (``formulation`` for the
        ``variant`` axis of the ``formulations`` study).
    wall_clock : tuple of str
        Result columns that measure wall time (they differ between identical runs).
    """

    name: str
    description: str
    axes: Callable[[bool], Axes]
    run_cell: Callable[[Cell], pd.DataFrame]
    reduce: Callable[[Sequence[pd.DataFrame]], dict[str, pd.DataFrame]]
    expand: Callable[[Axes], list[Cell]] = product_cells
    choices: Mapping[str, tuple[Any, ...]] = field(default_factory=dict)
    check: Callable[[Cell], None] | None = None
    aliases: Mapping[str, str] = field(default_factory=dict)
    wall_clock: tuple[str, ...] = ()

    def grid(
        self,
        *,
        quick: bool = False,
        overrides: Mapping[str, Sequence[Any]] | None = None,
        seeds: int | None = None,
    ) -> tuple[Axes, list[Cell]]:
        """The axes after overrides and the cells they expand to, every cell checked.

        Parameters
        ----------
        quick : bool
            Start from the quick grid.
        overrides : mapping, optional
            Axis name (or one of its :attr:`aliases`) → replacement values
            (``--set key=v1,v2``).
        seeds : int, optional
            Replace the ``seed`` axis by ``0, …, seeds − 1``.

        Raises
        ------
        SettingsError
            Unknown axis, a value of the wrong type or outside the axis' choices, a study
            without seeds given ``seeds``, or a cell the study's ``check`` refuses.
        """
        axes = dict(self.axes(quick))
        replaced: dict[str, str] = {}
        for name, values in (overrides or {}).items():
            key = self.aliases.get(name, name)
            if key not in axes:
                rule = f"is not an axis of study {self.name!r}; axes: {', '.join(axes)}"
                raise SettingsError("--set", name, rule)
            if key in replaced:
                rule = f"names the axis {key!r} as --set {replaced[key]} does; give one"
                raise SettingsError("--set", name, rule)
            replaced[key] = name
            axes[key] = self._checked_values(key, values, axes[key])
        if seeds is not None:
            if "seed" not in axes:
                raise SettingsError("--seeds", seeds, f"study {self.name!r} has no seed axis")
            if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
                raise SettingsError("--seeds", seeds, "must be an integer >= 1")
            axes["seed"] = tuple(range(seeds))
        cells = self.expand(axes)
        keys = [cell_key(self.name, c) for c in cells]
        if len(set(keys)) != len(keys):
            raise SettingsError("--set", "repeated values", "every cell must be distinct")
        if self.check is not None:
            for c in cells:
                self.check(c)
        return axes, cells

    def _checked_values(self, key: str, values: Sequence[Any], default: tuple) -> tuple:
        values = tuple(values)
        if not values:
            raise SettingsError(f"--set {key}", "", "needs at least one value")
        kinds = {_kind(v) for v in default}
        numeric = {"int", "number"}
        out = []
        for v in values:
            if not _scalar_ok(v):
                raise SettingsError(f"--set {key}", v, "must be a finite number, bool or string")
            k = _kind(v)
            if k in numeric and kinds <= numeric:
                # 1 and 1.0 would hash to different cells: one type per axis.
                if kinds == {"int"}:
                    if not float(v).is_integer():
                        raise SettingsError(f"--set {key}", v, "must be an integer")
                    v = int(v)
                else:
                    v = float(v)
            elif k not in kinds:
                rule = f"must be of the axis' type ({'/'.join(sorted(kinds))})"
                raise SettingsError(f"--set {key}", v, rule)
            allowed = self.choices.get(key)
            if allowed is not None and v not in allowed:
                rule = f"must be one of {', '.join(map(str, allowed))}"
                raise SettingsError(f"--set {key}", v, rule)
            out.append(v)
        return tuple(out)


def _split_values(raw: str) -> list[str]:
    """``raw`` split at the commas outside brackets and quotes (``(1, 2),3`` is two values)."""
    parts, depth, quote, start = [], 0, "", 0
    for i, ch in enumerate(raw):
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch in "([{":
            depth += 1
        elif ch in ")]}":
            depth = max(depth - 1, 0)
        elif ch == "," and depth == 0:
            parts.append(raw[start:i])
            start = i + 1
    parts.append(raw[start:])
    return parts


def parse_grid_overrides(items: Sequence[str]) -> dict[str, tuple[Any, ...]]:
    """``key=v1,v2`` strings to {key: (v1, v2)}; each value a Python literal or a string.

    Values are separated by the commas outside brackets and quotes, so a value may be a
    tuple; a variant text such as ``multi-step:horizon=3`` is one string value."""
    out: dict[str, tuple[Any, ...]] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise SettingsError("--set", item, "must look like key=v1,v2")
        if key in out:
            raise SettingsError("--set", key, "given twice; list all values in one --set")
        values = []
        for text in _split_values(raw):
            text = text.strip()
            try:
                v = ast.literal_eval(text)
            except (ValueError, SyntaxError):
                v = text
            values.append(v)
        out[key] = tuple(values)
    return out
