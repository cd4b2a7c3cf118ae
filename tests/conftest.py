"""Shared fixtures: small scenarios built in code, so tests state their geometry."""

from __future__ import annotations

import copy

import numpy as np
import pytest

import scp_dzone as sd

BASE = {
    "name": "tiny",
    "dt": 0.75,
    "steps": 5,
    "robots": {"start": [[-2.0, 0.0]], "u_max": 0.3},
    "targets": [{"start": [0.0, 0.0], "motion": "constant-velocity", "velocity": [0.0, 0.0]}],
}


def make_scenario(**changes):
    """BASE with top-level entries replaced (dicts merged one level deep)."""
    d = copy.deepcopy(BASE)
    for k, v in changes.items():
        if isinstance(v, dict) and isinstance(d.get(k), dict):
            d[k] = {**d[k], **v}
        else:
            d[k] = v
    return sd.parse_scenario(d)


@pytest.fixture
def tiny():
    return make_scenario()


def identity_covariances(n: int, p: float = 1.0) -> np.ndarray:
    return np.repeat(p * np.eye(2)[None], n, axis=0)
