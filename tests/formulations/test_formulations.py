"""Every registered formulation against the contract: parametrised, not copied.

DPP and built once; risk-aware ⇒ exact risk ≤ the ε it promises at every accepted iterate
on the binding-instance generator, started inside the formulation's own rows; the
equivalences where two problems coincide; agreement with ``reference-nlp`` where their
problems coincide; the two baselines on the command line. Every expectation comes from the
class (``risk_aware``, ``promise()``); the contract checks of :mod:`scp_dzone.testing.checks`
run over every registered formulation in ``test_contract_checks.py``.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import scp_dzone as sd
from scp_dzone.cli import main
from scp_dzone.loop.planner import paper_objective
from scp_dzone.problem.formulation import Formulation
from scp_dzone.problem.registry import formulation_class
from scp_dzone.problem.restriction import row_layout
from scp_dzone.testing.instances import (
    OK,
    bench_scenario,
    exact_risk_excess,
    feasible_instances,
    feasible_states,
    identity_covariances,
    make_scenario,
)
from tests.tolerances import (
    CLARABEL_ROW_VIOLATION,
    RISK_TOL,
    active_margin_bound,
    tightened_scp,
)

NAMES = sd.formulation_names()
#: Solved by SCP: the formulations that linearise (reference-nlp's engine is IPOPT).
SCP_NAMES = [n for n in NAMES if formulation_class(n).linearize is not Formulation.linearize]
RISK_AWARE = [n for n in NAMES if formulation_class(n).risk_aware]
#: IPOPT's tol (1e-10) and the SCP's tol_decrease (1e-7 relative) are both far below the
#: 0.1 % asked for; the SCP ends within its trust-region tolerance of a KKT point.
AGREE = 1e-3
TARGET = [{"start": [0.0, 0.0], "motion": "constant-velocity", "velocity": [0.0, 0.0]}]
ZONE = {"mean": [0.0, 0.0], "cov": [[0.1, 0.0], [0.0, 0.1]], "radius": 0.5, "eps": 0.2}


def _casadi_or_skip(name: str) -> None:
    if name == "reference-nlp":
        pytest.importorskip("casadi")


def test_registry_holds_the_baselines_and_declares_risk_awareness():
    assert {"paper-baseline", "multi-step", "exact-integral", "reference-nlp"} <= set(NAMES)
    assert {"risk-neutral", "deterministic"} <= set(NAMES)
    for name in NAMES:  # one kind of object: every entry is a Formulation
        assert issubclass(formulation_class(name), Formulation)
        assert isinstance(formulation_class(name).risk_aware, bool)


@pytest.mark.parametrize("name", SCP_NAMES)
def test_model_is_dpp_and_built_once(name, monkeypatch):
    cls = formulation_class(name)
    builds = []
    original = cls.build
    monkeypatch.setattr(cls, "build", lambda self, sc: builds.append(1) or original(self, sc))
    sc = bench_scenario()
    planner = sd.Planner(sc, formulation=name)
    model = planner.model
    assert model.problem.is_dpp()
    promise = planner.formulation.promise()  # start inside its own rows
    for x, z, P in feasible_states(sc, 2, rows=None if promise is None else promise.rows):
        assert planner.plan(x, z, P).status in OK
    assert planner.model is model and len(builds) == 1


def _accepted_positions(planner, step, state):
    """Positions of every stage at the start and every accepted iterate of the plan."""
    form = planner.formulation
    path = step.scp.path or [step.scp.iterate]
    return [form.path(state, it) for it in path]


@pytest.mark.parametrize("name", RISK_AWARE)
@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_risk_aware_keeps_exact_risk_below_eps(name, data):
    """From a start inside the formulation's own rows: every accepted iterate it reports
    feasible and the executed step have exact P ≤ the ε its promise enforces."""
    _casadi_or_skip(name)
    sc, z_hat, P = data.draw(feasible_instances(name), label="instance")
    planner = sd.Planner(sc, formulation=name)
    form = planner.formulation
    promise = getattr(form, "promise", lambda: None)()  # None: the scenario's own ε
    step = planner.plan(sc.robots.start, z_hat, P)
    assert step.status in (*OK, "fallback-baseline")
    assert exact_risk_excess(sc, step.x_next, promise) <= RISK_TOL
    state = sd.StepState.from_arrays(sc, sc.robots.start, z_hat, P)
    for it in step.scp.path:
        if form.evaluate(state, it).total_violation == 0:
            for x in form.path(state, it):
                assert exact_risk_excess(sc, x, promise) <= RISK_TOL


EQUIVALENT = [
    # (formulation, settings, the formulation it must reproduce, its settings)
    ("multi-step", {"horizon": 1}, "paper-baseline", {}),
    ("exact-integral", {}, "paper-baseline", {}),
    ("risk-neutral", {}, "paper-baseline", {}),
    ("deterministic", {}, "paper-baseline", {}),
]


@pytest.mark.parametrize(("name", "kw", "other", "other_kw"), EQUIVALENT)
def test_equivalences_where_the_problems_coincide(name, kw, other, other_kw):
    """H = 1 is the one-step problem; without zones every formulation is the paper's
    objective alone; with every ε = ½ (Φ⁻¹(½) = 0) the chance rows are the nominal rows."""
    sc = bench_scenario()
    if name in ("risk-neutral", "exact-integral"):
        d = {"robots": {"start": sc.robots.start.tolist(), "u_max": 0.3}}
        d["targets"] = [
            {"start": t.start.tolist(), "motion": "constant-velocity", "velocity": [0.0, 0.0]}
            for t in sc.targets
        ]
        sc = make_scenario(**d)
    elif name == "deterministic":
        sc = _half_eps(sc)
    a, b = sd.Planner(sc, formulation=name, **kw), sd.Planner(sc, formulation=other, **other_kw)
    for x, z, P in feasible_states(sc, 3):
        sa, sb = a.plan(x, z, P), b.plan(x, z, P)
        assert sa.status == sb.status and sa.status in OK
        # the same convex models from the same iterates: the same SCP path
        np.testing.assert_allclose(sa.u, sb.u, atol=1e-6)
        assert sa.objective == pytest.approx(sb.objective, rel=1e-9)


def _half_eps(sc):
    """The bench scenario with every ε = ½."""
    zones = [
        {"mean": z.mean.tolist(), "cov": z.cov.tolist(), "radius": z.radius, "eps": 0.5}
        for z in sc.sensing_zones
    ]
    comm = [
        {"mean": z.mean.tolist(), "cov": z.cov.tolist(), "delta": z.delta, "eps": 0.5}
        for z in sc.comm_zones
    ]
    return make_scenario(
        robots={"start": sc.robots.start.tolist(), "u_max": 0.3, "comm_range": 1.2},
        targets=[
            {"start": t.start.tolist(), "motion": "constant-velocity", "velocity": [0.0, 0.0]}
            for t in sc.targets
        ],
        sensing_zones=zones,
        comm_zones=comm,
    )


@pytest.mark.parametrize("name", SCP_NAMES)
def test_agrees_with_reference_nlp_where_no_constraint_is_active(name):
    """paper-sensing-1's start: no danger row is active, so every formulation solves the
    NLP reference-nlp solves (multi-step at H = 1)."""
    pytest.importorskip("casadi")
    sc = sd.load_scenario("paper-sensing-1")
    args = (sc.robots.start, sc.target_positions(0), identity_covariances(sc.N))
    ref = sd.Planner(sc, formulation="reference-nlp").plan(*args)
    kw = {"horizon": 1} if name == "multi-step" else {}
    step = sd.Planner(sc, formulation=name, **kw).plan(*args)
    assert ref.status == step.status == "optimal" and step.violation == 0
    assert step.objective == pytest.approx(ref.objective, rel=AGREE)


def test_risk_neutral_is_the_unconstrained_optimum_and_enters_the_zone():
    """Next to a zone holding the target: risk-neutral equals IPOPT on the problem without
    the zone (within 0.1 %), beats every risk-aware plan, and its step is not chance-safe."""
    pytest.importorskip("casadi")
    zone = {"robots": {"start": [[-0.7, 0.05]]}, "targets": TARGET}
    with_zone = make_scenario(sensing_zones=[ZONE], **zone)
    without = make_scenario(**zone)
    args = (with_zone.robots.start, with_zone.target_positions(0), identity_covariances(1))
    neutral = sd.Planner(with_zone, formulation="risk-neutral").plan(*args)
    ref = sd.Planner(without, formulation="reference-nlp").plan(*args)
    assert neutral.status == ref.status == "optimal"
    assert neutral.objective == pytest.approx(ref.objective, rel=AGREE)
    for name in RISK_AWARE:
        assert sd.Planner(with_zone, formulation=name).plan(*args).objective >= neutral.objective
    assert exact_risk_excess(with_zone, neutral.x_next) > 0.05


def test_risk_neutral_is_the_baseline_with_no_danger_rows():
    """risk-neutral has no danger rows (its model has no DangerRows block, its violations
    are the guards' only) and plans what paper-baseline plans on the same scenario without
    its zones: the baseline's objective model with no rows, to rounding."""
    d = bench_scenario().to_dict()
    d["robots"]["min_separation"] = 0.3  # a guard, which risk-neutral keeps
    with_zones = sd.parse_scenario(d)
    without = with_zones.replace(sensing_zones=(), comm_zones=())
    assert row_layout(with_zones).n > 0 and row_layout(without).n == 0
    for kw in ({}, {"effort": "squared"}, {"surrogate": "information"}):
        neutral = sd.Planner(with_zones, formulation="risk-neutral", **kw)
        base = sd.Planner(without, formulation="paper-baseline", **kw)
        assert neutral.formulation.layout.n == 0 and base.formulation.layout.n == 0
        assert "DangerRows" not in {type(b).__name__ for b in neutral.model.blocks}
        # the guards' slacks only: one per pair of the three robots
        assert neutral.model.slack.size == base.model.slack.size == 3
        for x, z, P in feasible_states(with_zones, 4):
            a, b = neutral.plan(x, z, P), base.plan(x, z, P)
            assert a.status == b.status
            np.testing.assert_allclose(a.u, b.u, rtol=0, atol=1e-9)
            assert a.objective == pytest.approx(b.objective, rel=1e-9, abs=0)
            assert a.scp.evaluation.violation.size == b.scp.evaluation.violation.size


def test_deterministic_keeps_the_nominal_radius_and_ignores_sigma():
    """The nominal zone only: the step stops on ‖μ − x‖ = r (the constraint binds), where
    the exact risk exceeds ε, whatever Σ; reference-nlp on the same zone with ε = ½ (γ = 0,
    the nominal constraint) agrees."""
    zone = dict(ZONE, radius=0.6)
    where = {"robots": {"start": [[-0.7, 0.05]]}, "targets": TARGET}
    sc = make_scenario(sensing_zones=[zone], **where)
    args = (sc.robots.start, sc.target_positions(0), identity_covariances(1))
    tight = tightened_scp()  # the nominal row binds: resolve where the SCP stops on it
    step = sd.Planner(sc, formulation="deterministic", **tight).plan(*args)
    assert step.status == "optimal"
    # On the boundary up to what the stopping rule leaves unused (tests/tolerances.py): the
    # objective's slope along the zone's normal prices the margin.
    state = sd.StepState.from_arrays(sc, *args)
    v = step.x_next[0] - np.asarray(zone["mean"])
    n, e = v / np.linalg.norm(v), 1e-6
    df = paper_objective(sc, state, step.u + e * n) - paper_objective(sc, state, step.u - e * n)
    bound = active_margin_bound(
        step.objective, df / (2 * e * sc.dt), np.sqrt(2) * sc.dt, sd.SCPSettings(**tight)
    )
    assert -CLARABEL_ROW_VIOLATION <= np.linalg.norm(v) - 0.6 <= bound
    assert exact_risk_excess(sc, step.x_next) > 0.05
    wider = make_scenario(sensing_zones=[dict(zone, cov=[[0.5, 0.0], [0.0, 0.5]])], **where)
    np.testing.assert_allclose(  # Σ enters nowhere: the same computation
        sd.Planner(wider, formulation="deterministic", **tight).plan(*args).u, step.u, atol=1e-9
    )
    pytest.importorskip("casadi")
    nominal = make_scenario(sensing_zones=[dict(zone, eps=0.5)], **where)
    ref = sd.Planner(nominal, formulation="reference-nlp").plan(*args)
    assert step.objective == pytest.approx(ref.objective, rel=AGREE)


@pytest.mark.parametrize("name", ["risk-neutral", "deterministic"])
def test_baselines_run_from_the_command_line(name, tmp_path, capsys):
    out = tmp_path / name
    args = ["run", "paper-comm-1", "--steps", "2", "--formulation", name]
    code = main([*args, "--out", str(out), "--no-figure"])
    assert code == 0
    assert (out / "steps.parquet").exists()
    assert name in capsys.readouterr().out
