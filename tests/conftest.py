"""pytest fixtures; the instance generators live in :mod:`scp_dzone.testing.instances`."""

from __future__ import annotations

import os

import pytest
from hypothesis import settings

from scp_dzone.testing.instances import BASE, identity_covariances, make_scenario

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
