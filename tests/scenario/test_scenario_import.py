"""The authors' config.json, imported faithfully: values land where their MATLAB code puts
them, what their code would refuse is refused, and every change is reported.

Their formulas are restated here from ``mpc/chance/mpc_nonlinIneq_chance.m`` and
``module/CTarget.m`` (3-D, with their 3 × 3 diagonal zone blocks) and compared with the
toolkit's on the imported scenario.
"""

from __future__ import annotations

import copy
import json
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy.special import erfinv

import scp_dzone as sd
from scp_dzone import risk
from scp_dzone.cli import main
from scp_dzone.scenario.authors import AUTHORS_KEYS, convert_authors_config, import_authors_config

FIXTURE = Path(__file__).parents[1] / "fixtures" / "authors_config.json"
CFG = json.loads(FIXTURE.read_text(encoding="utf-8"))


def _cols(key: str) -> np.ndarray:
    """Their entities: the columns of a 3 × n array (``reshape(v, [3, n])`` in MATLAB)."""
    a = np.array(CFG[key], dtype=float)
    return a.reshape(3, -1) if a.ndim == 2 else a.reshape(-1, 3).T


def _convert(**changes):
    cfg = copy.deepcopy(CFG)
    for k, v in changes.items():
        if v is None:
            del cfg[k]
        else:
            cfg[k] = v
    return convert_authors_config(cfg, source="config.json")


@pytest.fixture(scope="module")
def imported():
    return import_authors_config(FIXTURE)


def test_fixture_holds_every_key_of_their_config(imported):
    assert set(CFG) == set(AUTHORS_KEYS)
    assert imported.scenario.shape == (CFG["nRobot"], CFG["nTarget"], CFG["nTypeI"], CFG["nTypeII"])


def test_values_land_where_their_code_puts_them(imported):
    sc = imported.scenario
    quad, tpos, tvel = _cols("quadStartPos"), _cols("targetStartPos"), _cols("targetStartVel")
    np.testing.assert_array_equal(sc.robots.start, quad[:2].T)
    assert (sc.robots.comm_range, sc.robots.u_max, sc.dt, sc.steps) == (
        CFG["max_dist"],
        0.3,
        0.75,
        60,
    )
    assert (sc.weights.trace, sc.weights.effort) == tuple(CFG["weights"])
    assert (sc.estimator.process_noise, sc.estimator.initial_cov) == (0.05, 1.0)
    for j in (0, 1):  # constant velocity: pos += vel·dt per step (CTarget.propagatePathConstantV)
        tg = sc.targets[j]
        np.testing.assert_array_equal(tg.start, tpos[:2, j])
        np.testing.assert_array_equal(tg.velocity, tvel[:2, j])
    for tg in sc.targets:  # Controller_new: target_est_ = zeros
        np.testing.assert_array_equal(tg.z0_hat, [0.0, 0.0])
    mu1, cov1 = _cols("typeI_mu"), np.array(CFG["typeI_cov"])
    for k, z in enumerate(sc.sensing_zones):
        np.testing.assert_array_equal(z.mean, mu1[:2, k])
        np.testing.assert_array_equal(z.cov, np.diag(cov1[3 * k : 3 * k + 2]))
        assert z.radius == CFG["typeI_d"][k]
        np.testing.assert_array_equal(z.eps, CFG["eps1"])  # eps1(iRobot)
    c = sc.comm_zones[0]
    np.testing.assert_array_equal(c.mean, _cols("typeII_mu")[:2, 0])
    np.testing.assert_array_equal(c.cov, np.diag(CFG["typeII_cov"][:2]))
    assert c.delta == CFG["delta"][0] and c.eps.tolist() == [CFG["eps2"]] * CFG["nRobot"]
    assert sc.planner.settings["effort"] == "squared"


def test_circle_target_follows_their_circle_motion(imported):
    """CTarget.circleMotion at their step s: θ = mod(v·s/0.3 + π(id − 1), 2π) with
    v = targetStartVel(1, 1), position 0.3 (cos θ, sin θ) + (0.2, 1.1)."""
    sc = imported.scenario
    v = _cols("targetStartVel")[0, 0]
    for s in range(1, 30):
        theta = np.mod(v * s / 0.3 + np.pi * 2, 2 * np.pi)
        theirs = 0.3 * np.array([np.cos(theta), np.sin(theta)]) + [0.2, 1.1]
        np.testing.assert_allclose(sc.targets[2].position(s * sc.dt), theirs, atol=1e-12)


def _their_rows(sc: sd.Scenario, x2: np.ndarray):
    """Their sensing and comm rows at planar robot positions x2, everything at z = 1.2."""
    x = np.column_stack([x2, np.full(len(x2), 1.2)])
    mu1, mu2 = _cols("typeI_mu").T, _cols("typeII_mu").T
    S1 = [np.diag(CFG["typeI_cov"][3 * k : 3 * k + 3]) for k in range(CFG["nTypeI"])]
    S2 = [np.diag(CFG["typeII_cov"][3 * k : 3 * k + 3]) for k in range(CFG["nTypeII"])]
    one, two = np.zeros((len(mu1), len(x))), np.zeros((len(mu2), len(x)))
    for i in range(len(x)):
        for k in range(len(mu1)):
            ai = mu1[k] - x[i]
            an = ai / np.linalg.norm(ai)
            erf = erfinv(1 - 2 * CFG["eps1"][i])
            one[k, i] = an @ ai - erf * np.sqrt(2 * an @ S1[k] @ an) - CFG["typeI_d"][k]
        dist = max(
            [1e-6]
            + [min(np.linalg.norm(x[i] - x[j]), CFG["max_dist"]) for j in range(len(x)) if j != i]
        )
        for k in range(len(mu2)):
            ai = mu2[k] - x[i]
            an = ai / np.linalg.norm(ai)
            erf = erfinv(2 * CFG["eps2"] - 1)
            two[k, i] = an @ ai - erf * np.sqrt(2 * an @ S2[k] @ an) - CFG["delta"][k] * dist
    return one, two


def test_danger_margins_equal_their_constraint_rows(imported):
    """Their rows at the start and at random positions equal the toolkit's margins g and h
    (eqs. type_I_determin, type_II_determin): all z are equal, and at their eps2 = 0.5 the
    sign of the erfinv term does not matter."""
    sc = imported.scenario
    rng = np.random.default_rng(7)
    for x in [sc.robots.start, *rng.uniform(-2.5, 2.5, size=(20, sc.M, 2))]:
        one, two = _their_rows(sc, x)
        for k, z in enumerate(sc.sensing_zones):
            g = risk.sensing_margin(x, z.mean, z.cov, z.radius, z.eps)
            np.testing.assert_allclose(g, one[k], rtol=1e-12, atol=1e-12)
        c_star = risk.comm_radius(x, sc.robots.comm_range)
        for k, c in enumerate(sc.comm_zones):
            h = risk.comm_margin(x, c_star, c.mean, c.cov, c.delta, c.eps)
            np.testing.assert_allclose(h, two[k], rtol=1e-9, atol=1e-9)


def test_eps1_is_per_robot():
    sc = _convert(eps1=[0.1, 0.2, 0.3]).scenario
    assert [z.eps.tolist() for z in sc.sensing_zones] == [[0.1, 0.2, 0.3]] * 2


def test_two_robots_three_sensing_zones_two_eps1_values_is_accepted():
    """Their C_2robots_3zones layout: eps1(iRobot) needs one value per robot, not per zone."""
    res = _convert(
        nRobot=2,
        nTypeI=3,
        typeI_mu=[[-0.7, 0.2, 1.5], [0.1, 0.5, -0.5], [1.2, 1.2, 1.2]],
        typeI_cov=[0.3] * 9,
        typeI_d=[0.5, 0.3, 0.4],
        eps1=[0.2, 0.4],
    )
    sc = res.scenario
    assert sc.shape == (2, 3, 3, 1)
    assert [z.eps.tolist() for z in sc.sensing_zones] == [[0.2, 0.4]] * 3
    np.testing.assert_array_equal(sc.sensing_zones[2].mean, [1.5, -0.5])
    # their 3-column start arrays for 2 robots: the extra column is unused, and said so
    assert any(n.key == "quadStartPos" and "last 1 unused" in n.text for n in res.notes)


@pytest.mark.parametrize(
    ("changes", "field", "rule"),
    [
        (  # their eps1(iRobot) would index past the end for robot 4
            {
                "nRobot": 4,
                "quadStartPos": [[0, 1, 2, 3], [0, 0, 0, 0], [1.2] * 4],
                "quadStartVel": [[0] * 4] * 3,
            },
            "eps1",
            "one value per robot",
        ),
        ({"weight": [4, 0.5]}, "weight", "did you mean 'weights'"),
        ({"max_dist": None}, "max_dist", "required"),
        ({"typeII_d": None}, "typeII_d", "required"),
        ({"eps1": [0.45, 1.0, 0.45]}, "eps1[1]", "open interval (0, 1)"),
        ({"eps2": [0.3, 0.4]}, "eps2", "one number"),
        ({"typeI_mu": [[-0.73, 0.22], [0.07, 0.46]]}, "typeI_mu", "3 x 2 array"),
        ({"typeI_cov": [0.3] * 5}, "typeI_cov", "(6)"),
        ({"weights": [2]}, "weights", "[w_trace, w_input]"),
        ({"nRobot": 0}, "nRobot", ">= 1"),
    ],
)
def test_what_their_code_would_not_run_is_refused_naming_the_key(changes, field, rule):
    with pytest.raises(sd.ScenarioError) as exc:
        _convert(**changes)
    assert exc.value.field == field
    assert rule in str(exc.value) and "\n" not in str(exc.value)


def test_notes_report_every_change(imported):
    notes = {n.key: n.text for n in imported.notes}
    assert set(notes) == {
        "z",
        "exp",
        "weights",
        "initial_mean",
        "targetStartPos",
        "eps2",
        "noise",
        "sensor",
        "typeII_d",
        "plotTargetEst",
    }
    assert "z = 1.2" in notes["z"] and "WARNING" not in notes["z"]
    assert "300 iterations" in notes["exp"] and "steps = 60" in notes["exp"]
    assert 'effort = "squared"' in notes["weights"] and "‖u_i‖²" in notes["weights"]
    assert "erfinv(2·eps2 − 1)" in notes["eps2"] and "matches theirs" in notes["eps2"]
    assert "std = 1/R⁻¹" in notes["noise"] and "1/√R⁻¹" in notes["noise"]
    assert "initial_mean = [0, 0]" in notes["initial_mean"]


def test_notes_follow_the_config():
    res = _convert(
        exp=0,
        eps2=0.25,
        quadStartPos=[[-2, -2, 1], [0, -1, 1], [1.2, 1.0, 1.2]],
        quadStartVel=[[0.1, 0, 0], [0, 0, 0], [0, 0, 0]],
        plotTargetEst=None,
    )
    notes = {n.key: n.text for n in res.notes}
    assert "exp" not in notes and "plotTargetEst" not in notes
    assert notes["z"].startswith("WARNING z differs")
    assert "not conservative for eps2 < 1/2" in notes["eps2"]
    assert "quadStartVel" in notes
    # the toolkit keeps the paper's sign: the imported zone's quantile is Φ⁻¹(1 − 0.25) > 0
    assert risk.risk_quantile(res.scenario.comm_zones[0].eps[0]) > 0


# ------------------------------------------------------------------- command line


class _Run:
    def __init__(self, returncode: int, stdout: str, stderr: str):
        self.returncode, self.stdout, self.stderr = returncode, stdout, stderr


@pytest.fixture
def cli(capsys):
    """``scp-dzone import-config ARGS`` in process: (exit code, stdout, stderr)."""

    def run(*args: str) -> _Run:
        code = main(["import-config", *args])
        out = capsys.readouterr()
        return _Run(code, out.out, out.err)

    return run


def test_cli_prints_toml_on_stdout_and_one_note_per_line_on_stderr(imported):
    r = subprocess.run(
        [sys.executable, "-m", "scp_dzone.cli", "import-config", str(FIXTURE)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    again = sd.parse_scenario(tomllib.loads(r.stdout))
    assert again == imported.scenario
    lines = r.stderr.splitlines()
    assert lines == [f"note: {n}" for n in imported.notes]


def test_cli_output_file_checks_before_work(tmp_path, cli):
    missing = tmp_path / "nope" / "out.toml"
    r = cli(str(FIXTURE), "-o", str(missing))
    assert r.returncode == 2 and r.stderr.count("\n") == 1
    assert "--output" in r.stderr and "does not exist" in r.stderr and "note:" not in r.stderr
    dest = tmp_path / "out.toml"
    assert cli(str(FIXTURE), "-o", str(dest)).returncode == 0
    text = dest.read_text(encoding="utf-8")
    assert text.startswith("# Imported from authors_config.json")
    dest.write_text("mine")
    r = cli(str(FIXTURE), "-o", str(dest))
    assert r.returncode == 2 and "--force" in r.stderr and dest.read_text() == "mine"
    assert cli(str(FIXTURE), "-o", str(dest), "--force").returncode == 0
    assert dest.read_text(encoding="utf-8") == text
    r = cli(str(FIXTURE), "-o", str(tmp_path))
    assert r.returncode == 2 and "is a directory" in r.stderr


def test_cli_bad_json_and_directory_name_the_file(tmp_path, cli):
    bad = tmp_path / "config.json"
    bad.write_text("{ nope")
    r = cli(str(bad))
    assert r.returncode == 2 and r.stderr.count("\n") == 1
    assert f"file = {str(bad)!r}: not valid JSON (" in r.stderr
    r = cli(str(tmp_path))
    assert r.returncode == 2 and "is a directory" in r.stderr
