"""A group planning with outside teammates (scp_dzone.problem.team).

The folded prior gives the team's trace exactly; the comm bound c̄ holds whatever an outside
teammate does within its box; the local step's exact jamming risk in the true team stays
at most ε for random outside moves; a model built for one group serves every group of the
same size.
"""

from __future__ import annotations

import numpy as np
import pytest

from scp_dzone import risk
from scp_dzone.engine.settings import SCPSettings
from scp_dzone.errors import SettingsError
from scp_dzone.formulations import PaperBaseline
from scp_dzone.maths.sensing import posterior_trace
from scp_dzone.problem.step import StepState
from scp_dzone.problem.team import (
    Outside,
    comm_bound,
    displacement_bound,
    local_scenario,
    local_state,
    shape_key,
)
from scp_dzone.testing.instances import bench_scenario, random_instance

#: The disk probability's accuracy is 1e-10; a zone counts as exceeded above ε + 1e-9.
RISK_TOL = 1e-9


def _group(rng, M):
    size = int(rng.integers(1, M))
    return np.sort(rng.choice(M, size, replace=False))


def _outside(rng, sc, x, members, staleness_max=2):
    """Outside teammates at positions up to s_k steps old, with random planned positions."""
    r = displacement_bound(sc)
    out, truth = [], {}
    for k in range(sc.M):
        if k in members:
            continue
        s = int(rng.integers(0, staleness_max + 1))
        # the true position now is within s·r of the last known one
        step = rng.normal(size=2)
        now = x[k] + rng.uniform(0, s * r) * step / np.linalg.norm(step)
        truth[k] = now
        planned = x[k] + rng.uniform(-0.2, 0.2, 2)
        out.append(Outside(index=k, position=x[k], planned=planned, staleness=s))
    return out, truth


def _box_move(rng, sc, x):
    u = rng.uniform(-sc.robots.u_max, sc.robots.u_max, x.shape)
    corner = rng.random(x.shape[0]) < 0.5  # the box's corners are the worst case
    u[corner] = sc.robots.u_max * np.sign(u[corner])
    return x @ sc.dynamics.Phi.T + u @ sc.dynamics.Lambda.T


def test_folded_prior_gives_the_team_trace_with_the_outside_robots_at_their_plans():
    rng = np.random.default_rng(3)
    for seed in range(20):
        sc = bench_scenario(M=int(rng.integers(2, 7)), N=int(rng.integers(1, 6)), seed=seed)
        x = sc.robots.start
        z_hat = np.stack([t.start for t in sc.targets])
        P = np.repeat(np.eye(2)[None], sc.N, axis=0) * rng.uniform(0.2, 2.0, (sc.N, 1, 1))
        state = StepState.from_arrays(sc, x, z_hat, P)
        members = _group(rng, sc.M)
        outside, _ = _outside(rng, sc, x, members)
        local = local_state(sc, state, members, outside)
        x_s = x[members] + rng.uniform(-0.2, 0.2, (members.size, 2))
        team = x.copy()
        team[members] = x_s
        for k in outside:
            team[k.index] = k.planned
        full = posterior_trace(team, z_hat, state.P_prior, sc.sensor)
        folded = posterior_trace(x_s, z_hat, local.P_prior, sc.sensor)
        assert folded == pytest.approx(full, rel=1e-12, abs=1e-12)


def test_a_teammate_without_sensor_or_plan_adds_no_information():
    sc = bench_scenario(M=3, N=2, seed=1)
    z_hat = np.stack([t.start for t in sc.targets])
    state = StepState.from_arrays(sc, sc.robots.start, z_hat, np.repeat(np.eye(2)[None], 2, 0))
    outside = [
        Outside(index=1, position=sc.robots.start[1], planned=[0.0, 0.0], sensing=False),
        Outside(index=2, position=sc.robots.start[2]),
    ]
    assert np.array_equal(local_state(sc, state, [0], outside).P_prior, state.P_prior)
    with_sensor = [Outside(index=1, position=sc.robots.start[1], planned=[0.0, 0.0])]
    assert np.all(
        np.trace(local_state(sc, state, [0], with_sensor).P_prior, axis1=1, axis2=2)
        < np.trace(state.P_prior, axis1=1, axis2=2)
    )


def test_the_comm_bound_holds_for_every_move_within_the_boxes():
    rng = np.random.default_rng(5)
    for seed in range(50):
        sc = bench_scenario(M=int(rng.integers(2, 6)), N=1, seed=seed)
        x = sc.robots.start
        members = _group(rng, sc.M)
        outside, truth = _outside(rng, sc, x, members)
        c_bar = comm_bound(sc, x[members], outside)
        now = x.copy()
        for k, p in truth.items():
            now[k] = p
        for _ in range(20):
            x1 = _box_move(rng, sc, now)
            d = np.linalg.norm(x1[members][:, None] - x1[[k.index for k in outside]][None], axis=-1)
            assert np.minimum(d.max(axis=1), sc.robots.comm_range).max() <= c_bar + 1e-12


def test_an_unknown_teammate_gives_c_max():
    sc = bench_scenario(M=3, N=1, seed=0)
    out = [Outside(index=1, position=sc.robots.start[1]), Outside(index=2)]
    assert comm_bound(sc, sc.robots.start[:1], out) == sc.robots.comm_range


def _solve(local, lstate, model=None):
    form = PaperBaseline.from_settings(local)
    model = form.build(local) if model is None else model
    result = form.engine()(form, model, lstate, np.zeros((local.M, 2)), SCPSettings())
    return form, model, result


def _binding_instances(count):
    rng = np.random.default_rng(11)
    out = []
    while len(out) < count:
        inst = random_instance(rng)
        if inst is not None and inst[0].M >= 2 and inst[0].comm_zones:
            out.append(inst)
    return out


def test_a_local_step_keeps_the_true_teams_exact_risk_below_eps_for_any_outside_moves():
    rng = np.random.default_rng(7)
    checked = 0
    for sc, z_hat, P in _binding_instances(30):
        x = sc.robots.start
        state = StepState.from_arrays(sc, x, z_hat, P)
        members = _group(rng, sc.M)
        outside, truth = _outside(rng, sc, x, members)
        local = local_scenario(sc, members, outside, x=x)
        lstate = local_state(sc, state, members, outside)
        form, _, result = _solve(local, lstate)
        if result.status == "solver_failed" or result.initial.total_violation > 0:
            continue  # no promise from an infeasible start
        checked += 1
        x_s = form.next_positions(lstate, form.control(result.iterate))
        now = x.copy()
        for k, p in truth.items():
            now[k] = p
        for _ in range(30):
            x1 = _box_move(rng, sc, now)
            x1[members] = x_s
            for z in sc.comm_zones:
                p = risk.jamming_probability(x1, z.mean, z.cov, z.delta, sc.robots.comm_range)
                assert np.all(p[members] <= z.eps[members] + RISK_TOL)
            for z in sc.sensing_zones:
                p = risk.sensing_probability(x_s, z.mean, z.cov, z.radius)
                assert np.all(p <= z.eps[members] + RISK_TOL)
    assert checked >= 10


def test_groups_of_one_size_share_a_shape_and_a_model():
    sc = bench_scenario(M=4, N=3, seed=2)
    x = sc.robots.start
    z_hat = np.stack([t.start for t in sc.targets])
    state = StepState.from_arrays(sc, x, z_hat, np.repeat(np.eye(2)[None], 3, 0))

    def group(members):
        outside = [
            Outside(index=k, position=x[k], planned=x[k]) for k in range(4) if k not in members
        ]
        return local_scenario(sc, members, outside, x=x), local_state(sc, state, members, outside)

    (a, sa), (b, sb) = group([0]), group([2])
    assert shape_key(a) == shape_key(b)
    assert a.shape == (1, 3, 3, 0)  # 2 sensing zones + the copy of the comm zone, no comm rows
    assert group([1, 3])[0].shape == (2, 3, 3, 1)
    _, model, _ = _solve(a, sa)
    _, _, shared = _solve(b, sb, model)
    _, _, fresh = _solve(b, sb)
    assert np.allclose(shared.iterate, fresh.iterate, atol=1e-6)
    assert shared.evaluation.objective == pytest.approx(fresh.evaluation.objective, rel=1e-7)


def test_eps_is_sliced_to_the_members_and_the_copy_has_the_comm_zones():
    sc = bench_scenario(M=3, N=1, seed=0)
    eps = np.array([0.1, 0.2, 0.3])
    zone = sc.comm_zones[0]
    sc = sc.replace(comm_zones=(type(zone)(**{**vars(zone), "eps": eps}),))
    out = [Outside(index=0, position=sc.robots.start[0])]
    local = local_scenario(sc, [2, 1], out, x=sc.robots.start)
    assert np.array_equal(local.comm_zones[0].eps, [0.3, 0.2])
    copy = local.sensing_zones[-1]
    assert np.array_equal(copy.eps, [0.3, 0.2]) and np.array_equal(copy.mean, zone.mean)
    assert copy.radius == pytest.approx(zone.delta * comm_bound(sc, sc.robots.start[[2, 1]], out))


@pytest.mark.parametrize("members", [[], [0, 0], [5]])
def test_bad_members_are_one_error_line(members):
    sc = bench_scenario(M=3, N=1, seed=0)
    with pytest.raises(SettingsError, match="members"):
        local_scenario(sc, members, [], x=sc.robots.start)


def test_a_far_zone_keeps_every_reachable_point_below_eps():
    """far_zone's bound: wherever it says far, the exact probability at every point within
    reach is at most ε; near the boundary of its test it does say near."""
    from scp_dzone.problem.risk_model import GAUSSIAN
    from scp_dzone.problem.team import far_zone

    rng = np.random.default_rng(13)
    said = {True: 0, False: 0}
    for _ in range(300):
        s = 10 ** rng.uniform(-2.5, -0.5)
        A = rng.normal(size=(2, 2)) * np.sqrt(s)
        cov = A @ A.T + s * np.eye(2)
        mean, radius = rng.uniform(-1, 1, 2), rng.uniform(0.2, 1.0)
        eps = rng.uniform(0.02, 0.45, 2)
        x = mean + rng.uniform(-3, 3, (2, 2))
        reach = rng.uniform(0.0, 0.5)
        far = far_zone(mean, cov, radius, eps, x, reach, GAUSSIAN)
        said[far] += 1
        if not far:
            continue
        angle = rng.uniform(0, 2 * np.pi, (2, 50))
        length = reach * np.sqrt(rng.uniform(0, 1, (2, 50)))
        y = x[:, None] + length[..., None] * np.stack([np.cos(angle), np.sin(angle)], -1)
        p = risk.sensing_probability(y, mean, cov, radius)
        assert np.all(p <= eps[:, None] + RISK_TOL)
    assert min(said.values()) > 30


def test_outside_a_half_plane_zone_is_the_half_plane_within_its_reach():
    from scp_dzone.problem.team import half_plane_zone

    rng = np.random.default_rng(17)
    inside_half = 0
    for _ in range(200):
        n = rng.normal(size=2)
        n /= np.linalg.norm(n)
        point, reach = rng.uniform(-3, 3, 2), rng.uniform(0.05, 3.0)
        z = half_plane_zone(n, point, reach, 1)
        v = rng.normal(size=(100, 2))
        x = (
            point
            + reach * np.sqrt(rng.uniform(0, 1, (100, 1))) * v / np.linalg.norm(v, axis=1)[:, None]
        )
        outside = np.linalg.norm(x - z.mean, axis=1) >= z.radius
        side = (x - point) @ n
        assert np.all(side[outside] >= -1e-9)
        inside_half += int(np.sum(side >= 1e-3))
        # and the zone gives up at most R²/(2L) of the half-plane
        assert np.all(outside[side >= 2 * reach * reach / (2 * 1e7) + 1e-9])
    assert inside_half > 1000
