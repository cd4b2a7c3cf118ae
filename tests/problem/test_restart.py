"""The second SCP start (``second_start``, :mod:`scp_dzone.problem.restart`): taken only where
the first run ends on an active danger row, never worse, and on some instances better."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings

import scp_dzone as sd
from scp_dzone.problem.restart import ACTIVE_TOL, SecondStart, escape_start
from scp_dzone.problem.restriction import row_margins
from scp_dzone.problem.step import StepState
from scp_dzone.testing.checks import RISK_TOL
from scp_dzone.testing.instances import exact_risk_excess, feasible_instances, random_instance


def _plans(sc, z_hat, P):
    plain = sd.Planner(sc).plan(sc.robots.start, z_hat, P)
    twice = sd.Planner(sc, second_start=True).plan(sc.robots.start, z_hat, P)
    return plain, twice


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(feasible_instances())
def test_second_start_is_never_worse_and_only_where_a_row_is_active(inst):
    sc, z_hat, P = inst
    plain, twice = _plans(sc, z_hat, P)
    active = plain.scp.evaluation.rows is not None and bool(
        np.any(plain.scp.evaluation.rows.margin <= ACTIVE_TOL)
    )
    assert twice.objective <= plain.objective
    if not active or plain.violation > 0:  # one run, the same plan
        assert twice.iterations == plain.iterations
        np.testing.assert_array_equal(twice.u, plain.u)
    else:  # both runs are in the record
        assert twice.iterations > plain.iterations
    assert twice.violation == 0 or twice.violation == plain.violation
    assert exact_risk_excess(sc, twice.x_next) <= RISK_TOL


def test_second_start_finds_the_other_side_of_a_zone():
    """An instance of the binding generator where SCP from u = 0 ends on a danger row and the
    escape start reaches an optimum lower by about 0.9 %."""
    sc, z_hat, P = random_instance(np.random.default_rng(251))
    plain, twice = _plans(sc, z_hat, P)
    lay = sd.Planner(sc).formulation.layout
    assert row_margins(lay, plain.x_next).min() <= ACTIVE_TOL
    assert twice.objective < plain.objective * (1 - 5e-3)
    assert twice.status == "optimal" and twice.violation == 0


def test_escape_start_moves_the_robots_of_active_rows_away_from_the_zone():
    sc, z_hat, P = random_instance(np.random.default_rng(251))
    planner = sd.Planner(sc)
    form = planner.formulation
    state = StepState.from_arrays(sc, sc.robots.start, z_hat, P)
    first = form.engine()(form, planner.model, state, np.zeros((sc.M, 2)), planner.settings)
    rows = first.evaluation.rows
    start = escape_start(form, first)
    active = np.flatnonzero(rows.margin <= ACTIVE_TOL)
    assert active.size
    u_max = sc.robots.u_max
    for r in active:
        i = form.layout.robot[r]
        assert np.linalg.norm(start[i]) == pytest.approx(u_max)
        assert start[i] @ rows.a[r] < 0  # away from the zone's mean
    others = np.setdiff1d(np.arange(sc.M), form.layout.robot[active])
    np.testing.assert_array_equal(start[others], first.iterate[others])
    assert SecondStart().active_tol == ACTIVE_TOL


def test_second_start_must_be_a_bool():
    with pytest.raises(sd.SettingsError, match="second_start"):
        sd.Planner("paper-mixed", second_start="yes")
