"""Sphinx configuration of the scp_dzone documentation site (``make docs``).

Strict by construction: ``make docs`` runs ``sphinx-build -W -n`` (every warning, every
unresolved cross-reference is an error) and myst-nb executes every tutorial, failing the
build on the first cell that raises.
"""

from __future__ import annotations

import os
from pathlib import Path

DOCS = Path(__file__).resolve().parent

project = "scp_dzone"
author = "the scp_dzone developers"
copyright = "the scp_dzone developers, MIT licence"

extensions = [
    "myst_nb",
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "numpydoc",
    "sphinx.ext.mathjax",
    "sphinxarg.ext",
    "sphinx_copybutton",
]

# MyST markdown for every page; text notebooks (``file_format: mystnb``) are executed.
myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence", "deflist"]
myst_heading_anchors = 3
nb_execution_mode = "force"
nb_execution_raise_on_error = True
nb_execution_timeout = 600
nb_execution_show_tb = True
# Each tutorial runs in its own folder (docs/tutorials) and writes under the git-ignored out/.
nb_execution_in_temp = False

exclude_patterns = ["_build", "Thumbs.db", ".DS_Store", "**/.ipynb_checkpoints", "README.md"]
templates_path = ["_templates"]

# The API reference: every module, generated from the docstrings at build time.
autosummary_generate = True
autosummary_imported_members = False
# Recursion finds every module; private helpers stay out (the skip hook below).
autosummary_ignore_module_all = True
# A name re-exported by a package is documented once, where it is defined.
autodoc_default_options = {
    "members": True,
    "undoc-members": True,
    "show-inheritance": True,
    "ignore-module-all": True,
}
autodoc_typehints = "description"
autodoc_member_order = "bysource"
# numpydoc renders parameter types as written ("ndarray, shape (M, 2)"), not as links.
numpydoc_show_class_members = False
numpydoc_xref_param_type = False

# Every cross-reference into the project must resolve (nitpicky, -n). References to the
# libraries the project builds on cannot be checked without their inventories, which a
# build with no network cannot fetch: they are the only ones let through.
nitpicky = True
nitpick_ignore_regex = [
    # Private bases shown by show-inheritance are not part of the documented API.
    (r"py:class", r".*\._[A-Za-z]\w*"),
    (
        r"py:.*",
        r"(numpy|np|scipy|pandas|pd|cvxpy|cp|matplotlib|casadi|dask|distributed|"
        r"pyarrow|argparse|pathlib|collections|typing|dataclasses|types|tomllib|concurrent|"
        r"importlib|datetime|enum|abc|os|io|logging|threading|multiprocessing|tqdm|"
        r"hypothesis|clarabel|osqp|filelock)(\..*)?",
    ),
    (
        r"py:.*",
        r"(ndarray|DataFrame|Series|Figure|Axes|Path|Any|Callable|Iterable|Iterator|"
        r"Mapping|Sequence|Hashable|Namespace|ArgumentParser|Parameter|Variable|Problem|"
        r"Expression|Constraint|SearchStrategy|Client|Future|MappingProxyType|PathLike|"
        r"TextIO|Generator|Self|Literal|ClassVar|Protocol|float|int|str|bool|dict|list|"
        r"tuple|set|frozenset|None|object|type|bytes|callable|optional|array_like|"
        r"array-like|default)",
    ),
]

html_theme = "furo"
html_title = "scp_dzone"
html_static_path: list[str] = []
suppress_warnings: list[str] = []

os.environ.setdefault("MPLBACKEND", "Agg")


def _skip_type_aliases(app, what, name, obj, skip, options):
    """Private names stay out of the reference; type aliases such as ``Cell = dict[str, Any]``
    are named in their module's docstring (autodoc cannot format a signature for them)."""
    import types

    if isinstance(obj, types.GenericAlias) or name.startswith("_"):
        return True
    return skip


def setup(app):
    app.connect("autodoc-skip-member", _skip_type_aliases)
