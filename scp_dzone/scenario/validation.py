"""Schema checking for TOML tables: one reader per table, one clear error per violation.

:class:`Table` pops the keys it reads, so that :meth:`Table.done` can report any key left
over as unknown (with the closest known key as a hint). Every error names the dotted field
(``sensing_zones[0].radius``), the value and the rule; see :class:`~scp_dzone.errors.ScenarioError`.
"""

from __future__ import annotations

import difflib
import math
from pathlib import Path
from typing import Any

import numpy as np

from scp_dzone.errors import MISSING, ScenarioError

__all__ = ["Table", "read_config_file"]

_RULES = {
    "finite": ("must be a finite number", lambda v: True),
    "positive": ("must be > 0", lambda v: v > 0),
    "nonnegative": ("must be >= 0", lambda v: v >= 0),
    "open01": ("must lie in the open interval (0, 1)", lambda v: 0 < v < 1),
}


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


class Table:
    """Reader for one TOML table that validates as it reads.

    Parameters
    ----------
    data : dict
        The table's contents (copied; the original is not modified).
    path : str
        Dotted path of the table, ``""`` for the document root.
    source : str, optional
        File or scenario name, prefixed to error messages.
    """

    def __init__(self, data: Any, path: str, source: str | None = None):
        if not isinstance(data, dict):
            raise ScenarioError(path or "document", data, "must be a table", source)
        self.data = dict(data)
        self.path = path
        self.source = source
        self._known: list[str] = []

    # -- helpers -----------------------------------------------------------------
    def field(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def fail(self, key: str, value: Any, rule: str) -> None:
        raise ScenarioError(self.field(key), value, rule, self.source)

    def _take(self, key: str, required: bool) -> Any:
        self._known.append(key)
        if key not in self.data:
            if required:
                typo = difflib.get_close_matches(key, list(self.data), n=1)
                hint = f" (found unknown key {typo[0]!r}: a typo?)" if typo else ""
                self.fail(key, MISSING, "required" + hint)
            return None
        return self.data.pop(key)

    def done(self) -> None:
        """Raise on the first key that no reader asked for (a typo such as ``raduis``)."""
        for key in self.data:
            hint = difflib.get_close_matches(key, self._known, n=1)
            rule = f"unknown key (did you mean {hint[0]!r}?)" if hint else "unknown key"
            if self._known and not hint:
                rule += f"; allowed: {', '.join(self._known)}"
            self.fail(key, self.data[key], rule)

    # -- scalars -----------------------------------------------------------------
    def number(
        self,
        key: str,
        *,
        default: float | None = None,
        required: bool | None = None,
        rule: str = "finite",
    ) -> float | None:
        """A finite float obeying ``rule`` (one of finite, positive, nonnegative, open01)."""
        required = default is None if required is None else required
        v = self._take(key, required)
        if v is None:
            return default
        if not _is_number(v) or not math.isfinite(v):
            self.fail(key, v, "must be a finite number")
        text, ok = _RULES[rule]
        if not ok(v):
            self.fail(key, v, text)
        return float(v)

    def integer(self, key: str, *, default: int | None = None, minimum: int = 0) -> int:
        v = self._take(key, default is None)
        if v is None:
            return default  # type: ignore[return-value]
        if not isinstance(v, int) or isinstance(v, bool):
            self.fail(key, v, "must be an integer")
        if v < minimum:
            self.fail(key, v, f"must be an integer >= {minimum}")
        return int(v)

    def string(
        self, key: str, *, default: str | None = None, required: bool | None = None
    ) -> str | None:
        required = default is None if required is None else required
        v = self._take(key, required)
        if v is None:
            return default
        if not isinstance(v, str) or not v:
            self.fail(key, v, "must be a non-empty string")
        return v

    def raw(self, key: str, *, required: bool = True) -> Any:
        """The entry as found (None when absent and not required), marked as known."""
        return self._take(key, required)

    def setting(self, key: str) -> Any:
        """A free-form setting: a TOML scalar (number, string, boolean) or an array of them."""
        v = self._take(key, True)

        def plain(x: Any) -> bool:
            if isinstance(x, list):
                return all(plain(y) for y in x)
            return isinstance(x, bool | int | float | str)

        if not plain(v):
            self.fail(key, v, "must be a number, string, boolean or array of them")
        return v

    def choice(self, key: str, options: tuple[str, ...]) -> str:
        v = self._take(key, True)
        if v not in options:
            self.fail(key, v, f"must be one of {', '.join(repr(o) for o in options)}")
        return v

    # -- arrays ------------------------------------------------------------------
    def _array(self, key: str, v: Any) -> np.ndarray:
        try:
            a = np.array(v, dtype=float)
        except (TypeError, ValueError):
            self.fail(key, v, "must be an array of numbers")
        if a.dtype == object or any(
            isinstance(x, bool) for x in np.ravel(np.array(v, dtype=object))
        ):
            self.fail(key, v, "must be an array of numbers")
        if not np.all(np.isfinite(a)):
            self.fail(key, v, "every number must be finite")
        a.setflags(write=False)
        return a

    def vector(self, key: str, n: int, *, required: bool = True) -> np.ndarray | None:
        v = self._take(key, required)
        if v is None:
            return None
        a = self._array(key, v)
        if a.shape != (n,):
            self.fail(key, v, f"must be a list of {n} numbers")
        return a

    def per_robot(self, key: str, M: int, *, rule: str = "finite") -> np.ndarray:
        """A number for every robot, or a list of M numbers (one per robot), each obeying
        ``rule``; returned as a read-only array of shape (M,)."""
        v = self._take(key, True)
        if isinstance(v, list):
            a = self._array(key, v)
            if a.shape != (M,):
                self.fail(key, v, f"must be a number or a list of M = {M} numbers (one per robot)")
        elif _is_number(v) and math.isfinite(v):
            a = np.full(M, float(v))
        else:
            self.fail(key, v, "must be a finite number or a list of them (one per robot)")
        text, ok = _RULES[rule]
        if not all(ok(x) for x in a):
            self.fail(key, v, text)
        a.setflags(write=False)
        return a

    def matrix(
        self, key: str, *, rows: int | None = None, cols: int, required: bool = True
    ) -> np.ndarray | None:
        v = self._take(key, required)
        if v is None:
            return None
        if not isinstance(v, list) or not v or not all(isinstance(r, list) for r in v):
            row = "[x, y]" if cols == 2 else f"[{cols} numbers]"
            self.fail(key, v, f"must be a list of {row} rows")
        a = self._array(key, v) if len({len(r) for r in v}) == 1 else None
        if (
            a is None
            or a.ndim != 2
            or a.shape[1] != cols
            or (rows is not None and a.shape[0] != rows)
        ):
            want = f"({rows}, {cols})" if rows is not None else f"(M, {cols}) with M >= 1"
            self.fail(key, v, f"must have shape {want}")
        return a

    def covariance(self, key: str) -> np.ndarray:
        a = self.matrix(key, rows=2, cols=2)
        if not np.allclose(a, a.T, rtol=0.0, atol=1e-12 * max(1.0, float(np.abs(a).max()))):
            self.fail(key, a.tolist(), "must be symmetric")
        if np.linalg.eigvalsh(a).min() <= 0:
            self.fail(key, a.tolist(), "must be positive definite")
        return a

    # -- nested tables -----------------------------------------------------------
    def table(self, key: str, *, required: bool = True) -> Table:
        v = self._take(key, required)
        return Table({} if v is None else v, self.field(key), self.source)

    def array_of_tables(self, key: str, *, minimum: int) -> list[Table]:
        v = self._take(key, minimum > 0)
        if v is None:
            return []
        if not isinstance(v, list) or not all(isinstance(t, dict) for t in v):
            self.fail(key, v, f"must be an array of tables ([[{key}]])")
        if len(v) < minimum:
            self.fail(key, v, f"needs at least {minimum} entry")
        return [Table(t, f"{self.field(key)}[{i}]", self.source) for i, t in enumerate(v)]


def read_config_file(path: Any, what: str) -> str:
    """The text of the configuration file ``path`` (``what`` names its kind in the error,
    e.g. ``"a config.json"``); a folder or an unreadable file is one ScenarioError line
    naming the file."""
    p = Path(path)
    if p.is_dir():
        raise ScenarioError("file", str(path), f"is a directory, not {what}")
    try:
        return p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError("file", str(path), f"cannot be read ({exc.strerror})") from None
