"""The danger rows, their restriction at an iterate and the model block, tested directly;
and the public risk functions against the kernels the restriction uses."""

from __future__ import annotations

import numpy as np
import pytest

import scp_dzone as sd
from scp_dzone import risk
from scp_dzone.engine.blocks import ModelBuilder, TrustRegion
from scp_dzone.maths import kernels
from scp_dzone.problem.restriction import (
    FEASIBILITY_TOL,
    SLACK_CAP,
    DangerRows,
    Rows,
    linearize_rows,
    row_layout,
    row_margins,
    violation,
)
from scp_dzone.testing.instances import bench_scenario, feasible_states, make_scenario

ANISO = {"mean": [0.0, 0.0], "cov": [[0.4, 0.0], [0.0, 0.01]], "radius": 0.5, "eps": 0.1}


def _random_spd(rng, n):
    A = rng.normal(size=(n, 2, 2)) * 0.2
    return A @ np.swapaxes(A, -1, -2) + 0.01 * np.eye(2)


def test_public_margins_equal_the_restriction_rows_on_random_inputs():
    """risk.sensing_margin / comm_margin (validated wrappers) and the restriction's rows are
    the same kernels: equal to rounding at random positions, the comm margin with c*_i being
    the smallest of robot i's pair rows (c* is the max of the capped distances)."""
    sc = bench_scenario(4, 2)
    lay = row_layout(sc)
    rng = np.random.default_rng(0)
    for _ in range(50):
        X = rng.uniform(-3, 3, (sc.M, 2))
        margin = row_margins(lay, X)
        for k, z in enumerate(sc.sensing_zones):
            g = risk.sensing_margin(X, z.mean, z.cov, z.radius, z.eps)
            np.testing.assert_allclose(margin[k * sc.M : (k + 1) * sc.M], g, rtol=0, atol=1e-14)
        c_star = risk.comm_radius(X, sc.robots.comm_range)
        np.testing.assert_allclose(c_star, kernels.comm_radius_unchecked(X, 1.2), rtol=0)
        for z in sc.comm_zones:
            h = risk.comm_margin(X, c_star, z.mean, z.cov, z.delta, z.eps)
            rows = margin[lay.n_sensing :]
            per_robot = [rows[lay.robot[lay.n_sensing :] == i].min() for i in range(sc.M)]
            np.testing.assert_allclose(per_robot, h, rtol=0, atol=1e-13)


def test_gamma_and_direction_kernels_match_the_public_functions():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(20, 2))
    S = _random_spd(rng, 20)
    eps = rng.uniform(0.01, 0.9, 20)
    unit = kernels.unit_or_e1(a)
    np.testing.assert_allclose(np.linalg.norm(unit, axis=1), 1.0, rtol=1e-15)
    np.testing.assert_allclose(
        risk.gamma(a, S, eps), kernels.tangent_gamma(unit, S, risk.risk_quantile(eps)), rtol=1e-15
    )
    np.testing.assert_array_equal(kernels.unit_or_e1(np.zeros((3, 2))), [[1.0, 0.0]] * 3)
    np.testing.assert_allclose(kernels.inv2(S) @ S, np.broadcast_to(np.eye(2), S.shape), atol=1e-12)


def test_rows_contain_the_iterate_and_imply_the_chance_constraint():
    """With a frozen at an iterate X⁰, every point whose restricted row holds has exact
    P ≤ ε (any fixed unit a bounds), and at X⁰ the row's margin is the true margin."""
    sc = make_scenario(robots={"start": [[0.9, 0.4]]}, sensing_zones=[ANISO])
    lay = row_layout(sc)
    rng = np.random.default_rng(2)
    X0 = sc.robots.start
    rows = linearize_rows(lay, X0)
    assert rows.margin == pytest.approx(row_margins(lay, X0))
    checked = 0
    for Y in rng.uniform(-3, 3, (2000, 1, 2)):
        lhs = rows.a[0] @ Y[0] + rows.sel[0] * 0.0
        if lhs <= rows.b[0]:
            P = risk.sensing_probability(Y, ANISO["mean"], ANISO["cov"], ANISO["radius"])
            assert P[0] <= ANISO["eps"] + 1e-12
            checked += 1
    assert checked > 200


def test_kept_direction_certifies_where_the_papers_direction_fails():
    """Anisotropic Σ: a point that the restriction frozen at X⁰ admits can fail the paper's
    direction a(Y) while the kept direction still certifies it; then the kept one is used.
    Where the paper's direction holds, it is used; where both fail, the paper's."""
    sc = make_scenario(robots={"start": [[0.9, 0.4]]}, sensing_zones=[ANISO])
    lay = row_layout(sc)
    rng = np.random.default_rng(3)
    keep = linearize_rows(lay, sc.robots.start).a
    kept = paper = neither = 0
    for Y in sc.robots.start + rng.uniform(-0.6, 0.6, (4000, 1, 2)):
        own, with_keep = linearize_rows(lay, Y), linearize_rows(lay, Y, keep)
        keep_margin = (
            keep[0] @ (lay.mu[0] - Y[0])
            - lay.offset[0]
            - kernels.tangent_gamma(keep[0], lay.Sigma[0], lay.quantile[0])
        )
        if own.margin[0] >= 0:
            np.testing.assert_array_equal(with_keep.a, own.a)
            paper += 1
        elif keep_margin >= -FEASIBILITY_TOL:
            np.testing.assert_array_equal(with_keep.a, keep)
            assert with_keep.margin[0] == pytest.approx(keep_margin, abs=1e-14)
            kept += 1
        else:
            np.testing.assert_array_equal(with_keep.a, own.a)
            neither += 1
    assert kept > 10 and paper > 10 and neither > 10


def test_kept_direction_on_its_boundary_certifies_to_the_tolerance():
    """A convex solve lands on an active kept row only to its accuracy (a margin of −1e-9
    or so); the kept direction then still certifies the point, as the engine counts a row
    within FEASIBILITY_TOL as satisfied, instead of the paper's direction reading it
    violated by far more (a step the model admits would be rejected by its penalty)."""
    sc = make_scenario(robots={"start": [[0.9, 0.4]]}, sensing_zones=[ANISO])
    lay = row_layout(sc)
    keep = linearize_rows(lay, sc.robots.start).a
    rng = np.random.default_rng(3)
    tested = 0
    for Y in sc.robots.start + rng.uniform(-0.6, 0.6, (4000, 1, 2)):
        own = linearize_rows(lay, Y)
        if own.margin[0] >= -1e-3:
            continue
        keep_margin = linearize_rows(lay, Y, keep).margin[0]
        if keep_margin < 0:
            continue
        for landing in (-0.5 * FEASIBILITY_TOL, -1e-9, 0.0):
            Z = Y + (keep_margin - landing) * keep  # the kept row's margin is now `landing`
            if linearize_rows(lay, Z).margin[0] >= 0:
                continue
            with_keep = linearize_rows(lay, Z, keep)
            np.testing.assert_array_equal(with_keep.a, keep)
            assert with_keep.margin[0] == pytest.approx(landing, abs=1e-12)
            assert violation(with_keep.margin)[0] == 0.0
            tested += 1
        Z = Y + (keep_margin + 2 * FEASIBILITY_TOL) * keep  # beyond the tolerance
        assert violation(linearize_rows(lay, Z, keep).margin)[0] > 0
    assert tested > 30


def test_comm_pair_rows_switch_piece_at_the_cap():
    """A pair closer than c_max at the iterate gets the norm piece (s = δ); farther, the
    constant piece (s = 0, b lowered by δ·c_max)."""
    jammer = {"mean": [0.0, 2.0], "cov": [[0.01, 0.0], [0.0, 0.01]], "delta": 0.5, "eps": 0.2}
    sc = make_scenario(
        robots={"start": [[0.0, 0.0], [0.5, 0.0]], "comm_range": 1.2}, comm_zones=[jammer]
    )
    lay = row_layout(sc)
    near = linearize_rows(lay, np.array([[0.0, 0.0], [0.5, 0.0]]))
    far = linearize_rows(lay, np.array([[0.0, 0.0], [2.0, 0.0]]))
    np.testing.assert_array_equal(near.sel, 0.5)
    np.testing.assert_array_equal(far.sel, 0.0)
    gamma = risk.gamma([0.0, 1.0], jammer["cov"], 0.2)
    assert far.b[0] == pytest.approx(2.0 - gamma - 0.5 * 1.2, abs=1e-12)


def test_nominal_layout_drops_gamma_only():
    sc = bench_scenario()
    lay = row_layout(sc)
    nom = lay.nominal()
    X = sc.robots.start
    np.testing.assert_array_equal(nom.quantile, 0.0)
    gamma = kernels.tangent_gamma(linearize_rows(lay, X).a, lay.Sigma, lay.quantile)
    np.testing.assert_allclose(row_margins(nom, X) - row_margins(lay, X), gamma, atol=1e-14)


def _stacked_equals_per_stage(lay, X, keep):
    H, M, n = X.shape[0], X.shape[1], lay.n
    parts = [
        linearize_rows(lay, X[h], None if keep is None else keep[h * n : (h + 1) * n])
        for h in range(H)
    ]
    one = linearize_rows(lay.stages(H, M), X.reshape(H * M, 2), keep)
    for field in ("a", "b", "sel", "margin"):
        stacked = np.concatenate([getattr(p, field) for p in parts])  # stage-major
        np.testing.assert_array_equal(getattr(one, field), stacked)
    return parts


def test_stacked_stage_layout_gives_every_stage_its_own_rows():
    """One linearize_rows call on ``layout.stages(H, M)`` over the stacked positions is, row
    for row, the H per-stage calls stacked stage-major (3 robots, sensing and comm rows)."""
    sc = bench_scenario()
    lay = row_layout(sc)
    X = np.random.default_rng(5).uniform(-3, 3, (4, sc.M, 2))
    _stacked_equals_per_stage(lay, X, None)
    assert lay.stages(1, sc.M) is lay
    # Built once per shape; a copy (the nominal layout) stacks its own rows, not the cache's.
    assert lay.stages(4, sc.M) is lay.stages(4, sc.M)
    nominal = lay.nominal().stages(4, sc.M)
    np.testing.assert_array_equal(nominal.quantile, 0.0)
    assert np.any(lay.stages(4, sc.M).quantile != 0.0)


def test_stacked_stage_layout_keeps_directions_stage_by_stage():
    """With kept directions: one stage where the paper's direction holds, one where only
    the kept one certifies, one where both fail; each takes what its own call takes."""
    sc = make_scenario(robots={"start": [[0.9, 0.4]]}, sensing_zones=[ANISO])
    lay = row_layout(sc)
    keep = linearize_rows(lay, sc.robots.start).a
    found = {}
    for Y in sc.robots.start + np.random.default_rng(3).uniform(-0.6, 0.6, (4000, 1, 2)):
        own, with_keep = linearize_rows(lay, Y), linearize_rows(lay, Y, keep)
        kind = "paper" if own.margin[0] >= 0 else "kept" if with_keep.margin[0] >= 0 else "none"
        found.setdefault(kind, Y)
    X = np.stack([found["paper"], found["kept"], found["none"]])
    parts = _stacked_equals_per_stage(lay, X, np.tile(keep, (3, 1)))
    np.testing.assert_array_equal(parts[1].a, keep)  # the middle stage took the kept one
    assert parts[1].margin[0] >= 0 > parts[2].margin[0]


def test_danger_block_loads_slacks_only_on_violated_rows():
    """Rows violated at the iterate get a slack up to SLACK_CAP; rows within
    FEASIBILITY_TOL are nudged so the iterate is feasible; the slack is a plain variable
    with explicit bounds (what the fast re-solve needs); the problem is DPP."""
    sc = bench_scenario()
    lay = row_layout(sc)
    mb = ModelBuilder(sc.M)
    TrustRegion(mb, u_max=0.3)
    block = DangerRows(mb, mb.du, layout=lay, H=1, M=sc.M)
    model = mb.build()
    assert model.problem.is_dpp() and not block.slack.attributes["nonneg"]
    rows = linearize_rows(lay, feasible_states(sc, 1)[0][0])
    assert np.all(rows.margin >= 0)
    margin = rows.margin.copy()
    margin[0], margin[1] = -0.5, -0.1 * FEASIBILITY_TOL
    model.load(_Lin(rows=Rows(a=rows.a, b=rows.b, sel=rows.sel, margin=margin), n=sc.M))
    assert block.slack_ub.value[0] == SLACK_CAP
    np.testing.assert_array_equal(block.slack_ub.value[1:], 0.0)
    assert block.b.value[1] == pytest.approx(rows.b[1] + 0.1 * FEASIBILITY_TOL)


class _Lin:
    """A stand-in linearisation with the fields the blocks of the test read."""

    def __init__(self, rows, n):
        self.rows, self.iterate, self.positions = rows, np.zeros((n, 2)), np.zeros((n, 2))


def test_every_row_reads_the_eps_of_its_own_robot():
    sc = sd.load_scenario("paper-mixed")
    lay = row_layout(sc)
    for r in range(lay.n):
        zones = sc.comm_zones if lay.is_comm[r] else sc.sensing_zones
        k = (r - lay.n_sensing) // max(1, lay.n - lay.n_sensing) if lay.is_comm[r] else r // sc.M
        eps = np.broadcast_to(np.asarray(zones[k].eps, dtype=float), (sc.M,))[lay.robot[r]]
        assert lay.quantile[r] == pytest.approx(risk.risk_quantile(eps), rel=1e-15)
