"""The formulation contract as checks that any formulation class can be run against.

Modelled on scikit-learn's ``check_estimator`` and ``parametrize_with_checks``. The
contract of :class:`~scp_dzone.problem.formulation.Formulation` (``docs/design.md``, "The
formulation contract") is stated here as checks: each builds planners
(:class:`~scp_dzone.loop.planner.Planner`) with the class, plans with them, and raises
:class:`AssertionError` saying what failed. With pytest::

    from scp_dzone.testing import parametrize_with_checks

    @parametrize_with_checks([MyFormulation])
    def test_contract(formulation, check):
        check(formulation)

and without it, :func:`check_formulation` runs every check and raises one
:class:`AssertionError` naming each check that failed and why.

Every expectation comes from the class itself, never from its name: its ``name``,
``Settings`` (a ``horizon`` setting is checked at H = 1 and at its default),
``risk_aware``, the risk model its rows carry and the rows its ``promise()`` returns. The
checks, in order (:func:`formulation_checks`):

* ``settings`` (:func:`check_settings`): a non-empty ``name``; ``Settings`` a keyword-only
  dataclass whose defaults construct, sharing no name with the engine's settings; an
  unknown setting is a one-line :class:`~scp_dzone.errors.SettingsError` from the planner;
  a setting that defaults to None accepts None; ``settings_in_force()`` rebuilds the same
  planner.
* ``dpp-built-once`` (:func:`check_model`): the model is a DPP
  :class:`~scp_dzone.engine.model.ConvexModel` (its strict twin too) unless the formulation
  solves with an engine of its own, and it is built once however many steps are planned.
* ``plan-shapes`` (:func:`check_plan`): from a feasible start, ``plan()`` returns a
  :class:`~scp_dzone.loop.planner.PlanStep` with u (M, 2), \\|u\\|∞ ≤ u_max, a finite
  objective, the plan (H, M, 2), the nominal next positions, a non-negative violation and a
  status of a feasible plan.
* ``evaluate-linearize`` (:func:`check_evaluate`): ``evaluate`` returns an
  :class:`~scp_dzone.engine.iterate.Evaluation` with a finite objective and non-negative,
  finite violations; ``linearize`` (wherever the model is convex or the class defines it)
  returns a :class:`~scp_dzone.engine.iterate.Linearization` dataclass whose ``iterate``
  and ``positions`` have the decision's shape (H·M, 2) and values, and which the model
  loads.
* ``risk-below-eps`` (:func:`check_risk`, only for ``risk_aware = True``): on instances
  built to make the formulation's OWN rows bind (:func:`risk_instances`), the exact risk of
  every executed step is at most the ε its promise enforces, and the union risk at most a
  joint promise's ε_i, to :data:`RISK_TOL`.

The checks need only the core; :func:`parametrize_with_checks` imports pytest when called.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from scp_dzone.engine.iterate import Evaluation, Linearization
from scp_dzone.engine.model import ConvexModel
from scp_dzone.engine.settings import SCPSettings
from scp_dzone.errors import MissingExtraError, SettingsError
from scp_dzone.loop.planner import Planner, PlanStep
from scp_dzone.maths import risk
from scp_dzone.problem.formulation import Formulation, run_scp
from scp_dzone.problem.restriction import FEASIBILITY_TOL, RowLayout, row_margins
from scp_dzone.problem.risk_model import Promise
from scp_dzone.problem.step import StepState, next_positions
from scp_dzone.reporting.result import BENIGN_STATUSES
from scp_dzone.reporting.result import RISK_TOL as DISK_RISK_TOL
from scp_dzone.scenario import Scenario, parse_scenario

__all__ = [
    "FEASIBLE_STATUSES",
    "KNOWN_STATUSES",
    "RISK_TOL",
    "RiskInstance",
    "check_evaluate",
    "check_formulation",
    "check_model",
    "check_plan",
    "check_risk",
    "check_settings",
    "formulation_checks",
    "parametrize_with_checks",
    "risk_instances",
]

#: Statuses of a plan that ended feasible (a fallback status, ``"fallback-…"``, too).
FEASIBLE_STATUSES = ("optimal", "max_iterations", "radius_min")
#: Every status a :class:`~scp_dzone.loop.planner.PlanStep` may report, besides the
#: ``"fallback-…"`` statuses of an engine wrapper.
KNOWN_STATUSES = (*FEASIBLE_STATUSES, *BENIGN_STATUSES, "escape", "zero")
#: How far the exact risk of an executed step may exceed the ε its rows enforce. The engine
#: counts a row violated by less than FEASIBILITY_TOL as satisfied (the convex solves meet
#: their rows only to their tolerance). On rows in probit units (Φ⁻¹(P) ≤ Φ⁻¹(ε)) that is a
#: probability excess of at most FEASIBILITY_TOL·φ(0) < 0.4·FEASIBILITY_TOL; half-space rows
#: in distance units keep the exact risk below ε by more (the disk lies inside the
#: half-space). On top, the accuracy margin of the exact disk probability (the results'
#: RISK_TOL, above its 1e-10 error).
RISK_TOL = 0.4 * FEASIBILITY_TOL + DISK_RISK_TOL

#: A team of three robots, two sensing zones and a jammer (the checks' field, 6 × 6). Each
#: zone holds a target, so the trace objective pulls a robot beside it into it.
_TEAM = {
    "name": "checks-team",
    "dt": 0.75,
    "steps": 1,
    "robots": {
        "start": [[-3.0, -3.0], [3.0, -3.0], [3.0, 3.0]],
        "u_max": 0.3,
        "comm_range": 1.2,
    },
    "targets": [
        {"start": start, "motion": "constant-velocity", "velocity": [0.0, 0.0]}
        for start in ([-0.9, 0.45], [1.1, -0.7], [0.35, 1.45])
    ],
    "sensing_zones": [
        {"mean": [-1.0, 0.5], "cov": [[0.05, 0.01], [0.01, 0.04]], "radius": 0.8, "eps": 0.2},
        {"mean": [1.2, -0.8], "cov": [[0.03, 0.0], [0.0, 0.06]], "radius": 0.6, "eps": 0.05},
    ],
    "comm_zones": [
        {"mean": [0.3, 1.5], "cov": [[0.01, 0.0], [0.0, 0.01]], "delta": 0.6, "eps": 0.3}
    ],
}
#: One robot beside an anisotropic sensing zone that holds its target.
_ONE = {
    "name": "checks-one",
    "dt": 0.75,
    "steps": 1,
    "robots": {"start": [[-2.0, -1.0]], "u_max": 0.3},
    "targets": [{"start": [0.15, 0.05], "motion": "constant-velocity", "velocity": [0.0, 0.0]}],
    "sensing_zones": [
        {"mean": [0.0, 0.0], "cov": [[0.08, 0.03], [0.03, 0.04]], "radius": 0.6, "eps": 0.1}
    ],
}


# -------------------------------------------------------------------------- helpers
def _require(condition: Any, message: str) -> None:
    """``assert`` that survives ``python -O``."""
    if not condition:
        raise AssertionError(message)


def _label(cls: type) -> str:
    return getattr(cls, "name", "") or getattr(cls, "__qualname__", repr(cls))


def _promise(formulation: Any) -> Promise | None:
    """The formulation's promise, None when it makes none (or has no ``promise``)."""
    promise = getattr(formulation, "promise", None)
    return None if promise is None else promise()


def _zones(scenario: Scenario) -> list[tuple[str, int, Any]]:
    out = [("sensing", k, z) for k, z in enumerate(scenario.sensing_zones)]
    return out + [("comm", k, z) for k, z in enumerate(scenario.comm_zones)]


def _horizon_settings(cls: type) -> list[dict[str, Any]]:
    """Settings that set each horizon to check: H = 1 and the default, for a class with a
    ``horizon`` setting; else its own (no setting)."""
    fields = {f.name: f for f in dataclasses.fields(cls.Settings)}
    if "horizon" not in fields:
        return [{}]
    default = cls.Settings().horizon
    return [{"horizon": h} for h in sorted({1, default})]


def _feasible(planner: Planner, state: StepState) -> bool:
    """Whether the formulation's own rows (its promise) hold at the state's positions and its
    own evaluation at its first iterate reports no violation: a feasible start."""
    form = planner.formulation
    promise = _promise(form)
    if promise is not None and np.any(row_margins(promise.rows, state.x) < 0):
        return False
    return form.evaluate(state, form.initial_iterate(state, None)).total_violation == 0


def _random_states(planner: Planner, count: int, seed: int) -> list[tuple[np.ndarray, ...]]:
    """``count`` random feasible starts (x, z_hat, P) in the 6 × 6 field of the scenario."""
    sc, rng, out = planner.scenario, np.random.default_rng(seed), []
    z0 = np.stack([t.start for t in sc.targets])
    for _ in range(200 * count):
        x = rng.uniform(-3.0, 3.0, (sc.M, 2))
        z = z0 + rng.normal(0.0, 0.3, z0.shape)
        P = np.repeat(np.eye(2)[None], sc.N, axis=0) * rng.uniform(0.3, 1.5)
        if _feasible(planner, StepState.from_arrays(sc, x, z, P)):
            out.append((x, z, P))
            if len(out) == count:
                return out
    raise AssertionError(
        f"no feasible start found in {200 * count} random states of {sc.name!r}: the "
        "formulation's rows or evaluate() reject the whole field"
    )


# ------------------------------------------------------------------- the checks
def check_settings(cls: type, *, quick: bool = True) -> None:
    """The class's name and settings, and how the planner routes and records them.

    Parameters
    ----------
    cls : type
        The formulation class.
    quick : bool
        Unused (the check is quick); for a uniform signature.

    Raises
    ------
    AssertionError
        If ``name`` is empty, ``risk_aware`` is not a bool, ``Settings`` is not a
        keyword-only dataclass whose defaults construct or shares a name with
        :class:`~scp_dzone.engine.settings.SCPSettings`, the planner accepts an unknown
        setting or reports it other than as a one-line
        :class:`~scp_dzone.errors.SettingsError`, a setting whose default is None rejects
        None, or ``settings_in_force()`` does not rebuild the same planner.
    """
    name = getattr(cls, "name", None)
    _require(isinstance(name, str) and name.strip(), f"name must be a non-empty str: {name!r}")
    aware = getattr(cls, "risk_aware", None)
    _require(isinstance(aware, bool), f"risk_aware must be a bool: {aware!r}")
    S = getattr(cls, "Settings", None)
    _require(
        isinstance(S, type) and dataclasses.is_dataclass(S), f"Settings is not a dataclass: {S!r}"
    )
    fields = dataclasses.fields(S)
    positional = [f.name for f in fields if not f.kw_only]
    _require(not positional, f"Settings fields must be keyword-only; positional: {positional}")
    try:
        S()
    except Exception as exc:
        raise AssertionError(
            f"Settings() with its defaults raised {type(exc).__name__}: {exc}"
        ) from exc
    shadowed = sorted({f.name for f in fields} & SCPSettings.field_names())
    _require(not shadowed, f"Settings fields {shadowed} are engine settings: unreachable")
    sc = parse_scenario(_TEAM)
    try:
        Planner(sc, formulation=cls, nope=1)
    except SettingsError as exc:
        msg = str(exc)
        _require("\n" not in msg, f"the error for an unknown setting is not one line: {msg!r}")
        _require("nope" in msg, f"the error for an unknown setting does not name it: {msg!r}")
    except Exception as exc:
        raise AssertionError(
            f"an unknown setting raised {type(exc).__name__}, not SettingsError: {exc}"
        ) from exc
    else:
        raise AssertionError("an unknown setting (nope=1) was accepted")
    for f in fields:
        if f.default is None:
            p = Planner(sc, formulation=cls, **{f.name: None})
            _require(
                getattr(p.formulation.settings, f.name) is None,
                f"the setting {f.name} defaults to None but None is not kept",
            )
    planner = Planner(sc, formulation=cls)
    rec = planner.settings_in_force()
    again = Planner(sc, formulation=cls, **rec["engine"], **rec["settings"])
    _require(
        again.settings_in_force() == rec,
        f"settings_in_force() does not rebuild the planner: {rec} -> {again.settings_in_force()}",
    )


def check_model(cls: type, *, quick: bool = True) -> None:
    """The model is DPP and built once for every step a planner plans.

    A model that is a :class:`~scp_dzone.engine.model.ConvexModel` must be DPP, and so its
    strict twin if it has one; a model of another kind is allowed only to a formulation whose
    ``engine()`` is not the plain SCP engine (which solves convex models). Either way,
    ``build`` is called once, on first use, however many steps the planner plans.

    Parameters
    ----------
    cls : type
        The formulation class.
    quick : bool
        Plan two steps (else four).

    Raises
    ------
    AssertionError
        If the model is not DPP, is not convex under the SCP engine, is built more than once
        or replaced between steps, or a plan from a feasible start is not a feasible one.
    """
    sc = parse_scenario(_TEAM)
    planner = Planner(sc, formulation=cls)
    form = planner.formulation
    builds: list[int] = []
    build = form.build

    def counted(scenario):
        builds.append(1)
        return build(scenario)

    form.build = counted  # on this instance only: the class is left as it is
    model = planner.model
    if isinstance(model, ConvexModel):
        _require(model.problem.is_dpp(), "model.problem is not DPP")
        _require(model.strict is None or model.strict.is_dpp(), "model.strict is not DPP")
    else:
        engine = getattr(form, "engine", None)
        _require(
            engine is None or engine() is not run_scp,
            f"build() returned a {type(model).__name__}, not a ConvexModel, but engine() is "
            "the plain SCP engine, which solves convex models",
        )
    for x, z, P in _random_states(planner, 2 if quick else 4, seed=1):
        step = planner.plan(x, z, P)
        _require(
            step.status in FEASIBLE_STATUSES or step.status.startswith("fallback-"),
            f"a plan from a feasible start ended {step.status!r}",
        )
    _require(planner.model is model, "the model was replaced between steps")
    _require(len(builds) == 1, f"build() was called {len(builds)} times, not once")


def check_plan(cls: type, *, quick: bool = True) -> None:
    """``plan()`` returns a well-formed step at H = 1 and at the class's own horizon.

    For a class with a ``horizon`` setting, at H = 1 and at its default; else at the
    horizon its formulation reports.

    Parameters
    ----------
    cls : type
        The formulation class.
    quick : bool
        One start per horizon (else three).

    Raises
    ------
    AssertionError
        If the step is not a :class:`~scp_dzone.loop.planner.PlanStep`; u is not a finite
        (M, 2) array within the box \\|u\\|∞ ≤ u_max (to FEASIBILITY_TOL, the solvers'
        accuracy); the objective is not finite; ``plan`` is not (H, M, 2) with ``plan[0] =
        u``; ``x_next`` is not the nominal dynamics' next position; the violation is
        negative or not finite; or the status is unknown, or not that of a feasible plan
        from a feasible start.
    """
    sc = parse_scenario(_TEAM)
    M, u_max = sc.M, sc.robots.u_max
    for kw in _horizon_settings(cls):
        planner = Planner(sc, formulation=cls, **kw)
        H = planner.formulation.horizon
        where = f"at H = {H}"
        if kw:
            _require(H == kw["horizon"], f"horizon={kw['horizon']} gives a formulation of H = {H}")
        for x, z, P in _random_states(planner, 1 if quick else 3, seed=2):
            step = planner.plan(x, z, P)
            _require(isinstance(step, PlanStep), f"plan() returned {type(step).__name__}")
            u = np.asarray(step.u)
            _require(u.shape == (M, 2), f"{where}: u has shape {u.shape}, not {(M, 2)}")
            _require(np.all(np.isfinite(u)), f"{where}: u is not finite: {u}")
            _require(
                np.max(np.abs(u)) <= u_max + FEASIBILITY_TOL,
                f"{where}: |u|∞ = {np.max(np.abs(u))!r} exceeds u_max = {u_max}",
            )
            _require(math.isfinite(step.objective), f"{where}: objective {step.objective!r}")
            plan = np.asarray(step.plan)
            _require(plan.shape == (H, M, 2), f"{where}: plan has shape {plan.shape}")
            _require(np.array_equal(plan[0], u), f"{where}: plan[0] is not u")
            np.testing.assert_allclose(
                step.x_next,
                next_positions(sc, x, u),
                rtol=1e-12,
                atol=1e-12,
                err_msg=f"{where}: x_next is not the nominal dynamics' next position",
            )
            v = step.violation
            _require(math.isfinite(v) and v >= 0, f"{where}: violation {v!r}")
            known = step.status in KNOWN_STATUSES or step.status.startswith("fallback-")
            _require(known, f"{where}: unknown status {step.status!r}")
            _require(
                step.status in FEASIBLE_STATUSES or step.status.startswith("fallback-"),
                f"{where}: a plan from a feasible start ended {step.status!r}",
            )


def check_evaluate(cls: type, *, quick: bool = True) -> None:
    """``evaluate`` and ``linearize`` return the contract's types with the decision's shape.

    ``linearize`` is checked wherever the model is a
    :class:`~scp_dzone.engine.model.ConvexModel` (the SCP engine feeds it linearisations) or
    the class defines it; a formulation with an engine of its own may leave it out.

    Parameters
    ----------
    cls : type
        The formulation class.
    quick : bool
        One start, at its first iterate and one random iterate (else three starts).

    Raises
    ------
    AssertionError
        If ``evaluate`` does not return an :class:`~scp_dzone.engine.iterate.Evaluation`
        with a finite objective (independent of ``at``) and a 1-d, finite, non-negative
        ``violation``; or ``linearize`` does not return a
        :class:`~scp_dzone.engine.iterate.Linearization` dataclass whose ``iterate`` is the
        iterate and whose ``positions`` are the path of every stage, both (H·M, 2), or the
        model does not load it.
    """
    sc = parse_scenario(_TEAM)
    planner = Planner(sc, formulation=cls)
    form, model = planner.formulation, planner.model
    H, M, u_max = form.horizon, sc.M, sc.robots.u_max
    shape = (H * M, 2)
    own = getattr(type(form), "linearize", None)
    linearizes = isinstance(model, ConvexModel) or (
        own is not None and own is not Formulation.linearize
    )
    rng = np.random.default_rng(3)
    for x, z, P in _random_states(planner, 1 if quick else 3, seed=3):
        state = StepState.from_arrays(sc, x, z, P)
        first = form.initial_iterate(state, None)
        _require(np.shape(first) == shape, f"initial_iterate has shape {np.shape(first)}")
        for it in (np.asarray(first, dtype=float), rng.uniform(-u_max, u_max, shape)):
            ev = form.evaluate(state, it)
            _require(isinstance(ev, Evaluation), f"evaluate returned {type(ev).__name__}")
            _require(math.isfinite(ev.objective), f"evaluate's objective is {ev.objective!r}")
            v = np.asarray(ev.violation, dtype=float)
            _require(v.ndim == 1, f"evaluate's violation has shape {v.shape}, not (n,)")
            _require(np.all(np.isfinite(v)), f"evaluate's violation is not finite: {v}")
            _require(np.all(v >= 0), f"evaluate's violation is negative: {v}")
            if not linearizes:
                continue
            lin = form.linearize(state, it, ev)
            _require(
                isinstance(lin, Linearization) and dataclasses.is_dataclass(lin),
                f"linearize returned {type(lin).__name__}, not a Linearization dataclass",
            )
            for field in ("iterate", "positions"):
                got = np.shape(getattr(lin, field))
                _require(got == shape, f"linearize's {field} has shape {got}, not {shape}")
            np.testing.assert_allclose(
                lin.iterate, it, rtol=0, atol=0, err_msg="linearize's iterate is not the iterate"
            )
            np.testing.assert_allclose(
                lin.positions,
                form.path(state, it).reshape(shape),
                rtol=1e-12,
                atol=1e-12,
                err_msg="linearize's positions are not the path of the iterate",
            )
            again = form.evaluate(state, it, lin)
            _require(
                math.isclose(again.objective, ev.objective, rel_tol=1e-12, abs_tol=1e-12),
                f"the true objective depends on `at`: {ev.objective!r} vs {again.objective!r}",
            )
            if isinstance(model, ConvexModel):
                model.load(lin)  # every block reads the fields it documents


@dataclass(kw_only=True)
class RiskInstance:
    """A start built to make a formulation's own danger rows bind.

    Attributes
    ----------
    label : str
        Which instance ("one", "team", "random-<seed>").
    planner : Planner
        A planner with the formulation on the instance's scenario.
    x : ndarray (M, 2)
        The start: each robot just outside the margin of the rows of a zone that holds a
        target (the least margin of its rows is zero to the bisection's accuracy), every
        row satisfied.
    z_hat : ndarray (N, 2)
        Target estimates (at the targets).
    P : ndarray (N, 2, 2)
        Target covariances.
    """

    label: str
    planner: Planner
    x: np.ndarray
    z_hat: np.ndarray
    P: np.ndarray


def _margin_along(rows: RowLayout, X: np.ndarray, i: int, mu, d, mask) -> Callable:
    def least(t: float) -> float:
        Y = X.copy()
        Y[i] = mu + t * d
        return float(np.min(row_margins(rows, Y)[mask]))

    return least


def _bisect(least: Callable[[float], float], lo: float) -> float:
    """A crossing t > ``lo`` of least(t) = 0 from below (least(lo) < 0), on its feasible side
    (least(t) ≥ 0) and within 2⁻⁸⁰ of the bracket found by doubling."""
    hi = max(2.0 * lo, 1.0)
    for _ in range(60):
        if least(hi) >= 0:
            break
        lo, hi = hi, 2.0 * hi
    else:
        raise AssertionError("no point along the ray satisfies the formulation's rows")
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if least(mid) >= 0 else (mid, hi)
    return hi


def _place(rows: RowLayout, centres: np.ndarray, directions: np.ndarray, zone_of) -> np.ndarray:
    """Robot i on the ray centres[i] + t·directions[i], just outside the rows of its zone
    (``zone_of[i]``, a row mask), then moved out along the ray until every row holds (a comm
    row depends on the teammates)."""
    M = centres.shape[0]
    X = centres + 1e3 * directions  # far out: every row holds
    for i in range(M):
        mask = zone_of[i] & (rows.robot == i)
        X[i] = (
            centres[i]
            + _bisect(_margin_along(rows, X, i, centres[i], directions[i], mask), 0.0)
            * directions[i]
        )
    for _ in range(10):
        margins = row_margins(rows, X)
        if np.all(margins >= 0):
            return X
        for i in np.unique(rows.robot[margins < 0]):
            mine = rows.robot == i
            t = float(np.linalg.norm(X[i] - centres[i]))
            least = _margin_along(rows, X, i, centres[i], directions[i], mine)
            X[i] = centres[i] + _bisect(least, t) * directions[i]
    raise AssertionError("could not place the robots outside every row of the formulation")


def _instance(label: str, cls: type, data: dict, directions, zone_index) -> RiskInstance:
    sc = parse_scenario(data)
    planner = Planner(sc, formulation=cls)
    promise = _promise(planner.formulation)
    _require(
        promise is not None,
        f"risk_aware = True but promise() returns None on {sc.name!r} (zones: "
        f"{', '.join(f'{k}_{i}' for k, i, _ in _zones(sc))}): the rows and the ε it "
        "enforces are unknown, so its risk cannot be checked",
    )
    rows, zones = promise.rows, _zones(sc)
    masks, centres = [], []
    for i in range(sc.M):
        kind, k, zone = zones[zone_index[i]]
        mask = (rows.is_comm == (kind == "comm")) & (rows.zone == k)
        _require(
            np.any(mask & (rows.robot == i)),
            f"instance {label!r}: the promise has no rows of {kind}_{k} for robot {i}: every "
            "zone and robot needs the rows and the ε it enforces",
        )
        masks.append(mask)
        centres.append(zone.mean)
    d = np.asarray(directions, dtype=float)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    x = _place(rows, np.array(centres), d, masks)
    z_hat = np.stack([t.start for t in sc.targets])
    P = np.repeat(np.eye(2)[None], sc.N, axis=0)
    state = StepState.from_arrays(sc, x, z_hat, P)
    form = planner.formulation
    violation = form.evaluate(state, form.initial_iterate(state, None)).total_violation
    _require(
        violation == 0,
        f"instance {label!r}: evaluate() reports a violation of {violation:g} at a start "
        "that every row of its promise() admits: the rows it promises are not the "
        "constraints it enforces",
    )
    return RiskInstance(label=label, planner=planner, x=x, z_hat=z_hat, P=P)


def _random_data(rng: np.random.Generator) -> tuple[dict, np.ndarray, list[int]]:
    """A random field of 1–3 robots, 1–2 sensing zones and up to one jammer, a target in
    every zone, each robot beside a zone (ε from 0.02 to 0.45)."""
    M = int(rng.integers(1, 4))
    L, K = int(rng.integers(1, 3)), int(rng.integers(0, 2)) if M > 1 else 0
    means = rng.uniform(-2.0, 2.0, (L + K, 2))
    while (
        L + K > 1
        and min(np.linalg.norm(a - b) for n, a in enumerate(means) for b in means[n + 1 :]) < 2.5
    ):
        means = rng.uniform(-2.5, 2.5, (L + K, 2))
    zones, comm = [], []
    for n in range(L + K):
        s = 10 ** rng.uniform(-2.5, -1.0)
        A = rng.normal(size=(2, 2)) * np.sqrt(s)
        common = {"mean": means[n].tolist(), "eps": float(rng.uniform(0.02, 0.45))}
        if n < L:
            cov = (A @ A.T + s * np.eye(2)).tolist()
            zones.append({**common, "cov": cov, "radius": float(rng.uniform(0.3, 1.0))})
        else:
            comm.append({**common, "cov": (s * np.eye(2)).tolist(), "delta": 0.6})
    targets = [
        {
            "start": (m + rng.normal(0, 0.1, 2)).tolist(),
            "motion": "constant-velocity",
            "velocity": [0.0, 0.0],
        }
        for m in means
    ]
    data = {
        "name": "checks-random",
        "dt": 0.75,
        "steps": 1,
        "robots": {"start": np.zeros((M, 2)).tolist(), "u_max": 0.3, "comm_range": 1.2},
        "targets": targets,
        "sensing_zones": zones,
        "comm_zones": comm,
    }
    zone_index = [int(rng.integers(L + K)) for _ in range(M)]
    angles = rng.uniform(0, 2 * np.pi, M)
    return data, np.stack([np.cos(angles), np.sin(angles)], axis=1), zone_index


def risk_instances(cls: type, *, quick: bool = True) -> list[RiskInstance]:
    """Starts built to make the formulation's own rows bind (:class:`RiskInstance`).

    Each robot starts on a ray from the mean of a zone that holds a target, just outside
    the margin of the rows the formulation's ``promise()`` returns for it (by bisection of
    the least row margin along the ray, :func:`~scp_dzone.problem.restriction.row_margins`),
    so the tracking objective pulls it across the formulation's own boundary: one robot by
    an anisotropic sensing zone, and a team of three by two sensing zones and a jammer (one
    robot each), and random fields of one to three robots (two, or twelve with
    ``quick=False``).

    Parameters
    ----------
    cls : type
        A formulation class whose ``promise()`` returns its rows.
    quick : bool
        Two random fields (else twelve).

    Returns
    -------
    list of RiskInstance

    Raises
    ------
    AssertionError
        If the formulation promises nothing, or its own evaluation reports a violation at a
        start that its promised rows admit.
    """
    out = [
        _instance("one", cls, _ONE, [[-1.0, -0.4]], [0]),
        _instance("team", cls, _TEAM, [[-1.0, 0.1], [0.8, -1.0], [0.1, 1.0]], [0, 1, 2]),
    ]
    for seed in range(2 if quick else 12):
        data, d, zone_index = _random_data(np.random.default_rng(seed))
        out.append(_instance(f"random-{seed}", cls, data, d, zone_index))
    return out


def _exact_risk(sc: Scenario, x: np.ndarray) -> list[tuple[str, int, np.ndarray]]:
    """(kind, zone, exact P per robot) of every zone at positions ``x`` (Gaussian sources)."""
    out = []
    for kind, k, z in _zones(sc):
        if kind == "sensing":
            p = risk.sensing_probability(x, z.mean, z.cov, z.radius)
        else:
            p = risk.jamming_probability(x, z.mean, z.cov, z.delta, sc.robots.comm_range)
        out.append((kind, k, np.asarray(p, dtype=float)))
    return out


def check_risk(cls: type, *, quick: bool = True) -> None:
    """A risk-aware formulation keeps the exact risk at most the ε it promises.

    On every instance of :func:`risk_instances` the planner plans a few steps, each robot
    moving to the step's ``x_next``. After every executed step, for every zone and robot,
    the exact probability (:func:`~scp_dzone.maths.risk.sensing_probability`,
    :func:`~scp_dzone.maths.risk.jamming_probability`: the scenario's Gaussian sources) is at
    most the ε its promise enforces there
    (:meth:`~scp_dzone.problem.risk_model.Promise.eps_of`, read after the plan: an
    allocation may move), and for a joint promise the union risk 1 − Π_l (1 − P_l) is at
    most ``joint_eps`` and the shares sum to at most it, all to :data:`RISK_TOL`.

    Parameters
    ----------
    cls : type
        The formulation class (``risk_aware = True``).
    quick : bool
        Four instances, four steps each (else fourteen, eight steps each).

    Raises
    ------
    AssertionError
        If the formulation promises nothing, a zone or robot is missing from its promise or
        has an ε outside (0, 1), or an executed step exceeds a promised ε.
    """
    steps = 4 if quick else 8
    for inst in risk_instances(cls, quick=quick):
        planner, sc, x = inst.planner, inst.planner.scenario, inst.x
        for t in range(1, steps + 1):
            step = planner.plan(x, inst.z_hat, inst.P)
            x = np.asarray(step.x_next, dtype=float)
            promise = _promise(planner.formulation)
            where = f"instance {inst.label!r}, step {t} ({step.status})"
            _require(promise is not None, f"{where}: promise() returned None")
            union = np.ones(sc.M)
            shares = np.zeros(sc.M)
            for kind, k, p in _exact_risk(sc, x):
                eps = promise.eps_of(kind, k, sc.M)
                missing = np.flatnonzero(~np.isfinite(eps))
                _require(
                    missing.size == 0,
                    f"{where}: the promise has no rows of {kind}_{k} for robots "
                    f"{missing.tolist()}: every zone and robot needs the ε it enforces",
                )
                _require(np.all((eps > 0) & (eps < 1)), f"{where}: {kind}_{k} promises ε = {eps}")
                over = np.flatnonzero(p > eps + RISK_TOL)
                _require(
                    over.size == 0,
                    f"{where}: exact risk above the promised ε in {kind}_{k}: "
                    + "; ".join(f"robot {i}: P = {p[i]:.6g} > ε = {eps[i]:.6g}" for i in over)
                    + f" (tolerance {RISK_TOL:.2g})",
                )
                union *= 1.0 - p
                shares += eps
            joint = promise.joint_eps
            if joint is not None:
                joint = np.broadcast_to(np.asarray(joint, dtype=float), (sc.M,))
                _require(
                    np.all(shares <= joint * (1 + 1e-12)),
                    f"{where}: the per-zone ε sum to {shares} > joint ε {joint} (Boole)",
                )
                p_any = 1.0 - union
                over = np.flatnonzero(p_any > joint + RISK_TOL)
                _require(
                    over.size == 0,
                    f"{where}: union risk above the joint ε: "
                    + "; ".join(f"robot {i}: {p_any[i]:.6g} > {joint[i]:.6g}" for i in over),
                )


# ------------------------------------------------------------- running the checks
class _Check:
    """One check bound to its settings; calling it with a class runs it and names it in
    the error."""

    def __init__(self, name: str, fn: Callable[..., None], quick: bool):
        self.name, self.fn, self.quick = name, fn, quick
        self.__name__ = fn.__name__
        self.__doc__ = fn.__doc__

    def __call__(self, formulation: type) -> None:
        try:
            self.fn(formulation, quick=self.quick)
        except MissingExtraError:
            raise  # an optional extra is missing: not the formulation's fault
        except AssertionError as exc:
            raise AssertionError(f"{_label(formulation)}: check {self.name!r}: {exc}") from exc
        except Exception as exc:
            raise AssertionError(
                f"{_label(formulation)}: check {self.name!r} raised {type(exc).__name__}: {exc}"
            ) from exc

    def __repr__(self) -> str:
        return f"<check {self.name!r}>"


_CHECKS = (
    ("settings", check_settings),
    ("dpp-built-once", check_model),
    ("plan-shapes", check_plan),
    ("evaluate-linearize", check_evaluate),
)


def formulation_checks(cls: type, *, quick: bool = True) -> Iterator[tuple[str, Callable]]:
    """The checks that apply to ``cls``, as ``(name, check)`` pairs; ``check(cls)`` runs one.

    Every class gets ``settings``, ``dpp-built-once``, ``plan-shapes`` and
    ``evaluate-linearize``; a class with ``risk_aware = True`` also ``risk-below-eps``.

    Parameters
    ----------
    cls : type
        The formulation class.
    quick : bool
        Few states and steps (about ten seconds for a class in all); False runs more.

    Yields
    ------
    name : str
        The check's name, as in the error messages and the test ids.
    check : callable
        ``check(cls)``; raises :class:`AssertionError` naming the class and the check.
    """
    for name, fn in _CHECKS:
        yield name, _Check(name, fn, quick)
    if getattr(cls, "risk_aware", False) is True:
        yield "risk-below-eps", _Check("risk-below-eps", check_risk, quick)


def check_formulation(cls: type, *, quick: bool = True) -> None:
    """Run every check of :func:`formulation_checks` on ``cls``.

    Parameters
    ----------
    cls : type
        The formulation class (it need not be registered).
    quick : bool
        Few states and steps (about ten seconds in all); False runs more.

    Raises
    ------
    AssertionError
        Naming every check that failed and what failed in it (all checks run).
    MissingExtraError
        If the formulation needs an optional extra that is not installed.

    Examples
    --------
    >>> from scp_dzone.formulations.cantelli import Cantelli
    >>> check_formulation(Cantelli)  # doctest: +SKIP
    """
    failures = []
    for _, check in formulation_checks(cls, quick=quick):
        try:
            check(cls)
        except AssertionError as exc:
            failures.append(str(exc))
    if failures:
        raise AssertionError(f"{len(failures)} check(s) failed:\n" + "\n".join(failures))


def parametrize_with_checks(
    classes: Iterable[type],
    *,
    quick: bool = True,
    expected_failed_checks: Callable[[type], Mapping[str, str]] | None = None,
    marks: Callable[[type, str], Sequence[Any]] | None = None,
) -> Any:
    """A ``pytest.mark.parametrize`` decorator over (class, check) for every class.

    The test it decorates takes the arguments ``formulation`` (the class) and ``check``
    and calls ``check(formulation)``; the ids read ``<name>-<check>``.

    Parameters
    ----------
    classes : iterable of type
        The formulation classes.
    quick : bool
        Passed to :func:`formulation_checks`.
    expected_failed_checks : callable, optional
        ``cls -> {check name: reason}``: those checks are marked ``xfail(strict=True)`` with
        the reason (a check that starts to pass then fails the run, so the mark is removed).
    marks : callable, optional
        ``(cls, check name) -> marks`` to add (for instance ``pytest.mark.slow``).

    Returns
    -------
    MarkDecorator
        ``pytest.mark.parametrize(("formulation", "check"), …)``.

    Raises
    ------
    ValueError
        If ``expected_failed_checks`` names a check that the class does not get.
    """
    import pytest

    params = []
    for cls in classes:
        checks = list(formulation_checks(cls, quick=quick))
        expected = dict(expected_failed_checks(cls)) if expected_failed_checks else {}
        unknown = set(expected) - {name for name, _ in checks}
        if unknown:
            raise ValueError(f"{_label(cls)}: no such checks: {sorted(unknown)}")
        for name, check in checks:
            m = list(marks(cls, name)) if marks else []
            if name in expected:
                m.append(pytest.mark.xfail(reason=expected[name], strict=True))
            params.append(pytest.param(cls, check, id=f"{_label(cls)}-{name}", marks=m))
    return pytest.mark.parametrize(("formulation", "check"), params)
