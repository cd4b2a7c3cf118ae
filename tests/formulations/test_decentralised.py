"""``decentralised``: each robot solves the base alone (formulations/decentralised.py).

The contract checks run over it with every registered formulation
(test_contract_checks.py); here: its settings, its agreement with the base where the problems
coincide, the promise as the robots' local rows at the start, the exact risk of executed
steps for both schemes on instances built to make the rows bind, and the worker pool.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings

import scp_dzone as sd
from scp_dzone.errors import SettingsError
from scp_dzone.formulations.decentralised import Decentralised, neighbours
from scp_dzone.problem.restriction import row_margins
from scp_dzone.problem.step import StepState
from scp_dzone.problem.team import Outside, local_scenario, local_state
from scp_dzone.studies.decentralised import team_scenario
from scp_dzone.testing.checks import RISK_TOL, risk_instances
from scp_dzone.testing.instances import (
    OK,
    bench_scenario,
    exact_risk_excess,
    feasible_instances,
)

SCHEMES = [("jacobi", 1), ("jacobi", 2), ("gauss-seidel", 1), ("gauss-seidel", 2)]


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("scheme", "sor"),
        ("sweeps", 0),
        ("sweeps", 1.5),
        ("sweeps", True),
        ("base", "decentralised"),
        ("base", "no-such"),
        ("base", "reference-nlp"),  # its model holds the zones as constants
        ("workers", 1),
        ("workers", -2),
    ],
)
def test_a_bad_setting_is_one_error_line_naming_it(key, value):
    with pytest.raises(SettingsError) as err:
        sd.Planner(bench_scenario(), formulation="decentralised", **{key: value})
    assert "\n" not in str(err.value) and key in str(err.value)


def test_one_robot_plans_as_the_base():
    sc = bench_scenario(M=1, N=3, seed=4)
    z = np.stack([t.start for t in sc.targets])
    P = np.repeat(np.eye(2)[None], 3, 0)
    a = sd.Planner(sc, formulation="decentralised").plan(sc.robots.start, z, P)
    b = sd.Planner(sc, formulation="paper-baseline").plan(sc.robots.start, z, P)
    assert a.status == b.status == "optimal"
    np.testing.assert_allclose(a.u, b.u, atol=1e-6)


def test_robots_out_of_comm_range_know_nothing_of_each_other():
    sc = bench_scenario(M=3, N=1, seed=0)
    x = np.array([[0.0, 0.0], [1.0, 0.0], [5.0, 0.0]])
    known = neighbours(sc, x)
    assert known.tolist() == [[False, True, False], [True, False, False], [False, False, False]]


def _local_start_feasible(form, state, i):
    sc = form.scenario
    known = neighbours(sc, state.x)
    out = [
        Outside(index=k, position=state.x[k], planned=state.x[k])
        if known[i, k]
        else Outside(index=k)
        for k in range(sc.M)
        if k != i
    ]
    local = local_scenario(sc, [i], out, x=state.x)
    lstate = local_state(sc, state, [i], out)
    base = form.groups.formulation(local)
    return base.evaluate(lstate, base.initial_iterate(lstate, None)).total_violation == 0


def test_the_promise_is_the_robots_local_rows_at_the_start():
    """Promise-feasible ⇔ every robot's own problem starts feasible (comm rows included)."""
    sc = bench_scenario(M=4, N=2, seed=3)
    form = sd.Planner(sc, formulation="decentralised").formulation
    rows = form.promise().rows
    rng = np.random.default_rng(0)
    z = np.stack([t.start for t in sc.targets])
    agree = {True: 0, False: 0}
    for _ in range(300):
        # robots around the jammer, where the comm rows decide
        x = sc.comm_zones[0].mean + rng.uniform(-1.6, 1.6, (sc.M, 2))
        state = StepState.from_arrays(sc, x, z, np.repeat(np.eye(2)[None], 2, 0))
        margins = row_margins(rows, x)
        for i in range(sc.M):
            promised = bool(np.all(margins[rows.robot == i] >= 0))
            assert promised == _local_start_feasible(form, state, i)
            agree[promised] += 1
    assert min(agree.values()) > 50  # both outcomes occur


@pytest.mark.parametrize(("scheme", "sweeps"), SCHEMES)
def test_executed_steps_keep_the_exact_risk_below_eps_on_binding_instances(scheme, sweeps):
    for inst in risk_instances(Decentralised, quick=True):
        sc = inst.planner.scenario
        planner = sd.Planner(sc, formulation="decentralised", scheme=scheme, sweeps=sweeps)
        x = inst.x
        for _ in range(4):
            step = planner.plan(x, inst.z_hat, inst.P)
            x = step.x_next
            assert exact_risk_excess(sc, x) <= RISK_TOL, (inst.label, step.status)


@settings(max_examples=25, deadline=None)
@given(inst=feasible_instances("decentralised"))
def test_one_step_from_a_promised_start_keeps_the_exact_risk_below_eps(inst):
    sc, z_hat, P = inst
    step = sd.Planner(sc, formulation="decentralised", scheme="gauss-seidel").plan(
        sc.robots.start, z_hat, P
    )
    assert step.status in OK
    assert exact_risk_excess(sc, step.x_next) <= RISK_TOL


def test_a_gauss_seidel_sweep_never_raises_the_team_objective():
    """Each robot's problem is the team's objective with the others' plans fixed (their
    effort is a constant), and it starts from its own last plan, still feasible: every update
    is a descent, so the objective after k + 1 sweeps is at most that after k."""
    for seed in range(3):
        sc = team_scenario(6, seed=seed)
        z = sc.target_positions(0)
        P = np.repeat(np.eye(2)[None], sc.N, 0)
        objective = [
            sd.Planner(sc, formulation="decentralised", scheme="gauss-seidel", sweeps=k)
            .plan(sc.robots.start, z, P)
            .objective
            for k in (1, 2, 3)
        ]
        assert objective[1] <= objective[0] * (1 + 1e-12)
        assert objective[2] <= objective[1] * (1 + 1e-12)


def test_the_worker_pool_plans_as_the_process_itself():
    sc = team_scenario(4, seed=1)
    z = sc.target_positions(0)
    P = np.repeat(np.eye(2)[None], sc.N, 0)
    here = sd.Planner(sc, formulation="decentralised")
    pool = sd.Planner(sc, formulation="decentralised", workers=2)
    try:
        for _ in range(2):
            a = here.plan(sc.robots.start, z, P)
            b = pool.plan(sc.robots.start, z, P)
            np.testing.assert_allclose(a.u, b.u, atol=1e-9)
            assert a.status == b.status
    finally:
        pool.model.close()


def test_a_closed_loop_records_no_risk_violation_on_a_built_in():
    res = sd.simulate("paper-mixed", formulation="decentralised", steps=12)
    assert res.summary()["fallbacks"] == {}
    assert all(z["violated_steps"] == 0 for z in res.summary()["max_risk"].values())


@pytest.mark.parametrize(("scheme", "sweeps"), [("jacobi", 1), ("gauss-seidel", 2)])
def test_min_separation_holds_at_every_executed_step(scheme, sweeps):
    """Robots pulled together by targets between them keep d apart: each keeps to its side
    of the line that splits the pair."""
    rng = np.random.default_rng(5)
    for seed in range(3):
        start = rng.uniform(-1.5, 1.5, (4, 2))
        while np.min(np.linalg.norm(start[:, None] - start[None], axis=-1) + 9 * np.eye(4)) < 0.7:
            start = rng.uniform(-1.5, 1.5, (4, 2))
        targets = [
            {
                "start": rng.uniform(-0.3, 0.3, 2).tolist(),
                "motion": "constant-velocity",
                "velocity": [0.0, 0.0],
            }
            for _ in range(3)
        ]
        sc = sd.parse_scenario(
            {
                "name": f"huddle-{seed}",
                "dt": 0.75,
                "steps": 8,
                "robots": {"start": start.tolist(), "u_max": 0.3, "min_separation": 0.7},
                "targets": targets,
            }
        )
        run = sd.simulate(sc, "decentralised", scheme=scheme, sweeps=sweeps)
        rob = run.robots
        X = np.stack(
            [rob[rob.robot == i].sort_values("step")[["x", "y"]].to_numpy() for i in range(4)], 1
        )
        gap = np.linalg.norm(X[:, :, None] - X[:, None], axis=-1) + 9 * np.eye(4)
        assert gap.min() >= 0.7 - 1e-7
        free = sd.simulate(
            sc.replace(robots=dataclasses.replace(sc.robots, min_separation=None)), "decentralised"
        )
        fr = free.robots
        F = np.stack(
            [fr[fr.robot == i].sort_values("step")[["x", "y"]].to_numpy() for i in range(4)], 1
        )
        assert (np.linalg.norm(F[:, :, None] - F[:, None], axis=-1) + 9 * np.eye(4)).min() < 0.6
