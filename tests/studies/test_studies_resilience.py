"""`resilience`: its cells against direct realised runs, its pooling, its figure."""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pytest
from scipy.stats import binomtest, ttest_1samp

import scp_dzone as sd
from scp_dzone.errors import SettingsError
from scp_dzone.paper_figures import resilience as figure
from scp_dzone.studies import resilience
from scp_dzone.studies.runner import Backend, run_study
from tests.paper_figures.helpers import assert_image

GRID = {
    "scenario": ("paper-mixed",),
    "formulation": ("paper-baseline", "risk-neutral"),
    "failure_aware": (False, True),
    "eps": (0.3,),
    "source": ("per-step",),
    "steps": (6,),
    "source_seed": (0, 1, 2),
}


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("resilience")
    run = run_study(resilience.STUDY, quick=True, out=out, overrides=GRID, backend=Backend(jobs=1))
    assert run.ok, run.tables.get("failed cells")
    return run


def test_full_grid_has_the_documented_axes_and_bad_cells_are_refused():
    axes = resilience.STUDY.axes(False)  # the full grid's 10 000 cells are not expanded here
    assert set(axes["formulation"]) == {
        "paper-baseline",
        "exact-integral",
        "multi-step",
        "risk-neutral",
        "deterministic",
    }
    assert {"paper-sensing-1", "paper-comm-1", "paper-mixed"} <= set(axes["scenario"])
    assert len(axes["source_seed"]) >= 200 and len(axes["eps"]) >= 2
    with pytest.raises(SettingsError, match="eps"):
        resilience.STUDY.grid(quick=True, overrides={"eps": (1.5,)})
    with pytest.raises(SettingsError, match="source"):
        resilience.STUDY.grid(quick=True, overrides={"source": ("sometimes",)})
    with pytest.raises(SettingsError, match="source_seed"):
        resilience.STUDY.grid(quick=True, overrides={"source_seed": (-1,)})


def test_cells_are_the_realised_runs(study):
    """Each row's hits, first failure and RMSE after it recomputed from a direct run."""
    res = study.results
    assert len(res) == 12 and res["hits_sensing"].sum() > 0  # the grid does get hit
    for row in res.itertuples():
        aware = bool(pd.notna(row.failure_aware) and row.failure_aware)
        sc = sd.load_scenario(row.scenario)
        sc = sc.replace(
            simulation=dataclasses.replace(sc.simulation, danger="realised", source=row.source),
            sensing_zones=tuple(dataclasses.replace(z, eps=0.3) for z in sc.sensing_zones),
            comm_zones=tuple(dataclasses.replace(z, eps=0.3) for z in sc.comm_zones),
        )
        run = sd.simulate(
            sc, row.formulation, steps=row.steps, source_seed=row.source_seed, failure_aware=aware
        )
        assert ("group" in run.robots) == aware
        r = run.robots[run.robots["step"] > 0]
        assert row.robot_steps == len(r) == 6 * sc.M
        sensing = r[["inside_sensing_0", "inside_sensing_1"]].any(axis=1).sum()
        assert row.hits_sensing == sensing and row.hits_comm == r["inside_comm_0"].sum()
        first = run.first_failure_step
        assert row.any_failure == (first is not None)
        assert (
            np.isnan(row.first_failure_step) and first is None
        ) or row.first_failure_step == first
        assert row.mean_trace == pytest.approx(run.mean_trace, rel=1e-12)
        if first is not None:
            after = run.steps[run.steps["step"] >= max(first, 1)]["trace"].mean()
            assert row.trace_after_failure == pytest.approx(after, rel=1e-12)


def test_unaware_cells_keep_the_key_they_had_before_the_axis():
    _, cells = resilience.STUDY.grid(quick=True, overrides=GRID)
    plain = [c for c in cells if "failure_aware" not in c]
    assert len(plain) == sum(c.get("failure_aware") is True for c in cells) == len(cells) // 2
    before = {"scenario", "formulation", "eps", "source", "steps", "seed", "source_seed"}
    assert all(set(c) == before for c in plain)


def test_aware_runs_are_paired_with_their_unaware_twins(study):
    """The paired differences aware − unaware of the runs with a failure, and their t-interval."""
    res, t = study.results, study.tables["aware_vs_unaware"]
    assert tuple(t.columns) == resilience.AWARE_COLUMNS
    for row in t.itertuples():
        sel = res[res["formulation"] == row.formulation]
        aware = sel["failure_aware"].fillna(False).astype(bool)
        a = sel[aware].set_index("source_seed").sort_index()
        u = sel[~aware].set_index("source_seed").sort_index()
        # One run up to the first failure: the same first failure in both.
        np.testing.assert_array_equal(a["first_failure_step"], u["first_failure_step"])
        hit = a["any_failure"].astype(bool)
        assert row.pairs == 3 and row.failed_pairs == hit.sum()
        d = (a["rmse_after_failure"] - u["rmse_after_failure"])[hit]
        assert row.rmse_after_diff == pytest.approx(d.mean(), rel=1e-12)
        if len(d) > 1:
            ci = ttest_1samp(d, 0.0).confidence_interval(0.95)
            assert (row.rmse_diff_low, row.rmse_diff_high) == pytest.approx((ci.low, ci.high))


def test_table_pools_the_draws_with_an_exact_binomial_interval(study):
    t = study.tables["resilience"]
    assert tuple(t.columns) == figure.COLUMNS
    res = study.results
    for row in t.itertuples():
        aware = res["failure_aware"].fillna(False).astype(bool) == row.failure_aware
        sel = res[(res["formulation"] == row.formulation) & aware]
        assert row.draws == 3 and row.robot_steps == sel["robot_steps"].sum()
        assert row.hits == sel[f"hits_{row.kind}"].sum()
        assert row.frequency == row.hits / row.robot_steps
        ci = binomtest(int(row.hits), int(row.robot_steps)).proportion_ci(0.95, method="exact")
        assert (row.ci_low, row.ci_high) == pytest.approx((ci.low, ci.high), abs=1e-12)
        assert row.share_any_failure == sel["any_failure"].mean()


def test_clopper_pearson_ends():
    lo, hi = resilience.clopper_pearson(np.array([0, 10]), np.array([10, 10]))
    assert lo[0] == 0.0 and hi[1] == 1.0 and 0 < hi[0] < 1 and 0 < lo[1] < 1


def test_figure_draws_the_table_and_refuses_a_frame_without_its_columns(study, tmp_path):
    res = study.results
    failed = res.iloc[:1].assign(error="solver crashed")  # a failed cell is left out
    frame = pd.concat([res.assign(error=""), failed], ignore_index=True)
    d = figure.data(frame)
    assert tuple(d.columns) == figure.COLUMNS and (d["draws"] == 3).all()
    assert set(d["failure_aware"]) == {False, True}
    paths = figure.make(tmp_path, frame)
    kinds = d["kind"].nunique()
    assert_image(paths[0], (figure.PANEL[0] * (kinds + 1), figure.PANEL[1]))
    with pytest.raises(SettingsError, match="robot_steps"):
        figure.data(res.drop(columns=["robot_steps"]))
