"""The study figures (tightness, tradeoff, formulations) on small frames of their contracts.

The frames come from :mod:`tests.paper_figures.helpers`; the tightness cases hold real exact and
half-space probabilities, so the heat-map cells are checked against the mathematics
(the tangent bound never falls below the exact probability) as well as against an
independent aggregation of the input.
"""

from __future__ import annotations

import numpy as np
import pytest

from scp_dzone.cli import main
from scp_dzone.errors import SettingsError
from scp_dzone.paper_figures import formulations, sources, tightness, tradeoff
from tests.paper_figures.helpers import (
    assert_image,
    formulations_frame,
    tightness_frame,
    tradeoff_frame,
)


def test_tightness_cells_are_medians_of_the_isotropic_sensing_cases(tmp_path):
    frame = tightness_frame()
    d = tightness.data(frame)
    assert tuple(d.columns) == tightness.COLUMNS
    ratio, clr = d[d["panel"] == "ratio"], d[d["panel"] == "extra_clearance"]
    # The tangent half-space contains the disk: bound / exact ≥ 1 in every cell, and the
    # half-space boundary is never inside the exact one.
    assert np.all(ratio["value"] >= 1.0 - 1e-12)
    assert np.all(clr["value"] >= -1e-9)
    iso = frame[(frame["kind"] == "sensing") & (frame["cov_xy"] == 0)]
    iso = iso[iso["cov_xx"] == iso["cov_yy"]]
    ok = iso[iso["p_exact"] > tightness.P_FLOOR]
    want = (
        (ok["p_halfspace"] / ok["p_exact"])
        .groupby([np.sqrt(ok["cov_xx"]), ok["distance"] / ok["radius"]])
        .median()
    )
    got = ratio.set_index(["sigma", "key"])["value"]
    np.testing.assert_allclose(got.sort_index().to_numpy(), want.sort_index().to_numpy())
    # Only the isotropic sensing rows are aggregated (the anisotropic and comm rows are not).
    assert clr["cases"].sum() == len(iso)
    # A wider source makes the half-space demand more extra clearance (at each ε).
    for _, g in clr.groupby("key"):
        assert np.all(np.diff(g.sort_values("sigma")["value"]) > 0)
    paths = tightness.make(tmp_path, frame)
    assert_image(paths[0], tightness.FIGSIZE)


def test_tightness_rejects_a_frame_without_the_contract_columns():
    with pytest.raises(SettingsError, match="clearance_exact"):
        tightness.data(tightness_frame().drop(columns=["clearance_exact"]))


def test_tradeoff_aggregates_seeds_and_drops_failed_cells(tmp_path):
    frame = tradeoff_frame()
    d = tradeoff.data(frame)
    assert tuple(d.columns) == tradeoff.COLUMNS
    ok = frame[frame["error"] == ""]
    assert len(d) == len(ok) / 2 and np.all(d["seeds"] == 2)  # the failed cell is left out
    keys = [tradeoff.SCENARIO, tradeoff.FORMULATION, tradeoff.SIGMA2, tradeoff.EPS]
    risk_ = ok[list(tradeoff.RISK_BY_KIND)].max(axis=1)  # each cell has one kind
    g = ok.assign(risk=risk_).groupby(keys)
    got = d.set_index(keys).sort_index()
    np.testing.assert_allclose(got[tradeoff.TRACE], g[tradeoff.TRACE].mean().sort_index())
    np.testing.assert_allclose(got[tradeoff.RISK], g["risk"].max().sort_index())
    paths = tradeoff.make(tmp_path, frame)
    with_two_panels = (2 * tradeoff.PANEL[0], tradeoff.PANEL[1])
    assert_image(paths[0], with_two_panels)
    with pytest.raises(SettingsError, match="max_p_sensing"):
        tradeoff.data(frame.drop(columns=list(tradeoff.RISK_BY_KIND)))


def test_formulations_bars_span_the_seeds(tmp_path):
    frame = formulations_frame()
    d = formulations.data(frame)
    assert tuple(d.columns) == formulations.COLUMNS
    assert set(d["metric"]) == set(formulations.METRICS)
    assert np.all((d["low"] <= d["mean"] + 1e-12) & (d["mean"] <= d["high"] + 1e-12))
    trace = d[d["metric"] == "mean_trace"].set_index(["scenario", "formulation"])["mean"]
    assert "multi-step-H3" in set(d["formulation"])  # the bars are the variants
    want = frame.groupby(["scenario", "variant"])["mean_trace"].mean()
    np.testing.assert_allclose(trace.sort_index(), want.sort_index().to_numpy())
    paths = formulations.make(tmp_path, frame)
    assert_image(paths[0], formulations.FIGSIZE)


def test_study_figures_read_results_parquet_from_the_cli(tmp_path, capsys):
    root = tmp_path / "studies"
    (root / "tightness-quick").mkdir(parents=True)
    tightness_frame().to_parquet(root / "tightness-quick" / "results.parquet")
    assert sources.study_file("tightness", root, quick=True).parent.name == "tightness-quick"
    argv = ["figures", "--only", "tightness", "--results", str(root), "--out", str(tmp_path)]
    assert main([*argv, "--quick"]) == 0
    assert (tmp_path / "tightness.png").is_file()
    assert "study" in capsys.readouterr().out
    # A study figure asked for by name needs its results: one line, exit 2.
    assert main(["figures", "--only", "tradeoff", "--results", str(root)]) == 2
    assert "tradeoff/results.parquet" in capsys.readouterr().err
