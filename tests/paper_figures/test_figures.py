"""The paper figures drawn from runs, the run figures of `scp-dzone run`, the animation.

Each figure is drawn in quick mode and read back: the PNG has the documented pixel size and
is not blank, the PDF is a PDF, and the figure's DataFrame agrees with the runs it read
(recomputed here from the runs' own frames). Risk-aware runs keep every exact probability
≤ ε; the paper's 1000-sample metric agrees with the exact probability within its sampling
error (sensing) or stays below it (comm: the paper counts only teammates in range).
"""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

import scp_dzone as sd
from scp_dzone import risk
from scp_dzone.cli import main
from scp_dzone.paper_figures import (
    FIGURES,
    approximation,
    comm_trajectories,
    figure_module,
    mixed,
    quantitative,
    sensing_trajectories,
    sources,
    trajectories,
)
from scp_dzone.paper_figures.animate import FRAME, FRAME_DPI
from scp_dzone.reporting import plotting
from tests.paper_figures.helpers import assert_image

# Exact probabilities are accurate to 1e-10 (``docs/maths/disk.md``); the simulator counts a
# violation
# above ε + 1e-9, and so do these tests.
RISK_TOL = 1e-9
# The paper's metric is a fraction of 1000 draws: its standard error is at most
# √(¼/1000) ≈ 0.016; 5 standard errors bound every one of the ~100 compared steps.
MC_BOUND = 5 * np.sqrt(0.25 / 1000)


@pytest.fixture(scope="module")
def runs():
    """The quick runs the figures simulate themselves (cached, so shared with them)."""
    names = (*sources.SENSING_SETTINGS, *sources.COMM_SETTINGS, sources.MIXED)
    return sources.load_runs(names, quick=True)


def test_every_registered_figure_has_its_module():
    for name in FIGURES:
        mod = figure_module(name)
        assert mod.NAME == name and callable(mod.data) and callable(mod.make)


# ------------------------------------------------------------------------ approximation
def test_approximation_exact_boundary_lies_inside_the_halfspace_boundary(tmp_path):
    g = approximation.Geometry()
    d = approximation.data(g, n_angles=73)
    # Conservativeness: along every ray the exact probability reaches ε no further out than
    # the half-space bound does, and strictly closer somewhere (the bound is not exact).
    assert np.all(d["clearance_exact"] <= d["clearance_halfspace"] + 1e-9)
    assert (d["clearance_halfspace"] - d["clearance_exact"]).max() > 0.05
    mu, S = np.asarray(g.mu), np.asarray(g.Sigma)
    # Each boundary is where its probability equals ε (brentq xtol 1e-10 on a slope ≤ ~1).
    p_exact = risk.sensing_probability(d[["x_exact", "y_exact"]].to_numpy(), mu, S, g.radius)
    np.testing.assert_allclose(p_exact, g.eps, atol=1e-8)
    w = mu - d[["x_halfspace", "y_halfspace"]].to_numpy()
    np.testing.assert_allclose(risk.halfspace_probability(w, S, g.radius), g.eps, atol=1e-12)
    # Off the boundaries: the bound dominates the exact probability everywhere.
    x = np.random.default_rng(0).uniform(-3, 3, (400, 2))
    p_half = risk.halfspace_probability(mu - x, S, g.radius)
    assert np.all(p_half >= risk.sensing_probability(x, mu, S, g.radius) - 1e-12)
    paths = approximation.make(tmp_path, quick=True)
    assert [p.name for p in paths] == ["approximation.png", "approximation.pdf"]
    assert_image(paths[0], approximation.FIGSIZE)


# ------------------------------------------------------------------------- trajectories
@pytest.mark.parametrize("mod", [sensing_trajectories, comm_trajectories])
def test_trajectory_grid_draws_the_recent_trails_of_the_runs(mod, runs, tmp_path):
    d = mod.data(quick=True)
    assert tuple(d.columns) == trajectories.COLUMNS
    assert list(d["scenario"].unique()) == list(mod.SETTINGS)
    for name in mod.SETTINGS:
        res, f = runs[name], d[d["scenario"] == name]
        assert sorted(f["moment"].unique()) == trajectories.moments(res.n_steps)
        for k, panel in f.groupby("moment"):
            assert panel["step"].max() == k  # the panel ends at its moment
            rob = panel[panel["entity"] == "robot"].sort_values(["index", "step"])
            want = res.robots[res.robots["step"].isin(rob["step"].unique())]
            want = want.sort_values(["robot", "step"])
            np.testing.assert_array_equal(rob[["x", "y"]], want[["x", "y"]])
            est = panel[panel["entity"] == "estimate"].sort_values(["index", "step"])
            tgt = res.targets[res.targets["step"].isin(est["step"].unique())]
            tgt = tgt.sort_values(["target", "step"])
            np.testing.assert_array_equal(est[["x", "y"]], tgt[["x_hat", "y_hat"]])
    paths = mod.make(tmp_path, quick=True)
    assert_image(paths[0], mod.FIGSIZE)


# -------------------------------------------------------------------------- quantitative
def test_quantitative_curves_are_the_runs_risk_and_trace(runs, tmp_path):
    d = quantitative.data(quick=True)
    assert tuple(d.columns) == quantitative.COLUMNS
    assert set(d["scenario"]) == {*sources.SENSING_SETTINGS, *sources.COMM_SETTINGS}
    for name, f in d.groupby("scenario"):
        res = runs[name]
        np.testing.assert_array_equal(f["trace"], res.steps["trace"])
        exact = res.risk.groupby("step")["probability"].max()
        np.testing.assert_array_equal(f["p_exact_max"], exact.to_numpy())
    # paper-baseline is risk-aware: every robot's exact risk stays ≤ its ε at every step.
    assert np.all(d["excess"] <= RISK_TOL)
    assert np.all(d["p_exact_max"] <= d["eps"] + RISK_TOL)  # the paper settings share ε
    assert d["p_exact_max"].max() > 0  # the runs do approach their zones
    s, c = d[d["family"] == "sensing"], d[d["family"] == "comm"]
    # Sensing: the paper's estimate is unbiased for the robot-mean exact probability.
    assert np.all(np.abs(s["p_paper"] - s["p_exact_mean"]) <= MC_BOUND)
    # Comm: the paper's c* uses teammates in range only, never more than min(max, c_max),
    # so its jamming disk is no larger and its estimate no larger in expectation.
    assert np.all(c["p_paper"] <= c["p_exact_mean"] + MC_BOUND)
    paths = quantitative.make(tmp_path, quick=True)
    assert_image(paths[0], quantitative.FIGSIZE)


def test_mixed_figure_reads_every_zone(runs, tmp_path):
    d = mixed.data(quick=True)
    assert tuple(d.columns) == mixed.COLUMNS
    res = runs[sources.MIXED]
    assert set(d["zone"]) == {"sensing_0", "sensing_1", "comm_0"}
    assert len(d) == (res.n_steps + 1) * 3
    assert np.all(d["excess"] <= RISK_TOL)
    want = res.risk.groupby(["zone", "step"])["probability"].max()
    got = d.set_index(["zone", "step"])["p_exact_max"].sort_index()
    np.testing.assert_array_equal(got, want.sort_index())
    paths = mixed.make(tmp_path, quick=True)
    assert_image(paths[0], mixed.FIGSIZE)


def test_runs_are_read_from_run_folders(runs, tmp_path):
    name = sources.SENSING_SETTINGS[0]
    runs[name].save(tmp_path / name)
    back = sources.load_runs([name], tmp_path)[name]
    np.testing.assert_array_equal(back.robots[["x", "y"]], runs[name].robots[["x", "y"]])
    with pytest.raises(Exception, match="run folder"):
        sources.load_runs([sources.COMM_SETTINGS[0]], tmp_path)


# ------------------------------------------------------------------ plotting (the core)
def test_paper_metric_is_the_fraction_of_draws_inside(runs):
    res = runs[sources.SENSING_SETTINGS[1]]
    m = plotting.paper_risk_metric(res, samples=1000, seed=3)
    assert set(m.columns) == {"step", "zone", "kind", "eps", "p_paper"}
    beta = m["p_paper"] * 1000 * res.scenario.M  # a mean over M robots of β_i / 1000
    np.testing.assert_allclose(beta, np.round(beta), atol=1e-9)
    # More draws converge to the exact robot-mean probability (5 standard errors).
    fine = plotting.paper_risk_metric(res, samples=40_000, seed=3)
    exact = res.risk.groupby("step")["probability"].mean().to_numpy()
    assert np.all(np.abs(fine["p_paper"] - exact) <= 5 * np.sqrt(0.25 / 40_000))
    # Same seed, same draws; a different seed, different draws where the risk is not 0/1.
    again = plotting.paper_risk_metric(res, samples=1000, seed=3)
    np.testing.assert_array_equal(m["p_paper"], again["p_paper"])
    other = plotting.paper_risk_metric(res, samples=1000, seed=4)
    assert not np.array_equal(m["p_paper"], other["p_paper"])


def test_run_writes_trace_and_risk_figures(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "paper-comm-1", "--steps", "3", "--out", str(out)]) == 0
    for name in ("trajectories.png", "trace.png", "risk.png"):
        with Image.open(out / name) as im:
            assert np.asarray(im.convert("L"), dtype=float).std() > 10
    assert "trace.png" in capsys.readouterr().out


# ---------------------------------------------------------------------------- commands
def test_figures_command_rejects_bad_input_before_drawing(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)  # no out/studies here
    (tmp_path / "file").write_text("not a folder")
    cases = [
        (["figures", "--only", "nope"], "unknown figure 'nope'"),
        (["figures", "--results", str(tmp_path / "missing")], "must be an existing folder"),
        (["figures", "--only", "tightness", "--results", str(tmp_path)], "tightness/results"),
        (["animate", str(tmp_path)], "must be a run folder"),
        (["figures", "--out", str(tmp_path / "file")], "must be a folder"),
    ]
    for argv, message in cases:
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()  # nothing was drawn, no study was run


def test_a_missing_study_is_run_quick_at_the_default_location(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)  # a clean checkout: no out/studies
    assert main(["figures", "--only", "tightness", "--out", "figs"]) == 0
    assert (tmp_path / "out" / "studies" / "tightness-quick" / "results.parquet").is_file()
    assert (tmp_path / "figs" / "tightness.png").is_file()
    assert "running its quick study" in capsys.readouterr().out


def test_figures_command_draws_the_selected_figures(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    argv = ["figures", "--only", "approximation,mixed", "--quick", "--out", "figs"]
    assert main(argv) == 0
    assert sorted(p.name for p in (tmp_path / "figs").iterdir()) == [
        "approximation.pdf",
        "approximation.png",
        "mixed.pdf",
        "mixed.png",
    ]
    assert "mixed (simulated (quick))" in capsys.readouterr().out


def test_animate_writes_one_frame_per_step(tmp_path, capsys):
    sd.simulate(sources.MIXED, steps=3, seed=0).save(tmp_path / "run")
    assert main(["animate", str(tmp_path / "run"), "--out", str(tmp_path / "x.avi")]) == 2
    assert "must be .gif or .mp4" in capsys.readouterr().err
    gif = tmp_path / "a.gif"
    assert main(["animate", str(tmp_path / "run"), "--out", str(gif)]) == 0
    with Image.open(gif) as im:
        assert im.n_frames == 4  # steps 0..3
        assert im.size == (round(FRAME[0] * FRAME_DPI), round(FRAME[1] * FRAME_DPI))


def test_per_robot_eps_is_written_and_drawn_per_robot():
    import matplotlib.pyplot as plt

    d = sd.load_scenario(sources.SENSING_SETTINGS[0]).to_dict()
    d["sensing_zones"][0]["eps"] = [0.1, 0.2]  # one ε per robot
    res = sd.simulate(sd.parse_scenario(d), steps=2, seed=0)
    assert plotting.eps_text(res.scenario.sensing_zones[0].eps) == "(0.1, 0.2)"
    assert plotting.eps_text([0.3, 0.3]) == "0.3"
    ax = plotting.plot_trajectories(res)
    assert any("(0.1, 0.2)" in t.get_text() for t in ax.texts)
    rax = plotting.plot_risk(res, metric=False)
    dotted = sorted(ln.get_ydata()[0] for ln in rax.lines if ln.get_linestyle() == ":")
    assert dotted == [0.1, 0.2]
    plt.close("all")
