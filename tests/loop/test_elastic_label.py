"""The ``"elastic"`` status means what it says: the start violated a row beyond
``FEASIBILITY_TOL`` (the engine's test for the model with slacks), under the paper's
direction and under the direction the previous plan ended with."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import scp_dzone as sd
from scp_dzone.maths.risk import risk_quantile
from scp_dzone.problem.restriction import FEASIBILITY_TOL
from scp_dzone.testing.checks import RISK_TOL
from scp_dzone.testing.instances import (
    bench_scenario,
    exact_risk_excess,
    feasible_states,
    identity_covariances,
    make_scenario,
)

ZONE = {"mean": [0.0, 0.0], "cov": [[0.05, 0.0], [0.0, 0.05]], "radius": 1.0, "eps": 0.2}


def _start_at_margin(margin: float) -> sd.PlanStep:
    """One robot on the ray (1, 0) out of an isotropic zone, its row's margin ``margin``
    (‖μ − x‖ − r − Φ⁻¹(1−ε)σ with a = a(x)), planned from scratch."""
    clearance = ZONE["radius"] + risk_quantile(ZONE["eps"]) * np.sqrt(ZONE["cov"][0][0])
    x = np.array([[clearance + margin, 0.0]])
    sc = make_scenario(
        robots={"start": x.tolist()},
        sensing_zones=[ZONE],
        targets=[{"start": [0.0, 0.0], "motion": "constant-velocity", "velocity": [0.0, 0.0]}],
    )
    return sd.Planner(sc).plan(x, sc.target_positions(0), identity_covariances(1))


@pytest.mark.parametrize("fraction", [0.5, 0.9])
def test_row_violated_within_the_tolerance_is_not_elastic(fraction):
    step = _start_at_margin(-fraction * FEASIBILITY_TOL)
    assert step.scp.initial.total_violation == 0
    assert step.status == "optimal"
    assert not step.history.elastic.iloc[0]  # the engine solved the strict twin


@pytest.mark.parametrize("factor", [2.0, 1e3])
def test_row_violated_beyond_the_tolerance_is_elastic(factor):
    step = _start_at_margin(-factor * FEASIBILITY_TOL)
    assert step.scp.initial.total_violation > 0
    assert step.status == "elastic"
    assert step.history.elastic.iloc[0]  # the engine solved the model with slacks


def test_start_certified_by_the_previous_direction_is_not_elastic():
    """In a noiseless closed loop every start is the previous plan's x_next, which that plan
    certified (its rows, kept directions included, hold to FEASIBILITY_TOL): never elastic,
    though the paper's direction a(x) reads a row violated on most of these starts (anisotropic
    Σ), and every such start is chance-safe."""
    sc = bench_scenario(3, 3, seed=1)
    x = feasible_states(sc, 1, seed=2)[0][0]
    sc = dataclasses.replace(sc, robots=dataclasses.replace(sc.robots, start=x), steps=15)
    planner = sd.Planner(sc)
    plan, paper_violated = planner.plan, []

    def recording(x, *args, **kwargs):
        step = plan(x, *args, **kwargs)
        if step.scp.initial.total_violation > 0:
            paper_violated.append(np.array(x))
        return step

    planner.plan = recording
    result = sd.simulate(sc, planner=planner)
    assert len(paper_violated) >= 5  # the case this test is about occurs
    assert "elastic" not in set(result.steps["status"])
    for x in paper_violated:
        assert exact_risk_excess(sc, x) <= RISK_TOL
