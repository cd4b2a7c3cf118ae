"""Closed loops whose zones have non-Gaussian true sources: what is drawn and recorded."""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pytest

import scp_dzone as sd
from scp_dzone.loop import danger
from scp_dzone.maths import risk
from scp_dzone.maths.sources import Mixture, StudentT
from scp_dzone.reporting.result import frames_differ
from tests.conftest import make_scenario

COV = [[0.04, 0.01], [0.01, 0.02]]
T_ZONE = {
    "mean": [-1.0, 0.6],
    "cov": COV,
    "radius": 0.8,
    "eps": 0.2,
    "distribution": "student-t",
    "dof": 3.0,
}
GAUSS_ZONE = {"mean": [1.0, -0.7], "cov": COV, "radius": 0.5, "eps": 0.2}
MIX_JAMMER = {
    "distribution": "mixture",
    "weights": [0.6, 0.4],
    "means": [[0.2, 0.9], [0.5, 1.2]],
    "covs": [[[0.01, 0.0], [0.0, 0.02]], [[0.02, 0.0], [0.0, 0.01]]],
    "delta": 0.6,
    "eps": 0.3,
}


def scenario(**simulation):
    sc = make_scenario(
        robots={"start": [[-2.0, 0.0], [-1.5, -1.0]], "comm_range": 2.0},
        sensing_zones=[T_ZONE, GAUSS_ZONE],
        comm_zones=[MIX_JAMMER],
    )
    return sc.replace(simulation=dataclasses.replace(sc.simulation, **simulation))


@pytest.fixture(scope="module")
def run():
    return sd.simulate(scenario(danger="realised"), "paper-baseline", steps=6, source_seed=4)


def test_the_risk_frame_names_each_zones_law(run):
    law = run.risk.groupby("zone")["distribution"].unique().map(list).to_dict()
    assert law == {"sensing_0": ["student-t"], "sensing_1": ["gaussian"], "comm_0": ["mixture"]}


def test_recorded_probabilities_are_the_exact_ones_under_the_true_laws(run):
    sc = run.scenario
    t, jammer = sc.sensing_zones[0].source, sc.comm_zones[0].source
    assert isinstance(t, StudentT) and isinstance(jammer, Mixture)
    for k, rows in run.robots.groupby("step"):
        x = rows.sort_values("robot")[["x", "y"]].to_numpy()
        r = run.risk[run.risk["step"] == k].set_index(["zone", "robot"])["probability"]
        p_t = r.loc["sensing_0"].sort_index().to_numpy()
        assert np.allclose(p_t, t.disk_probability(x, 0.8), rtol=0, atol=1e-13)
        rad = 0.6 * risk.comm_radius(x, 2.0)
        p_jam = r.loc["comm_0"].sort_index().to_numpy()
        assert np.allclose(p_jam, jammer.disk_probability(x, rad), rtol=0, atol=1e-13)
        g = sc.sensing_zones[1]
        want = risk.sensing_probability(x, g.mean, g.cov, g.radius)
        # The recorder evaluates all steps in one batch, whose matrix products may round
        # the last bits differently from this one-step call (relative 2e-15 seen).
        np.testing.assert_allclose(r.loc["sensing_1"].sort_index().to_numpy(), want, rtol=1e-13)


def test_the_true_sources_follow_the_zones_laws(run):
    """The recorded events are those of the drawn sources; the Gaussian zone's draws are
    the ones it makes when every zone is Gaussian (its normals come first, in one call)."""
    sc = run.scenario
    X = run.robots.sort_values(["step", "robot"])[["x", "y"]].to_numpy().reshape(-1, sc.M, 2)
    src = danger.source_path(sc, 4, run.n_steps)
    cols = [f"inside_{z}" for z in danger.zone_names(sc)]
    inside = run.robots.sort_values(["step", "robot"])[cols].to_numpy().reshape(-1, sc.M, 3)
    assert np.array_equal(inside, danger.zone_events(sc, X, src))
    gaussian = {"distribution": "gaussian", "dof": None, "weights": None, "means": None}
    plain = sc.replace(
        sensing_zones=tuple(dataclasses.replace(z, **gaussian) for z in sc.sensing_zones),
        comm_zones=tuple(dataclasses.replace(z, **gaussian, covs=None) for z in sc.comm_zones),
    )
    for source in ("per-run", "per-step"):
        mixed = danger.source_path(sc, 4, 5, source=source)
        gauss = danger.source_path(plain, 4, 5, source=source)
        assert np.array_equal(mixed[:, 1], gauss[:, 1])
        assert not np.array_equal(mixed[:, 0], gauss[:, 0])  # the t's draw is scaled by √W
        assert not np.array_equal(mixed[:, 2], gauss[:, 2])  # the jammer's by its component


def test_rerun_of_a_saved_run_is_identical(run, tmp_path):
    run.save(tmp_path / "run", overwrite=True)
    again = sd.rerun(tmp_path / "run")
    assert frames_differ(sd.SimulationResult.load(tmp_path / "run"), again) == []


def test_a_run_folder_saved_before_the_laws_reruns_identically(tmp_path):
    """Its risk.parquet has no ``distribution`` column: loaded, its zones are Gaussian."""
    sc = make_scenario(sensing_zones=[GAUSS_ZONE, {**GAUSS_ZONE, "mean": T_ZONE["mean"]}])
    sc = sc.replace(simulation=dataclasses.replace(sc.simulation, danger="observe"))
    first = sd.simulate(sc, "paper-baseline", steps=3)
    first.save(tmp_path / "old", overwrite=True)
    path = tmp_path / "old" / "risk.parquet"
    pd.read_parquet(path).drop(columns="distribution").to_parquet(path)
    loaded = sd.SimulationResult.load(tmp_path / "old")
    assert list(loaded.risk.columns) == list(first.risk.columns)
    assert frames_differ(loaded, sd.rerun(tmp_path / "old")) == []
