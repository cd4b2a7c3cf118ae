"""The paper's qualitative claims as numbers, from quick runs of the simulation studies."""

from __future__ import annotations

import pandas as pd
import pytest
from scp_dzone.studies.compare import FORMULATIONS, TRADEOFF
from scp_dzone.studies.paper import COMM, SENSING
from scp_dzone.studies.runner import Backend, run_study

RISK_AWARE = ("paper-baseline", "exact-integral", "multi-step-H3", "information")
BASELINES = ("risk-neutral", "deterministic")


def _run(study, tmp_path_factory, **overrides) -> pd.DataFrame:
    out = tmp_path_factory.mktemp(study.name)
    run = run_study(study, quick=True, out=out, overrides=overrides, backend=Backend(jobs=1))
    assert run.ok, run.tables.get("failed cells")
    return run.results


@pytest.fixture(scope="module")
def sensing(tmp_path_factory):
    return _run(SENSING, tmp_path_factory).set_index(["scenario", "seed"])


@pytest.fixture(scope="module")
def comm(tmp_path_factory):
    return _run(COMM, tmp_path_factory).set_index(["scenario", "seed"])


@pytest.fixture(scope="module")
def formulations(tmp_path_factory):
    return _run(FORMULATIONS, tmp_path_factory, variant=(*RISK_AWARE, *BASELINES))


def test_exact_risk_stays_below_eps_at_every_step(sensing, comm, formulations):
    # steps_over counts steps where some robot's exact P > ε + 1e-9 (P accurate to 1e-10).
    for df, kind in ((sensing, "sensing"), (comm, "comm")):
        assert (df["steps_over"] == 0).all(), df[["steps_over", f"max_p_{kind}"]]
        assert (df[f"max_p_{kind}"] <= df[f"eps_{kind}"] + 1e-9).all()
        assert (df["share_safe"] == 1.0).all()
    aware = formulations[formulations["variant"].isin(RISK_AWARE)]
    assert (aware["steps_over"] == 0).all()
    assert (aware["max_risk_ratio"] <= 1 + 1e-9).all()


def test_the_runs_come_close_enough_to_the_zone_to_make_the_claims_bind(sensing, comm):
    # Without this the risk claims above would hold trivially, far from every zone.
    assert (sensing["max_p_sensing"] >= 0.5 * sensing["eps_sensing"]).all()
    assert (comm["max_p_comm"] >= 0.5 * comm["eps_comm"]).all()


@pytest.mark.parametrize("kind", ["sensing", "comm"])
def test_larger_sigma_keeps_robots_farther_and_smaller_eps_too(sensing, comm, kind):
    df = sensing if kind == "sensing" else comm
    d = df[f"min_dist_{kind}"].unstack("scenario")  # seeds × settings
    base, big_sigma, small_eps = (f"paper-{kind}-{i}" for i in (1, 2, 3))
    assert (d[big_sigma] > d[base]).all(), d
    assert (d[small_eps] > d[base]).all(), d


def test_larger_sigma_costs_tracking_accuracy_in_the_sensing_settings(sensing):
    tr = sensing["mean_trace"].unstack("scenario")
    assert (tr["paper-sensing-2"] > tr["paper-sensing-1"]).all(), tr


_GREEDY = pytest.mark.xfail(
    strict=True,
    reason="measured in quick mode: closed-loop mean trace 0.060546 (exact-integral) against "
    "0.060541 (baseline), +8e-5 relative; the per-step guarantee (never a worse one-step "
    "objective from the same state) does not carry over a greedy closed loop",
)


@pytest.mark.parametrize(
    "scenario", ["paper-sensing-1", "paper-mixed", pytest.param("paper-comm-1", marks=_GREEDY)]
)
def test_exact_integral_tracks_no_worse_than_the_baseline(formulations, scenario):
    df = formulations[formulations["scenario"] == scenario].set_index(["seed", "variant"])
    tr = df["mean_trace"].unstack("variant")
    # The claim is about the price of the half-space approximation: check it binds.
    assert (df["max_risk_ratio"].unstack("variant")["paper-baseline"] >= 0.5).all()
    # exact-integral starts each step from the baseline's solution and only accepts a lower
    # true objective; 1e-6 relative covers the SCP stopping tolerances in force.
    assert (tr["exact-integral"] <= tr["paper-baseline"] * (1 + 1e-6)).all(), tr


def test_tradeoff_smaller_eps_keeps_robots_farther_from_the_jammer(tmp_path_factory):
    res = _run(TRADEOFF, tmp_path_factory, scenario=("paper-comm-1",),
               formulation=("paper-baseline", "exact-integral"))  # fmt: skip
    assert (res["steps_over"] == 0).all()
    d = res.pivot_table(index="formulation", columns="eps", values="min_dist_comm")
    assert (d[0.05] > d[0.3]).all(), d


def test_risk_neutral_tracks_at_least_as_well_as_every_risk_aware_variant(formulations):
    tr = formulations.pivot_table(index=["scenario", "seed"], columns="variant",
                                  values="mean_trace")  # fmt: skip
    # Without danger constraints each step minimises the same objective over a superset;
    # 1e-6 relative covers the SCP stopping tolerances in force.
    for v in RISK_AWARE:
        assert (tr["risk-neutral"] <= tr[v] * (1 + 1e-6)).all(), tr[["risk-neutral", v]]


def test_the_baselines_exceed_eps_where_risk_aware_variants_do_not(formulations):
    for v in BASELINES:
        sel = formulations[formulations["variant"] == v]
        assert (sel["steps_over"] > 0).all(), sel[["scenario", "steps_over"]]


def test_risk_neutral_exceeds_eps_somewhere_in_the_sensing_settings(tmp_path_factory):
    res = _run(SENSING, tmp_path_factory, formulation=("risk-neutral",))
    assert (res["steps_over"] > 0).any()
    assert (res["max_p_sensing"] > res["eps_sensing"]).any()
