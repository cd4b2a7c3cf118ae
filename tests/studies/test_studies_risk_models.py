"""Study ``risk-models`` and its figure: truths of the same moments, promises judged right."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

import scp_dzone as sd
from scp_dzone.paper_figures import risk_models as figure
from scp_dzone.studies import Backend, get_study, run_study
from scp_dzone.studies.risk_models import TRUTHS, with_truth


@pytest.mark.parametrize("truth", TRUTHS)
def test_every_truth_keeps_the_zones_mean_and_covariance(truth):
    sc = sd.load_scenario("paper-mixed")
    true = with_truth(sc, truth)
    for a, b in zip(
        (*sc.sensing_zones, *sc.comm_zones), (*true.sensing_zones, *true.comm_zones), strict=True
    ):
        assert b.source.name == truth
        np.testing.assert_allclose(b.source.mean, a.mean, atol=1e-12)
        np.testing.assert_allclose(b.source.cov, a.cov, atol=1e-12)


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    grid = {
        "scenario": ("paper-mixed",),
        "formulation": ("paper-baseline", "bonferroni", "risk-neutral"),
        "truth": ("gaussian", "student-t"),
        "steps": (3,),
    }
    out = tmp_path_factory.mktemp("risk-models")
    study = get_study("risk-models")
    return run_study(study, quick=True, overrides=grid, out=out, backend=Backend(jobs=1))


def test_the_table_judges_each_promise_as_the_formulation_states_it(small):
    assert small.ok
    t = small.tables["risk-models"]
    assert set(t["formulation"]) == {"paper-baseline", "bonferroni", "risk-neutral"}
    promise = t.set_index("formulation")["promise"]
    assert (promise["bonferroni"] == "joint").all() and (
        promise["paper-baseline"] == "per zone"
    ).all()
    # kept ⇔ the worst ratio is within the promise (the engine's tolerance on a ratio ≤ 1).
    assert (t["kept"] == (t["max_p_over_eps"] <= 1 + 1e-6)).all()
    paper = t[t["formulation"] == "paper-baseline"]
    np.testing.assert_allclose(paper["trace_vs_paper"], 1.0)
    kept = small.tables["promise-kept"]
    assert list(kept["formulation"]) == ["paper-baseline", "bonferroni", "risk-neutral"]


def test_the_figure_reads_the_study(small, tmp_path):
    frame = figure.data(small.results)
    assert list(frame.columns) == list(figure.COLUMNS)
    worst = small.results.groupby(["formulation", "truth"])["max_p_over_eps"].max()
    got = frame.groupby(["formulation", "truth"])["worst_ratio"].max()
    pd.testing.assert_series_equal(got.sort_index(), worst.sort_index(), check_names=False)
    paths = figure.make(tmp_path, small.results)
    assert {p.suffix for p in paths} == {".png", ".pdf"} and all(p.stat().st_size for p in paths)
