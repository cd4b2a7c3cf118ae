"""GroupPlanner (scp_dzone.loop.team): a group's step with the base, models by shape."""

from __future__ import annotations

import numpy as np
import pytest

from scp_dzone.errors import SettingsError
from scp_dzone.loop.team import GroupPlanner
from scp_dzone.problem.step import StepState
from scp_dzone.problem.team import Outside
from scp_dzone.testing.instances import bench_scenario


def _setup(M=3, N=3, seed=6):
    sc = bench_scenario(M=M, N=N, seed=seed)
    z_hat = np.stack([t.start for t in sc.targets])
    state = StepState.from_arrays(sc, sc.robots.start, z_hat, np.repeat(np.eye(2)[None], N, 0))
    return sc, state


def _outside(sc, members):
    x = sc.robots.start
    return [Outside(index=k, position=x[k], planned=x[k]) for k in range(sc.M) if k not in members]


def test_one_model_per_shape_for_every_group_and_step():
    sc, state = _setup(M=4)
    gp = GroupPlanner(sc, prune=False)
    built = []
    original = gp.cls.build

    def counted(self, scenario):
        built.append(scenario.shape)
        return original(self, scenario)

    gp.cls = type("Counted", (gp.cls,), {"build": counted})
    for _ in range(2):
        for members in ([0], [1], [2], [3], [0, 1], [2, 3]):
            step = gp.plan(state, members, _outside(sc, members))
            assert step.u.shape == (len(members), 2)
    assert sorted(built) == sorted({(1, 3, 3, 0), (2, 3, 3, 1)})


def test_pruning_leaves_the_plan_of_a_group_as_it_is():
    """Far zones' rows cannot bind within one step: the plan with them left out is the
    plan with every zone (to the SCP's accuracy)."""
    sc, state = _setup()
    pruned = GroupPlanner(sc).plan(state, [0], _outside(sc, [0]))
    full = GroupPlanner(sc, prune=False).plan(state, [0], _outside(sc, [0]))
    assert pruned.local.shape[2] < full.local.shape[2]  # something was left out
    np.testing.assert_allclose(pruned.u, full.u, atol=1e-5)


def test_a_group_without_sensor_weighs_only_its_effort():
    sc, state = _setup()
    step = GroupPlanner(sc).plan(state, [0], _outside(sc, [0]), sensing=False)
    assert step.local.weights.trace == 0.0
    np.testing.assert_allclose(step.u, 0.0, atol=1e-6)  # nothing to gain from moving


def test_a_failed_engine_falls_back_to_zero_or_escape():
    sc, state = _setup()
    gp = GroupPlanner(sc)
    from scp_dzone.engine.iterate import SCPResult

    def failing(form, model, st, it0, settings):
        ev = form.evaluate(st, it0)
        return SCPResult(
            iterate=it0,
            evaluation=ev,
            status="solver_failed",
            iterations=1,
            solve_ms=0.0,
            records=[],
            solvers_used=[],
            initial=ev,
        )

    gp.cls = type("Failing", (gp.cls,), {"engine": lambda self: failing})
    step = gp.plan(state, [0], _outside(sc, [0]))
    assert step.status in ("zero", "escape") and step.u.shape == (1, 2)


def test_a_bad_base_setting_is_one_error_line_before_any_work():
    sc, _ = _setup()
    with pytest.raises(SettingsError) as err:
        GroupPlanner(sc, effort="cubic")
    assert "\n" not in str(err.value) and "effort" in str(err.value)
