"""`decentralised`: its quick grid, its cells against direct runs, its random teams."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

import scp_dzone as sd
from scp_dzone.errors import SettingsError
from scp_dzone.loop.planner import escape_control
from scp_dzone.studies import decentralised as study_mod
from scp_dzone.studies.decentralised import (
    CENTRALISED,
    POOL,
    STUDY,
    TEAM_SIZES,
    VARIANTS,
    reduce_decentralised,
    team_scenario,
)
from scp_dzone.studies.runner import Backend, run_study


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("decentralised")
    run = run_study(STUDY, quick=True, out=out, backend=Backend(jobs=1))
    assert run.ok, run.tables.get("failed cells")
    return run


def test_the_quick_grid_compares_every_variant_with_the_centralised_plan(quick):
    t = quick.tables["decentralised"]
    assert set(t["variant"]) == {CENTRALISED, VARIANTS[0], VARIANTS[4]}
    assert np.all(t.loc[t["variant"] == CENTRALISED, "trace_gap"] == 0.0)
    assert t["trace_gap"].notna().all() and (t["violations"] == 0).all()
    goals = quick.tables["goals"].set_index("measure")["value"]
    assert goals.filter(like="violations").iloc[0] == 0


def test_a_cell_is_the_direct_run(quick):
    res = quick.results
    row = res[(res["scenario"] == "team-6") & (res["variant"] == VARIANTS[4])].iloc[0]
    sc = team_scenario(6, seed=0, steps=4)
    run = sd.simulate(sc, "decentralised", steps=4, scheme="gauss-seidel", sweeps=2)
    assert row["mean_trace"] == pytest.approx(run.mean_trace, rel=1e-9)
    assert row["M"] == 6 and row["robot_ms"] == pytest.approx(row["team_ms"] / 6)


def test_the_full_grid_has_the_issues_axes_and_skips_the_centralised_giants():
    axes = STUDY.axes(False)
    assert {f"team-{M}" for M in TEAM_SIZES} <= set(axes["scenario"])
    assert set(VARIANTS) | {CENTRALISED, POOL} == set(axes["variant"])
    cells = study_mod._expand(axes)
    assert not [c for c in cells if c["scenario"] == "team-48" and c["variant"] == CENTRALISED]
    assert [c for c in cells if c["scenario"] == "team-24" and c["variant"] == CENTRALISED]
    with pytest.raises(SettingsError, match="scenario"):
        STUDY.grid(quick=True, overrides={"scenario": ("team-x",)})
    with pytest.raises(SettingsError, match="variant"):
        STUDY.grid(quick=True, overrides={"variant": ("decentralised:scheme=sor",)})


@pytest.mark.parametrize("M", [3, 12, 48])
def test_a_random_team_keeps_the_density_and_starts_outside_every_zone(M):
    sc = team_scenario(M, seed=1)
    assert sc.M == sc.N == M
    assert len(sc.sensing_zones) == round(2 * M / 3) and len(sc.comm_zones) == round(M / 3)
    side = np.ptp(np.concatenate([sc.robots.start, [z.mean for z in sc.sensing_zones]]), axis=0)
    assert np.all(side <= 6 * np.sqrt(M / 3) + 1e-9)
    assert not escape_control(sc, sc.robots.start)[1].any()
    assert sc == team_scenario(M, seed=1)


def test_the_growth_exponent_is_the_slope_in_log_log():
    rows = [
        {
            "scenario": f"team-{M}",
            "variant": v,
            "seed": 0,
            "steps": 5,
            "M": M,
            "N": M,
            "mean_trace": 1.0,
            "violations": 0,
            "elastic_steps": 0,
            "fallbacks": 0,
            "team_ms": 2.0 * M**1.5,
            "robot_ms": 2.0 * M**0.5,
            "run_s": 1.0,
        }
        for M in (6, 12, 48)
        for v in (CENTRALISED, VARIANTS[0])
    ]
    g = reduce_decentralised([pd.DataFrame(rows)])["growth in M"].set_index("variant")
    assert g.loc[VARIANTS[0], "exponent_team_ms"] == pytest.approx(1.5)
    assert g.loc[VARIANTS[0], "exponent_robot_ms"] == pytest.approx(0.5)
    assert g.loc[VARIANTS[0], "robot_ms_48_over_6"] == pytest.approx(np.sqrt(8))
