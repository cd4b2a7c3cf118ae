"""The reference pages name every study and every figure the code registers.

The studies page and the gallery are written by hand (they explain); this keeps them
complete: a study or figure added to a registry and not to its page fails here.
"""

from __future__ import annotations

from pathlib import Path

from scp_dzone.paper_figures import FIGURES
from scp_dzone.problem.registry import formulation_names
from scp_dzone.studies import get_study, study_names

DOCS = Path(__file__).resolve().parents[1] / "docs"


def _headings(page: str) -> set[str]:
    text = (DOCS / page).read_text(encoding="utf-8")
    return {line[3:].strip().strip("`") for line in text.splitlines() if line.startswith("## ")}


def test_every_study_has_its_section_with_its_description():
    text = (DOCS / "reference" / "studies.md").read_text(encoding="utf-8")
    missing = [n for n in study_names() if n not in _headings("reference/studies.md")]
    assert not missing, f"studies without a section: {missing}"
    for name in study_names():
        assert get_study(name).description in text, f"{name}: description not quoted"


def test_every_figure_has_its_section_in_the_gallery():
    missing = [n for n in FIGURES if n not in _headings("gallery.md")]
    assert not missing, f"figures without a section: {missing}"


def test_every_built_in_formulation_is_named_in_the_python_reference():
    text = (DOCS / "reference" / "python.md").read_text(encoding="utf-8")
    missing = [n for n in formulation_names() if f"`{n}`" not in text]
    assert not missing, f"formulations missing from the formulation table: {missing}"
