"""The paper's qualitative claims as numbers, from quick runs of the simulation studies."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

import scp_dzone as sd
from scp_dzone.studies.compare import FORMULATIONS, TRADEOFF
from scp_dzone.studies.paper import COMM, SENSING
from scp_dzone.studies.runner import Backend, run_study
from tests.tolerances import scp_value_tol

RISK_AWARE = ("paper-baseline", "exact-integral", "multi-step-H3", "information")
ONE_STEP_PLANNERS = {
    "paper-baseline": ("paper-baseline", {}),
    "exact-integral": ("exact-integral", {}),
    "information": ("paper-baseline", {"surrogate": "information"}),
}
RTOL, ATOL = scp_value_tol()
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


#: The closed-loop claims below compare mean traces of whole runs. Each step's guarantee
#: (exact-integral is never worse than the baseline from the same state, tested strictly in
#: test_exact_integral; risk-neutral optimises the same objective over a superset) does not
#: carry over a greedy closed loop: the runs visit different states, and the iterated EKF
#: evaluates the covariance at the updated estimate, not at the planner's prediction.
#: Measured in quick mode: cells up to 4e-3 (relative) on the wrong side of the claim. Each
#: cell is held to CLOSED_LOOP_TOL, and the mean over the cells to the claim itself.
CLOSED_LOOP_TOL = 1e-2


def test_exact_integral_tracks_no_worse_than_the_baseline(formulations):
    df = formulations.set_index(["scenario", "seed", "variant"])
    tr = df["mean_trace"].unstack("variant")
    # The claim is about the price of the half-space approximation: check it binds.
    assert (df["max_risk_ratio"].unstack("variant")["paper-baseline"] >= 0.5).all()
    assert (tr["exact-integral"] <= tr["paper-baseline"] * (1 + CLOSED_LOOP_TOL)).all(), tr
    assert tr["exact-integral"].mean() <= tr["paper-baseline"].mean(), tr


def test_tradeoff_smaller_eps_keeps_robots_farther_from_the_jammer(tmp_path_factory):
    res = _run(
        TRADEOFF,
        tmp_path_factory,
        scenario=("paper-comm-1",),
        formulation=("paper-baseline", "exact-integral"),
    )
    assert (res["steps_over"] == 0).all()
    d = res.pivot_table(index="formulation", columns="eps", values="min_dist_comm")
    assert (d[0.05] > d[0.3]).all(), d


def test_risk_neutral_plans_at_least_as_well_as_every_one_step_risk_aware_variant():
    """From the same states, risk-neutral's planned objective is no larger: it minimises the
    same one-step objective over a superset (the closed-loop realised traces are not so
    ordered: on paper-mixed the risk-aware runs realise up to 1.3 % lower mean trace, see
    CLOSED_LOOP_TOL, so the claim is checked where it is a claim, per planning step)."""
    sc = sd.load_scenario("paper-mixed")
    run = sd.simulate(sc, "paper-baseline", steps=24, seed=0)
    # Each against risk-neutral with the same trace model: the trace is non-convex, and the
    # two surrogates can end in different local optima (6 % apart at some of these states).
    pairs = {
        v: (sd.Planner(sc, f, **kw), sd.Planner(sc, "risk-neutral", **kw))
        for v, (f, kw) in ONE_STEP_PLANNERS.items()
    }
    compared = 0
    for k in range(0, 24, 3):
        x = run.robots[run.robots["step"] == k][["x", "y"]].to_numpy()
        tg = run.targets[run.targets["step"] == k]
        z_hat = tg[["x_hat", "y_hat"]].to_numpy()
        P = np.stack([[[a, b], [b, c]] for a, b, c in tg[["P_xx", "P_xy", "P_yy"]].to_numpy()])
        for v, (aware, neutral) in pairs.items():
            a, n = aware.plan(x, z_hat, P).objective, neutral.plan(x, z_hat, P).objective
            # Both SCP runs stop within their tolerances of a stationary point.
            assert n <= a * (1 + RTOL) + ATOL, (k, v, n, a)
            compared += n < a - 1e-6
    assert compared >= 1, "no state where the danger constraints cost anything"


def test_the_baselines_exceed_eps_where_risk_aware_variants_do_not(formulations):
    for v in BASELINES:
        sel = formulations[formulations["variant"] == v]
        assert (sel["steps_over"] > 0).all(), sel[["scenario", "steps_over"]]


def test_risk_neutral_exceeds_eps_somewhere_in_the_sensing_settings(tmp_path_factory):
    res = _run(SENSING, tmp_path_factory, formulation=("risk-neutral",))
    assert (res["steps_over"] > 0).any()
    assert (res["max_p_sensing"] > res["eps_sensing"]).any()
