"""Summary tables of a study rendered with pandas' writers: Markdown, LaTeX and CSV.

``table.md`` and ``table.tex`` hold every table under its title; ``table.csv`` holds the
main (first) table and ``table-TITLE.csv`` each further one, TITLE in lower-case words
joined by ``-``. When cells failed, a table titled :data:`FAILED_TITLE` lists them (their
parameters and error) and ``table.md`` starts with a line saying how many failed.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from pathlib import Path

import pandas as pd

from scp_dzone.errors import SettingsError

__all__ = ["FAILED_TITLE", "FORMATS", "csv_name", "render", "write_tables"]

#: Title of the table that lists the cells that failed.
FAILED_TITLE = "failed cells"
FORMATS = ("md", "tex", "csv")
_FLOAT = "{:.4g}"


def csv_name(title: str, main: bool) -> str:
    """File name of a table's CSV: ``table.csv`` for the main one."""
    if main:
        return "table.csv"
    slug = re.sub(r"[^a-z0-9]+", "-", title.lower()).strip("-")
    return f"table-{slug}.csv"


def _md(title: str, df: pd.DataFrame) -> str:
    return f"## {title}\n\n{df.to_markdown(index=False, floatfmt='.4g')}\n"


def _tex(title: str, df: pd.DataFrame) -> str:
    body = df.to_latex(index=False, float_format=_FLOAT.format, na_rep="--", escape=True)
    return f"% {title}\n{body}"


def render(tables: Mapping[str, pd.DataFrame], fmt: str) -> str:
    """All tables as one text in ``fmt`` (``"md"``, ``"tex"``; ``"csv"``: the main table).

    Raises
    ------
    SettingsError
        For an unknown format.
    """
    if fmt not in FORMATS:
        raise SettingsError("--format", fmt, f"must be one of {', '.join(FORMATS)}")
    items = list(tables.items())
    if fmt == "csv":
        return items[0][1].to_csv(index=False) if items else ""
    parts = []
    failed = tables.get(FAILED_TITLE)
    if fmt == "md" and failed is not None:
        parts.append(f"**{len(failed)} cell(s) failed: see the table '{FAILED_TITLE}'.**\n")
    for title, df in items:
        parts.append(_md(title, df) if fmt == "md" else _tex(title, df))
    return "\n".join(parts)


def write_tables(out: str | Path, tables: Mapping[str, pd.DataFrame]) -> list[Path]:
    """Write ``table.md``, ``table.tex``, ``table.csv`` and ``table-TITLE.csv`` into ``out``.

    Returns
    -------
    list of Path
        The files written.
    """
    out = Path(out)
    written = []
    for fmt in ("md", "tex"):
        path = out / f"table.{fmt}"
        path.write_text(render(tables, fmt), encoding="utf-8")
        written.append(path)
    for i, (title, df) in enumerate(tables.items()):
        path = out / csv_name(title, main=i == 0)
        df.to_csv(path, index=False)
        written.append(path)
    return written
