"""`solvers` and `scaling`: the grid rules, the states, the fit, and a quick solver run."""

from __future__ import annotations

import numpy as np
import pytest

from scp_dzone import load_scenario, risk
from scp_dzone.studies.performance import (
    SCALING,
    SOLVERS,
    feasible_states,
    growth_exponent,
    scaling_scenario,
)
from scp_dzone.studies.runner import Backend, run_study


def test_growth_exponent_recovers_a_power_law():
    size = np.array([4.0, 12, 48, 100, 720])
    assert growth_exponent(size, 3.0 * size**1.7) == pytest.approx(1.7, abs=1e-12)
    assert np.isnan(growth_exponent([4, 4], [1.0, 2.0]))


def test_osqp_cells_are_only_the_squared_effort_qp():
    _, cells = SOLVERS.grid(quick=True)
    osqp = [c for c in cells if c["solver"] == "OSQP"]
    assert osqp and all(c["effort"] == "squared" for c in osqp)
    assert all(not load_scenario(c["scenario"]).comm_zones for c in osqp)
    mixed = {(c["solver"], c["effort"]) for c in cells if c["scenario"] == "paper-mixed"}
    assert mixed == {(s, e) for s in ("CLARABEL", "SCS") for e in ("norm", "squared")}


def test_feasible_states_satisfy_every_chance_constraint():
    sc = load_scenario("paper-mixed")
    for x, z_hat, P in feasible_states(sc, 5, seed=3):
        assert x.shape == (sc.M, 2) and z_hat.shape == (sc.N, 2) and P.shape == (sc.N, 2, 2)
        for zn in sc.sensing_zones:
            assert np.all(risk.sensing_probability(x, zn.mean, zn.cov, zn.radius) <= zn.eps)
        for zn in sc.comm_zones:
            p = risk.jamming_probability(x, zn.mean, zn.cov, zn.delta, sc.robots.comm_range)
            assert np.all(p <= zn.eps)


@pytest.mark.parametrize(("zones", "shape"), [(1, (1, 0)), (3, (2, 1)), (6, (4, 2))])
def test_scaling_scenario_has_the_requested_shape(zones, shape):
    sc = scaling_scenario(12, 8, zones, steps=4)
    assert sc.shape == (12, 8, *shape) and sc.steps == 4
    _, cells = SCALING.grid(quick=True)
    assert len(cells) == 16 and {c["H"] for c in cells} == {1, 3}


def test_clarabel_and_osqp_agree_on_the_qp_variant(tmp_path):
    over = {
        "scenario": ("paper-sensing-1",),
        "solver": ("CLARABEL", "OSQP"),
        "effort": ("squared",),
        "states": (2,),
    }
    run = run_study(SOLVERS, quick=True, overrides=over, out=tmp_path, backend=Backend(jobs=1))
    assert run.ok
    obj = run.results.pivot_table(index="state", columns="solver", values="objective")
    # The same convex subproblems: OSQP solves them to cvxpy's eps_abs = eps_rel = 1e-5 and
    # the SCP stops at a predicted decrease of 1e-7 relative, so 1e-4 relative bounds both.
    np.testing.assert_allclose(obj["OSQP"], obj["CLARABEL"], rtol=1e-4)
    assert (run.results["status"] == "optimal").all()
