"""The architecture as the tree shows it: subpackages import only those below, no circle.

Read from the source with :mod:`ast` (every ``import`` and ``from … import``, at module
level or inside a function), so a new module that breaks the direction fails here, not in
a reader's head. The order is the one ``docs/design.md`` ("Layers") states.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import scp_dzone

CORE = Path(scp_dzone.__file__).parent

#: Bottom to top: each subpackage (or top-level module) may import only those before it.
ORDER = [
    "errors",
    "maths",
    "scenario",
    "engine",
    "problem",
    "reporting",
    "loop",
    "cli",
    "testing",
]
#: The layers to the right of the core, installed under its namespace.
LAYERS = ("formulations", "studies", "paper_figures")


def _module_name(path: Path) -> str:
    parts = path.relative_to(CORE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> set[str]:
    """Every ``scp_dzone…`` module that ``path`` imports (relative imports resolved)."""
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            out.add(base)
            out.update(f"{base}.{a.name}" for a in node.names)  # `from pkg import module`
    known = MODULES.keys() | {"scp_dzone"}
    return {m for m in out if m in known or m.startswith(tuple(f"scp_dzone.{x}" for x in LAYERS))}


MODULES = {_module_name(p): p for p in CORE.rglob("*.py") if "__pycache__" not in p.parts}


def _unit(module: str) -> str:
    """The subpackage (or top-level module) a module belongs to; '' for the package root."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


@pytest.mark.parametrize("module", sorted(m for m in MODULES if _unit(m) in ORDER))
def test_a_module_imports_only_the_subpackages_below_its_own(module):
    rank = ORDER.index(_unit(module))
    for imported in _imports(MODULES[module]):
        unit = _unit(imported)
        assert unit not in LAYERS, f"{module} imports the layer {imported}"
        if module.startswith("scp_dzone.testing"):
            continue  # the top: may use the public package and everything in it
        assert unit != "", f"{module} imports the package root (import circle through it)"
        assert ORDER.index(unit) <= rank, f"{module} imports {imported}, above it"


def test_every_subpackage_has_a_place_in_the_order():
    assert {_unit(m) for m in MODULES} - {""} == set(ORDER)


def test_no_import_circle_between_modules():
    graph = {m: {i for i in _imports(p) if i in MODULES and i != m} for m, p in MODULES.items()}
    # A package's __init__ re-exporting its own modules is not a circle of concepts.
    for m in graph:
        graph[m] = {
            i for i in graph[m] if not (MODULES[i].name == "__init__.py" and m.startswith(i))
        }
    state: dict[str, int] = {}

    def visit(m: str, stack: list[str]) -> None:
        state[m] = 1
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                cycle = [*stack[stack.index(n) :], n] if n in stack else [m, n]
                pytest.fail("import circle: " + " -> ".join(cycle))
            if n not in state:
                visit(n, [*stack, n])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
