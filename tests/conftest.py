"""pytest fixtures; the instance generators live in :mod:`tests.instances`."""

from __future__ import annotations

import pytest

from .instances import BASE, identity_covariances, make_scenario

__all__ = ["BASE", "identity_covariances", "make_scenario"]


@pytest.fixture
def tiny():
    return make_scenario()
