"""Closed-loop simulator: reproducibility, frame contents against the mathematics, recovery,
EKF consistency, persistence and figures."""

from __future__ import annotations

import dataclasses
import json

import matplotlib
import numpy as np
import pandas as pd
import pytest

import scp_dzone as sd
import scp_dzone.engine.scp
import scp_dzone.reporting.result
from scp_dzone import risk
from scp_dzone.engine.settings import SCPSettings
from scp_dzone.errors import SettingsError
from scp_dzone.loop.planner import Planner, PlanStep
from scp_dzone.loop.simulate import (
    RISK_TOL,
    SimulationResult,
    frames_differ,
    prepare,
    rerun,
    simulate,
)
from scp_dzone.problem.registry import formulation_class, formulation_names
from scp_dzone.reporting import plotting
from scp_dzone.reporting.runs import read_run_record
from tests.conftest import make_scenario

matplotlib.use("Agg")  # tests are headless

MIXED = "paper-mixed"


@pytest.fixture(scope="module")
def mixed():
    """One noise-free 10-step run of the mixed scenario, shared by the read-only tests."""
    return simulate(MIXED, steps=10, seed=0)


class ZeroPlanner:
    """Stands in for a Planner: zero control, records what it was shown (no solver)."""

    name = "zero-stub"

    def __init__(self, scenario):
        self.scenario = sd.load_scenario(scenario)
        self.seen: list[np.ndarray] = []

    def reset(self):
        self.seen.clear()

    def promise(self):
        return None  # no danger rows: the risk frame reports the scenario's ε

    def plan(self, x, z_hat, P):
        self.seen.append(np.array(x))
        M = self.scenario.M
        return PlanStep(
            u=np.zeros((M, 2)),
            objective=0.0,
            x_next=np.array(x),
            status="optimal",
            iterations=0,
            violation=0.0,
            solve_ms=0.0,
            solvers=[],
            plan=np.zeros((M, 2)),
        )


def without_timing(frame: pd.DataFrame) -> pd.DataFrame:
    """The frame without ``solve_ms``, the one wall-clock (time-dependent) column."""
    return frame.drop(columns=["solve_ms"], errors="ignore")


def assert_same_run(a: SimulationResult, b: SimulationResult) -> None:
    """Bit-for-bit equal frames (``check_exact``), excluding only ``steps.solve_ms``."""
    for name in ("robots", "targets", "risk"):
        pd.testing.assert_frame_equal(getattr(a, name), getattr(b, name), check_exact=True)
    pd.testing.assert_frame_equal(
        without_timing(a.steps), without_timing(b.steps), check_exact=True
    )
    assert frames_differ(a, b) == []


def nees(result: SimulationResult) -> np.ndarray:
    """Normalised estimation error squared eᵀP⁻¹e of every target at every step ≥ 1."""
    t = result.targets[result.targets["step"] > 0]
    e = np.stack([t["x"] - t["x_hat"], t["y"] - t["y_hat"]], axis=1)
    P = np.stack([np.stack([t["P_xx"], t["P_xy"]], 1), np.stack([t["P_xy"], t["P_yy"]], 1)], 1)
    return np.einsum("ni,nij,nj->n", e, np.linalg.inv(P), e)


# ----------------------------------------------------------------------- reproducibility


def test_same_seed_same_frames_different_seed_differs():
    noise = {"localization_noise": 0.03, "actuation_noise": 0.03}
    a = simulate(MIXED, steps=4, seed=7, **noise)
    b = simulate(MIXED, steps=4, seed=7, **noise)
    c = simulate(MIXED, steps=4, seed=8, **noise)
    for name in ("robots", "targets", "risk"):
        pd.testing.assert_frame_equal(getattr(a, name), getattr(b, name))
    pd.testing.assert_frame_equal(without_timing(a.steps), without_timing(b.steps))
    assert not np.allclose(a.robots[["x", "y"]], c.robots[["x", "y"]])
    assert not np.allclose(a.targets[["x_hat", "y_hat"]], c.targets[["x_hat", "y_hat"]])


def test_noise_streams_are_independent():
    """Switching one noise source on must not change the draws of the others."""
    sc = sd.load_scenario(MIXED)
    quiet = simulate(sc, steps=6, seed=3, planner=ZeroPlanner(sc))
    loc_planner = ZeroPlanner(sc)
    loc = simulate(sc, steps=6, seed=3, planner=loc_planner, localization_noise=0.1)
    # Zero control: positions, hence measurements and estimates, ignore what the planner saw.
    pd.testing.assert_frame_equal(quiet.targets, loc.targets)
    offsets = [
        s - quiet.robots.loc[quiet.robots["step"] == k, ["x", "y"]].to_numpy()
        for k, s in enumerate(loc_planner.seen)
    ]
    assert np.std(offsets) == pytest.approx(0.1, rel=0.3) and np.abs(offsets).max() > 0
    both_planner = ZeroPlanner(sc)
    both = simulate(
        sc, steps=6, seed=3, planner=both_planner, localization_noise=0.1, actuation_noise=0.05
    )
    x_both = both.robots.pivot(index="step", columns="robot", values=["x", "y"])
    for k, seen in enumerate(both_planner.seen):
        true_k = np.column_stack([x_both["x"].loc[k], x_both["y"].loc[k]])
        np.testing.assert_allclose(seen - true_k, offsets[k], atol=1e-12)


def test_prepared_planner_gives_the_same_run():
    sc = sd.load_scenario(MIXED)
    planner = Planner(sc, "paper-baseline")
    planner.plan(sc.robots.start + 0.1, sc.target_positions(0), np.ones((sc.N, 1, 1)) * np.eye(2))
    a = simulate(sc, steps=3, seed=1, planner=planner)  # warm start from that call is reset
    b = simulate(sc, steps=3, seed=1)
    pd.testing.assert_frame_equal(a.robots, b.robots)
    assert a.formulation == "paper-baseline"


# ----------------------------------------------------------------------- frame contents


def test_frame_shapes_and_initial_state(mixed):
    sc, T = mixed.scenario, 10
    M, N, L, K = sc.shape
    assert len(mixed.robots) == (T + 1) * M
    assert len(mixed.targets) == (T + 1) * N
    assert len(mixed.steps) == T + 1 and mixed.n_steps == T
    assert len(mixed.risk) == (T + 1) * M * (L + K)
    assert list(mixed.robots.columns) == [
        "step",
        "robot",
        "x",
        "y",
        "ux",
        "uy",
        "p_sensing_0",
        "p_sensing_1",
        "p_jamming_0",
    ]
    assert {
        "step",
        "trace",
        "objective",
        "iterations",
        "solve_ms",
        "status",
        "violation",
        "solver",
    } <= set(mixed.steps.columns)
    r0 = mixed.robots[mixed.robots["step"] == 0]
    np.testing.assert_array_equal(r0[["x", "y"]].to_numpy(), sc.robots.start)
    assert (r0[["ux", "uy"]].to_numpy() == 0).all()
    s0 = mixed.steps.iloc[0]
    assert s0["status"] == "initial" and np.isnan(s0["objective"])
    assert s0["trace"] == pytest.approx(2 * N * sc.estimator.initial_cov)
    t0 = mixed.targets[mixed.targets["step"] == 0]
    np.testing.assert_allclose(t0[["x_hat", "y_hat"]], [tg.z0_hat for tg in sc.targets])


def test_zero_steps_records_only_the_initial_state():
    r = simulate(MIXED, steps=0)
    assert len(r.steps) == 1 and r.steps["status"].tolist() == ["initial"]
    assert len(r.robots) == r.scenario.M and r.fallbacks == {} and r.events == {}
    assert np.isnan(r.rmse) and np.isnan(r.mean_nees) and len(r.nees) == 0
    assert r.record.steps == 0 and r.scenario.steps == sd.load_scenario(MIXED).steps


def test_robots_follow_the_dynamics_within_bounds(mixed):
    sc = mixed.scenario
    x = mixed.robots.pivot(index="step", columns="robot", values=["x", "y"])
    u = mixed.robots.pivot(index="step", columns="robot", values=["ux", "uy"])
    for k in range(1, 11):
        xk = np.column_stack([x["x"].loc[k - 1], x["y"].loc[k - 1]])
        uk = np.column_stack([u["ux"].loc[k], u["uy"].loc[k]])
        expect = xk @ sc.dynamics.Phi.T + uk @ sc.dynamics.Lambda.T
        np.testing.assert_allclose(
            np.column_stack([x["x"].loc[k], x["y"].loc[k]]), expect, atol=1e-12
        )
        assert np.abs(uk).max() <= sc.robots.u_max + 1e-6


def test_true_targets_match_the_scenario(mixed):
    for k, t in mixed.targets.groupby("step"):
        np.testing.assert_allclose(
            t[["x", "y"]].to_numpy(), mixed.scenario.target_positions(k), atol=1e-15
        )


def test_risk_frame_matches_recomputed_probabilities(mixed):
    sc, rob, rk = mixed.scenario, mixed.robots, mixed.risk
    for k in range(11):
        x = rob.loc[rob["step"] == k, ["x", "y"]].to_numpy()
        here = rk[rk["step"] == k]
        for i, zone in enumerate(sc.sensing_zones):
            row = here[here["zone"] == f"sensing_{i}"]
            for m in range(sc.M):
                p = risk.sensing_probability(x[m], zone.mean, zone.cov, zone.radius)
                assert row["probability"].iloc[m] == pytest.approx(p, abs=1e-14)
                g = risk.sensing_margin(x[m], zone.mean, zone.cov, zone.radius, zone.eps)
                assert row["margin"].iloc[m] == pytest.approx(g, abs=1e-12)
            np.testing.assert_array_equal(
                rob.loc[rob["step"] == k, f"p_sensing_{i}"], row["probability"]
            )
        for j, zone in enumerate(sc.comm_zones):
            row = here[here["zone"] == f"comm_{j}"]
            p = risk.jamming_probability(x, zone.mean, zone.cov, zone.delta, sc.robots.comm_range)
            np.testing.assert_allclose(row["probability"], p, atol=1e-14)
            assert (row["kind"] == "comm").all() and (row["eps"] == zone.eps).all()


@pytest.mark.parametrize("name", sd.builtin_scenarios())
def test_closed_loop_respects_exact_risk_without_noise(name):
    r = simulate(name, steps=8, seed=0)
    executed = r.risk[r.risk["step"] > 0]
    worst = executed["probability"] - executed["eps"]
    assert worst.max() <= RISK_TOL, executed.loc[worst.idxmax()].to_dict()
    assert not set(r.steps["status"]) & {"zero", "escape"}


@pytest.mark.parametrize("name", sd.builtin_scenarios())
def test_full_closed_loop_respects_exact_risk_and_tracks(name):
    """The whole default run of every built-in: exact risk ≤ ε at every executed step, no
    recovery needed, and the estimate stays near the truth (the filter does not diverge)."""
    r = simulate(name, seed=0)
    executed = r.risk[r.risk["step"] > 0]
    assert (executed["probability"] - executed["eps"]).max() <= RISK_TOL
    assert not set(r.steps["status"]) & {"zero", "escape", "elastic"}
    t = r.targets
    err = np.hypot(t.x - t.x_hat, t.y - t.y_hat)
    assert err.mean() < 0.25  # measured 0.14-0.20; the 1e-3 guard gives 1.1 on comm-1


# ----------------------------------------------------------------------- recovery


@pytest.mark.parametrize(("infeasible", "recovery"), [("elastic", "elastic"), ("escape", "escape")])
def test_actuation_noise_triggers_recorded_recovery(infeasible, recovery):
    T = 30
    r = simulate(MIXED, steps=T, seed=0, actuation_noise=0.1, infeasible=infeasible)
    status = r.steps.set_index("step")["status"]
    # Elastic recovery is a benign event; the escape control is a true fallback.
    counts = r.events if recovery == "elastic" else r.fallbacks
    assert counts.get(recovery, 0) == (status == recovery).sum() >= 2
    assert recovery not in (r.fallbacks if recovery == "elastic" else r.events)
    # Recovery acted exactly where the noise had pushed a robot across a deterministic
    # margin (no localisation noise: the planner saw the true positions of step k − 1).
    min_margin = r.risk.groupby("step")["margin"].min()
    for k in range(1, T + 1):
        assert (status[k] == recovery) == (min_margin[k - 1] < 0), k
    # and it planned the robots out: an elastic step's nominal x_{t+1} is feasible again (the
    # noise of 0.1 per step is within one step's reach); the escape moves at full speed.
    steps = r.steps.set_index("step")
    for k in status.index[status == recovery]:
        if recovery == "elastic":
            assert steps.loc[k, "violation"] == 0.0, k
        else:
            u = r.robots[r.robots.step == k][["ux", "uy"]].abs().to_numpy()
            assert u.max() == pytest.approx(r.scenario.robots.u_max), k


INSIDE = {
    "name": "inside",
    "dt": 0.75,
    "steps": 6,
    "robots": {"start": [[0.5, 0.0]], "u_max": 0.3},
    "targets": [{"start": [2.0, 0.0], "motion": "constant-velocity", "velocity": [0.0, 0.0]}],
    "sensing_zones": [
        {"mean": [0.0, 0.0], "cov": [[0.05, 0.0], [0.0, 0.05]], "radius": 1.0, "eps": 0.2}
    ],
}


def test_injected_solver_failure_is_recovered_and_recorded(monkeypatch):
    monkeypatch.setattr(
        scp_dzone.engine.scp,
        "solve_once",
        lambda model, solver, fast=True: scp_dzone.engine.convex.ConvexSolution(
            "error: injected", 0.0
        ),
    )
    r = simulate(sd.parse_scenario(INSIDE), steps=6, seed=0)
    # The robot starts inside the zone: escape at full speed along +x until the margin
    # |μ − x| − r − Φ⁻¹(0.8)·√0.05 ≥ 0, i.e. x ≥ 1.188, then zero control.
    assert r.steps["status"].tolist() == ["initial"] + ["escape"] * 4 + ["zero"] * 2
    assert r.fallbacks == {"escape": 4, "zero": 2}
    np.testing.assert_allclose(r.robots["x"], [0.5, 0.725, 0.95, 1.175, 1.4, 1.4, 1.4])
    np.testing.assert_allclose(r.robots["y"], 0.0)


# ----------------------------------------------------------------------- EKF


def test_trace_falls_from_the_prior(mixed):
    trace = mixed.steps["trace"].to_numpy()
    assert trace[0] == pytest.approx(2 * mixed.scenario.N)  # P0 = I per target
    assert (trace[1:] < 0.2 * trace[0]).all()
    assert mixed.final_trace < trace[0] and mixed.mean_trace == pytest.approx(trace[1:].mean())


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ekf_is_consistent_with_static_robots(seed):
    """Mean NEES of a consistent filter is the dimension, 2; the random-walk Q overstates
    the deterministic target motion, so a little below 2 is expected."""
    sc = sd.load_scenario(MIXED)
    r = simulate(sc, steps=30, seed=seed, planner=ZeroPlanner(sc))
    assert 0.5 < nees(r).mean() < 4.0


# ----------------------------------------------------------------------- result object


def test_settings_are_validated():
    for bad in (-1, 1.5, True, "3"):
        with pytest.raises(SettingsError, match="steps"):
            simulate(MIXED, steps=bad)
    with pytest.raises(SettingsError, match="seed"):
        simulate(MIXED, steps=1, seed=-2)
    with pytest.raises(SettingsError, match="actuation_noise"):
        simulate(MIXED, steps=1, actuation_noise=-0.1)
    with pytest.raises(SettingsError, match="planner"):
        simulate(MIXED, steps=1, planner=ZeroPlanner("paper-sensing-1"))
    with pytest.raises(SettingsError, match="not_a_setting"):
        simulate(MIXED, steps=1, not_a_setting=3)


def test_max_risk_summary_and_text_count_violations(mixed):
    risk_frame = pd.DataFrame(
        {
            "step": [0, 1, 1, 2],
            "robot": [0, 0, 1, 0],
            "zone": ["sensing_0"] * 3 + ["comm_0"],
            "kind": ["sensing"] * 3 + ["comm"],
            "probability": [0.1, 0.25, 0.2 + 1e-12, 0.01],
            "eps": [0.2, 0.2, 0.2, 0.3],
            "margin": [0.0] * 4,
        }
    )
    steps = pd.DataFrame(
        {
            "step": [0, 1, 2],
            "trace": [6.0, 2.0, 1.0],
            "solve_ms": [np.nan, 10.0, 30.0],
            "status": ["initial", "elastic", "optimal"],
        }
    )
    P = {"P_xx": 1.0, "P_xy": 0.0, "P_yy": 1.0}
    targets = pd.DataFrame(
        {"step": [0, 1], "target": [0, 0], "x": 0.0, "y": 0.0, "x_hat": 0.0, "y_hat": 0.0, **P}
    )
    r = SimulationResult(
        scenario=mixed.scenario,
        formulation="f",
        seed=0,
        robots=mixed.robots,
        targets=targets,
        steps=steps,
        risk=risk_frame,
    )
    mr = r.max_risk.set_index("zone")
    assert mr.loc["sensing_0", "max_probability"] == 0.25
    assert mr.loc["sensing_0", "violated_steps"] == 1  # 0.2 + 1e-12 is within tolerance
    assert mr.loc["comm_0", "violated_steps"] == 0
    assert r.fallbacks == {} and r.events == {"elastic": 1}
    assert r.mean_trace == 1.5 and r.final_trace == 1.0 and r.median_solve_ms == 20.0
    text = r.summary_text()
    assert "sensing_0" in text and "EXCEEDED" in text and "benign events: elastic x1" in text
    assert "comm_0" in text and "OK" in text and "fallbacks: none" in text
    s = r.summary()
    assert s["max_risk"]["sensing_0"] == {
        "kind": "sensing",
        "eps": 0.2,
        "max_probability": 0.25,
        "violated_steps": 1,
        "started_inside": [],
    }
    assert s["fallbacks"] == {} and s["events"] == {"elastic": 1}
    assert s["rmse"] == 0.0 and s["mean_nees"] == 0.0
    json.dumps(s, allow_nan=False)


def test_save_writes_files_that_round_trip(mixed, tmp_path):
    out = mixed.save(tmp_path / "run" / "nested")
    names = {
        "robots.parquet",
        "targets.parquet",
        "steps.parquet",
        "risk.parquet",
        "scenario.toml",
        "summary.json",
        "run.toml",
    }
    assert names == {p.name for p in out.iterdir()}
    for name in ("robots", "targets", "steps", "risk"):
        pd.testing.assert_frame_equal(
            pd.read_parquet(out / f"{name}.parquet"), getattr(mixed, name)
        )
    summary = json.loads((out / "summary.json").read_text())
    assert {
        "scenario",
        "formulation",
        "steps",
        "seed",
        "mean_trace",
        "final_trace",
        "median_solve_ms",
        "max_risk",
        "fallbacks",
        "events",
        "rmse",
        "mean_nees",
    } <= set(summary)
    assert summary["rmse"] == pytest.approx(mixed.rmse, rel=1e-15)
    assert summary["mean_nees"] == pytest.approx(mixed.mean_nees, rel=1e-15)
    assert summary["steps"] == 10 and summary["max_risk"].keys() == {
        "sensing_0",
        "sensing_1",
        "comm_0",
    }
    back = SimulationResult.load(out)
    assert back.scenario.name == MIXED and back.summary() == mixed.summary()
    assert back.record == mixed.record and back.scenario.steps == 10  # the steps run


# ----------------------------------------------------------------------- figures


def test_figures_draw_the_run(mixed, tmp_path):
    import matplotlib.pyplot as plt

    ax = mixed.plot(path=tmp_path / "traj.png")
    sc = mixed.scenario
    # Per zone: the source density (an image) and the dotted radius circle.
    n_zones = len(sc.sensing_zones) + len(sc.comm_zones)
    assert len(ax.patches) == len(ax.images) == n_zones
    comm_circle = ax.patches[-1]
    assert comm_circle.get_radius() == pytest.approx(sc.comm_zones[0].delta * sc.robots.comm_range)
    robot0 = next(c for c in ax.collections if c.get_label() == "robot 1")  # robots count from 1
    path = np.array([seg[0] for seg in robot0.get_segments()] + [robot0.get_segments()[-1][1]])
    np.testing.assert_allclose(path, mixed.robots.query("robot == 0")[["x", "y"]])
    assert (tmp_path / "traj.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rax = plotting.plot_risk(mixed)
    eps_lines = [ln for ln in rax.lines if ln.get_linestyle() == ":"]
    per_zone = mixed.risk.groupby("zone")["eps"].first()  # one dotted ε line per zone
    assert sorted(ln.get_ydata()[0] for ln in eps_lines) == sorted(per_zone)
    path = plotting.save_figure(plotting.plot_trace(mixed), tmp_path / "trace.pdf")
    assert path.read_bytes()[:5] == b"%PDF-"
    with pytest.raises(SettingsError, match="suffix"):
        plotting.save_figure(rax, tmp_path / "x.jpg")
    plt.close("all")


# ----------------------------------------------------------------------- summaries


def test_rmse_and_nees_against_hand_computed_values(mixed):
    """e = (3, 4) with P = [[1, 0.5], [0.5, 2]]: ‖e‖ = 5 and eᵀP⁻¹e from the explicit inverse;
    the initial state (step 0) is excluded."""
    P = np.array([[1.0, 0.5], [0.5, 2.0]])
    e = np.array([3.0, 4.0])
    targets = pd.DataFrame(
        {
            "step": [0, 1, 1],
            "target": [0, 0, 1],
            "x": [9.0, 1.0, 0.0],
            "y": [9.0, 2.0, 0.0],
            "x_hat": [0.0, 4.0, 0.0],
            "y_hat": [0.0, 6.0, 0.0],
            "P_xx": P[0, 0],
            "P_xy": P[0, 1],
            "P_yy": P[1, 1],
        }
    )
    r = SimulationResult(
        scenario=mixed.scenario,
        formulation="f",
        seed=0,
        robots=mixed.robots,
        targets=targets,
        steps=mixed.steps,
        risk=mixed.risk,
    )
    assert r.rmse == pytest.approx(np.sqrt((25.0 + 0.0) / 2), rel=1e-15)
    np.testing.assert_allclose(r.nees, [e @ np.linalg.solve(P, e), 0.0], rtol=1e-14)
    assert r.mean_nees == pytest.approx(e @ np.linalg.inv(P) @ e / 2, rel=1e-14)


def test_rmse_and_nees_of_a_run_match_the_frames(mixed):
    np.testing.assert_allclose(mixed.nees, nees(mixed), rtol=1e-12)
    t = mixed.targets[mixed.targets["step"] > 0]
    assert mixed.rmse == pytest.approx(
        np.sqrt(np.mean((t.x - t.x_hat) ** 2 + (t.y - t.y_hat) ** 2))
    )
    text = mixed.summary_text()
    assert f"estimate RMSE {mixed.rmse:.3g} m, mean NEES {mixed.mean_nees:.3g}" in text


def test_started_inside_is_told_apart_from_a_violation(mixed):
    """Robot 0 is over ε at steps 0-1 (started inside, out after 2 steps) and again at step 3
    (a violation); robot 1 is over ε from step 0 to the end (still inside)."""
    prob = {0: [0.5, 0.3, 0.1, 0.25], 1: [0.4, 0.4, 0.4, 0.4]}
    risk_frame = pd.DataFrame(
        {
            "step": [0, 1, 2, 3] * 2,
            "robot": [0] * 4 + [1] * 4,
            "zone": "sensing_0",
            "kind": "sensing",
            "probability": prob[0] + prob[1],
            "eps": 0.2,
            "margin": 0.0,
        }
    )
    r = SimulationResult(
        scenario=mixed.scenario,
        formulation="f",
        seed=0,
        robots=mixed.robots,
        targets=mixed.targets,
        steps=mixed.steps,
        risk=risk_frame,
    )
    assert r.started_inside == {"sensing_0": {0: 2, 1: None}}
    row = r.max_risk.iloc[0]
    assert row.violated_steps == 1 and row.started_inside == 2 and row.max_probability == 0.5
    text = r.summary_text()
    assert "started inside (robot 0 out after 2 steps, robot 1 still inside)" in text
    assert "EXCEEDED (1 step×robot)" in text
    assert r.summary()["max_risk"]["sensing_0"]["started_inside"] == [
        {"robot": 0, "steps_to_leave": 2},
        {"robot": 1, "steps_to_leave": None},
    ]


def test_a_run_that_starts_inside_a_zone_reports_it_not_exceeded():
    """The INSIDE robot starts within the zone; the elastic step moves it out, after which the
    chance constraint holds: started inside, no violation, elastic counted as benign."""
    r = simulate(sd.parse_scenario(INSIDE), steps=6, seed=0)
    over = r.risk["probability"] > r.risk["eps"] + RISK_TOL
    first_ok = int(r.risk.loc[~over, "step"].min())
    assert first_ok >= 1 and not over[r.risk["step"] >= first_ok].any()
    assert r.started_inside == {"sensing_0": {0: first_ok}}
    assert r.max_risk.iloc[0].violated_steps == 0
    assert r.events.get("elastic", 0) >= 1 and r.fallbacks == {}
    text = r.summary_text()
    assert f"started inside (robot 0 out after {first_ok} steps)" in text
    assert "EXCEEDED" not in text


def test_statuses_split_into_fallbacks_and_benign_events(mixed):
    status = [
        "initial",
        "optimal",
        "elastic",
        "max_iterations",
        "radius_min",
        "escape",
        "zero",
        "fallback-baseline",
        "elastic",
    ]
    steps = pd.DataFrame(
        {"step": range(len(status)), "trace": 1.0, "solve_ms": 1.0, "status": status}
    )
    r = SimulationResult(
        scenario=mixed.scenario,
        formulation="f",
        seed=0,
        robots=mixed.robots,
        targets=mixed.targets,
        steps=steps,
        risk=mixed.risk,
    )
    assert r.events == {"elastic": 2, "max_iterations": 1, "radius_min": 1}
    assert r.fallbacks == {"escape": 1, "zero": 1, "fallback-baseline": 1}
    text = r.summary_text()
    assert "fallbacks: escape x1, zero x1, fallback-baseline x1" in text
    assert "benign events: elastic x2, max_iterations x1, radius_min x1" in text


# ----------------------------------------------------------------------- run folders


def test_rerun_of_a_saved_run_is_bit_for_bit(tmp_path):
    """Noise on both streams and non-default settings, so every recorded input matters.
    Compared exactly; only the wall-clock column solve_ms is left out."""
    run = simulate(
        MIXED,
        steps=6,
        seed=5,
        localization_noise=0.03,
        actuation_noise=0.03,
        max_iterations=4,
        curvature="none",
    )
    folder = run.save(tmp_path / "a")
    assert_same_run(run, rerun(folder))
    assert_same_run(run, SimulationResult.load(folder))
    record = read_run_record(folder)
    assert record.engine["max_iterations"] == 4 and record.settings["curvature"] == "none"
    assert (record.localization_noise, record.actuation_noise) == (0.03, 0.03)


@pytest.mark.parametrize("name", formulation_names())
def test_every_formulation_reruns_bit_for_bit(name, tmp_path):
    if name == "reference-nlp":
        pytest.importorskip("casadi")
    run = simulate(MIXED, name, steps=3, seed=2, actuation_noise=0.05)
    assert run.record.formulation == name
    assert_same_run(run, rerun(run.save(tmp_path / name)))


def test_rerun_ignores_a_changed_planner_table(tmp_path):
    """run.toml passes every setting explicitly, so the [planner] table of the saved
    scenario (or a default that changed) cannot alter a rerun."""
    run = simulate(MIXED, steps=3, seed=0, max_iterations=2)
    folder = run.save(tmp_path / "a")
    text = (folder / "scenario.toml").read_text()
    (folder / "scenario.toml").write_text(text + "\n[planner]\nmax_iterations = 30\n")
    assert_same_run(run, rerun(folder))


@pytest.mark.parametrize("name", formulation_names())
def test_settings_in_force_hold_every_field_and_rebuild_the_same_planner(name):
    if name == "reference-nlp":
        pytest.importorskip("casadi")
    sc = sd.load_scenario(MIXED)
    planner = Planner(sc, name)
    in_force = planner.settings_in_force()
    engine_fields = {
        f for f in SCPSettings.field_names() if getattr(planner.settings, f) is not None
    }
    own = planner.formulation.settings  # a setting at None is recorded by its absence
    own_fields = {
        f.name
        for f in dataclasses.fields(formulation_class(name).Settings)
        if getattr(own, f.name) is not None
    }
    assert in_force["formulation"] == name
    assert set(in_force["engine"]) == engine_fields and set(in_force["settings"]) == own_fields
    record = prepare(sc, name, steps=1).record
    again = Planner(sc, record.formulation, **record.planner_settings())
    assert again.settings == planner.settings
    assert again.formulation.settings == planner.formulation.settings


PLANNER_TABLE = {"formulation": "multi-step", "horizon": 2, "max_iterations": 1}


def test_planner_table_gives_defaults_that_keywords_override():
    sc = make_scenario(planner=PLANNER_TABLE)
    p = Planner(sc)
    assert p.name == "multi-step" and p.formulation.settings.horizon == 2
    assert p.settings.max_iterations == 1
    p = Planner(sc, horizon=4)
    assert p.formulation.settings.horizon == 4 and p.settings.max_iterations == 1
    # Another formulation takes the table's settings it accepts: the engine's, not horizon.
    p = Planner(sc, "paper-baseline")
    assert p.name == "paper-baseline" and p.settings.max_iterations == 1
    # A table without a formulation names paper-baseline.
    p = Planner(make_scenario(planner={"max_iterations": 3}))
    assert p.name == "paper-baseline" and p.settings.max_iterations == 3
    p = Planner(make_scenario(planner={"max_iterations": 3}), "multi-step")
    assert p.settings.max_iterations == 3


def test_planner_table_acts_in_the_closed_loop():
    sc = make_scenario(planner={"max_iterations": 1})
    r = simulate(sc, steps=3)
    assert r.formulation == "paper-baseline" and r.steps["iterations"].iloc[1:].max() == 1
    assert r.record.engine["max_iterations"] == 1
    assert simulate(sc, steps=3, max_iterations=5).record.engine["max_iterations"] == 5
    with pytest.raises(SettingsError, match="horizon"):
        simulate(make_scenario(planner={"horizon": 2}), steps=1)  # not a baseline setting


def test_save_refuses_to_clobber_and_replaces_only_run_files(mixed, tmp_path):
    folder = mixed.save(tmp_path / "run", figure=True)
    (folder / "notes.txt").write_text("mine")
    before = {p.name: p.read_bytes() for p in folder.iterdir()}
    with pytest.raises(SettingsError, match="is not empty; pass force=True"):
        mixed.save(folder)
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == before
    other = simulate(MIXED, steps=2, seed=1)
    other.save(folder, overwrite=True)
    names = {p.name for p in folder.iterdir()}
    assert "trajectories.png" not in names  # the stale figure of the earlier run is gone
    assert (folder / "notes.txt").read_text() == "mine"
    assert_same_run(SimulationResult.load(folder), other)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary left
    with pytest.raises(SettingsError, match="lies under the file"):
        mixed.save(folder / "notes.txt" / "x")


def test_interrupted_save_leaves_no_folder_that_looks_complete(mixed, tmp_path, monkeypatch):
    def crash(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(scp_dzone.reporting.result, "write_run_toml", crash)
    with pytest.raises(KeyboardInterrupt):
        mixed.save(tmp_path / "run")
    assert list(tmp_path.iterdir()) == []  # neither the folder nor its temporary
    with pytest.raises(SettingsError, match=r"run\.toml"):
        SimulationResult.load(tmp_path)


def test_a_result_without_record_cannot_be_saved(mixed, tmp_path):
    bare = dataclasses.replace(mixed, record=None)
    with pytest.raises(SettingsError, match="record"):
        bare.save(tmp_path / "x")
    assert not (tmp_path / "x").exists()
