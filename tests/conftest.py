"""pytest fixtures; the instance generators live in :mod:`scp_dzone.testing.instances`."""

from __future__ import annotations

import os
import sys

import pytest
from hypothesis import settings

from scp_dzone.testing.instances import BASE, identity_covariances, make_scenario
from tests.plugin_support import PLUGIN_SOURCE

# Continuous integration runs the Hypothesis properties on a fixed sequence of examples, so a
# submission is judged by the same examples on every run; a developer's run explores new
# ones each time (and keeps any failure it finds in .hypothesis/ to replay).
settings.register_profile("ci", derandomize=True, database=None, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")

__all__ = ["BASE", "identity_covariances", "make_scenario"]


@pytest.fixture
def tiny():
    return make_scenario()


@pytest.fixture
def plugin_file(tmp_path, monkeypatch):
    """A plugin file written outside the repository (``tmp_path/plugin/my_risk.py``); the
    registry and the record of loaded plugins are restored afterwards, so that no other
    test sees its formulation."""
    from scp_dzone import formulations
    from scp_dzone.problem import registry

    folder = tmp_path / "plugin"
    folder.mkdir()
    path = folder / "my_risk.py"
    path.write_text(PLUGIN_SOURCE)
    monkeypatch.setattr(registry, "_LOADED", {})
    monkeypatch.delenv(registry.ENV_VAR, raising=False)
    saved = dict(formulations.REGISTRY)
    yield path
    formulations.REGISTRY.clear()
    formulations.REGISTRY.update(saved)
    for name in [m for m in sys.modules if m.startswith("scp_dzone_plugin_") or m == "my_risk"]:
        del sys.modules[name]
