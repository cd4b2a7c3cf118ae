"""A zone's ε per robot: every reader uses robot i's own ε_i.

The rows of eq. type_I_determin / type_II_determin are per robot, so robot i's row takes
Φ⁻¹(1 − ε_i); the risk frame records each robot's own bound; a robot with a small ε keeps
further from the zone than one with a large ε, and each stays within its own ε.
"""

from __future__ import annotations

import numpy as np
import pytest

import scp_dzone as sd
from scp_dzone import risk
from scp_dzone.cli import main
from scp_dzone.loop.planner import escape_control
from scp_dzone.loop.simulate import RISK_TOL
from scp_dzone.problem.restriction import row_layout
from tests.conftest import identity_covariances, make_scenario

EPS = [0.05, 0.4]
ZONE = {"mean": [0.0, 0.0], "cov": [[0.1, 0.0], [0.0, 0.1]], "radius": 1.0, "eps": EPS}
JAMMER = {"mean": [0.0, 0.0], "cov": [[0.1, 0.0], [0.0, 0.1]], "delta": 0.6, "eps": EPS}

#: Either zone kind around a still target at its mean, σ = √0.1: robot i's boundary is at
#: distance offset + Φ⁻¹(1 − ε_i)·√0.1 from the mean, offset r = 1 (sensing) or
#: δ·c_max = 0.72 (comm; the robots stay further than c_max apart).
KINDS = {"sensing": ({"sensing_zones": [ZONE]}, 1.0), "comm": ({"comm_zones": [JAMMER]}, 0.72)}


def _two_robots(zones: dict, start=((-3.0, 0.0), (3.0, 0.0))) -> sd.Scenario:
    """Robots on both sides of the zones around the target: only ε tells them apart."""
    return make_scenario(
        robots={"start": [list(x) for x in start], "u_max": 0.3, "comm_range": 1.2},
        targets=[{"motion": "constant-velocity", "start": [0.0, 0.0], "velocity": [0, 0]}],
        **zones,
    )


def _boundary(kind: str) -> np.ndarray:
    return KINDS[kind][1] + risk.risk_quantile(np.array(EPS)) * np.sqrt(0.1)


def test_row_layout_uses_each_robots_own_eps():
    sc = _two_robots({"sensing_zones": [ZONE], "comm_zones": [JAMMER]})
    lay = row_layout(sc)
    expected = risk.risk_quantile(np.array(EPS))
    np.testing.assert_array_equal(lay.quantile, expected[lay.robot])
    assert lay.robot[~lay.is_comm].tolist() == [0, 1] and lay.robot[lay.is_comm].tolist() == [0, 1]


def test_escape_control_uses_each_robots_own_eps():
    """At distance 1.3 from the zone mean robot 0 (ε = 0.05 needs 1 + 1.645·√0.1 ≈ 1.52)
    violates its bound, robot 1 (ε = 0.4 needs ≈ 1.08) does not."""
    sc = _two_robots(KINDS["sensing"][0])
    u, inside = escape_control(sc, np.array([[-1.3, 0.0], [1.3, 0.0]]))
    assert inside.tolist() == [True, False]
    np.testing.assert_allclose(u, [[-0.3, 0.0], [0.0, 0.0]])


def _exact(sc: sd.Scenario, x: np.ndarray) -> np.ndarray:
    if sc.sensing_zones:
        z = sc.sensing_zones[0]
        return risk.sensing_probability(x, z.mean, z.cov, z.radius)
    c = sc.comm_zones[0]
    return risk.jamming_probability(x, c.mean, c.cov, c.delta, sc.robots.comm_range)


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_small_eps_robot_keeps_further_away_and_each_stays_within_its_own_eps(kind):
    sc = _two_robots(KINDS[kind][0])
    run = sd.simulate(sc, "paper-baseline", steps=14, seed=0)
    r = run.risk
    np.testing.assert_array_equal(r["eps"].to_numpy(), np.array(EPS)[r["robot"].to_numpy()])
    assert np.all(r["probability"] <= r["eps"] + RISK_TOL)
    last = run.robots[run.robots.step == run.robots.step.max()].sort_values("robot")
    dist = np.hypot(last.x.to_numpy(), last.y.to_numpy())
    # Each robot ends near its own boundary (the target pulls it in), where its exact risk is
    # below ε_i; robot 1 takes a risk robot 0 is not allowed.
    bound = _boundary(kind)
    assert dist[0] > dist[1] + 0.3
    np.testing.assert_array_less(bound - 1e-6, dist)
    np.testing.assert_array_less(dist, bound + 0.05)
    p_end = r[r.step == r.step.max()].sort_values("robot")["probability"].to_numpy()
    assert p_end[1] > EPS[0]


@pytest.mark.parametrize("kind", sorted(KINDS))
@pytest.mark.parametrize("name", sd.formulation_names())
def test_every_formulation_keeps_each_robot_within_its_own_eps(name, kind):
    """One plan from just outside both robots' boundaries (the constraints bind): the exact
    risk of each robot is at most its own ε."""
    if name == "reference-nlp":
        pytest.importorskip("casadi")
    bound = _boundary(kind)
    sc = _two_robots(KINDS[kind][0], start=((-bound[0] - 0.2, 0.1), (bound[1] + 0.2, -0.1)))
    x = sc.robots.start
    step = sd.Planner(sc, name).plan(x, sc.target_positions(0), identity_covariances(sc.N))
    assert np.all(_exact(sc, step.x_next) <= np.array(EPS) + RISK_TOL)
    # the plan uses the room it has: robot 1 moves inside robot 0's boundary
    assert np.hypot(*step.x_next[1]) < bound[0]


def test_show_prints_each_robots_eps(tmp_path, capsys):
    path = tmp_path / "two.toml"
    path.write_text(_two_robots({"sensing_zones": [ZONE], "comm_zones": [JAMMER]}).to_toml())
    assert main(["show", str(path)]) == 0
    out = capsys.readouterr().out
    assert "eps = [\n    0.05,\n    0.4,\n]" in out  # the TOML keeps the list
    risk_lines = [ln for ln in out.splitlines() if ln.startswith("#  ")]
    assert len(risk_lines) == 2 and all("eps = [0.05 0.4 ]" in ln for ln in risk_lines)
