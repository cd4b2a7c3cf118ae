"""The scenario schema page documents the schema the readers enforce.

``docs/reference/scenario.md`` shows the schema as one annotated TOML example. Parsed, it
must be a valid scenario; and every key a reader of :class:`~scp_dzone.scenario.validation.Table`
asks for while parsing it (recorded through ``Table._take``, the one place a key is read)
must appear in it, so a key added to a reader and not to the page fails here.
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import scp_dzone as sd
from scp_dzone.scenario.validation import Table

PAGE = Path(__file__).resolve().parents[2] / "docs" / "reference" / "scenario.md"


def _example() -> str:
    blocks = re.findall(r"```toml\n(.*?)```", PAGE.read_text(encoding="utf-8"), re.S)
    assert blocks, "the schema page has no TOML example"
    return blocks[0]


def test_the_schema_example_is_a_valid_scenario():
    sc = sd.parse_scenario(tomllib.loads(_example()), name="schema-example")
    assert sc.M >= 1 and sc.N >= 1


def test_every_key_the_readers_ask_for_is_on_the_schema_page(monkeypatch):
    asked: set[tuple[str, str]] = set()
    take = Table._take

    def recording(self, key, required):
        asked.add((re.sub(r"\[\d+\]", "[]", self.path), key))
        return take(self, key, required)

    monkeypatch.setattr(Table, "_take", recording)
    text = _example()
    sd.parse_scenario(tomllib.loads(text), name="schema-example")
    assert len(asked) > 20  # the recorder saw the readers at work
    documented = set(re.findall(r"^\s*#?\s*([A-Za-z_0-9]+)\s*=", text, re.M))
    documented |= set(re.findall(r"^\s*#?\s*\[\[?([a-z_]+)\]\]?", text, re.M))  # tables
    missing = sorted(f"{p}.{k}" if p else k for p, k in asked if k not in documented)
    assert not missing, f"keys read but not on the schema page: {missing}"
