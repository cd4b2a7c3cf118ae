"""The planner: one control step of eq. opt_approx, by SCP with a pluggable formulation.

``Planner(scenario, formulation="paper-baseline", **settings).plan(x, z_hat, P)`` returns a
:class:`PlanStep`. Keyword settings are routed by name: those of
:class:`~scp_dzone.engine.settings.SCPSettings` go to the engine, the rest to the formulation's own
settings dataclass (an unknown name is a :class:`~scp_dzone.errors.SettingsError`). The convex model
is built once, on the first call, and reused for every later step (the scenario fixes the problem
shape).

Recovery, in order (``docs/maths/scp.md``): elastic slacks inside the SCP; other solvers; the
paper's
one-step escape control for robots that are inside a zone; zero control. Whichever acted
is in :attr:`PlanStep.status`; no solver trouble raises out of :meth:`Planner.plan`.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from scp_dzone.engine.iterate import Evaluation, SCPResult
from scp_dzone.engine.settings import SCPSettings
from scp_dzone.errors import SettingsError
from scp_dzone.maths import kernels
from scp_dzone.problem.registry import resolve_formulation
from scp_dzone.problem.restriction import (
    FEASIBILITY_TOL,
    RowLayout,
    direction_margins,
    row_layout,
    row_margins,
    violation,
)
from scp_dzone.problem.risk_model import Promise
from scp_dzone.problem.step import StepState, next_positions, paper_objective
from scp_dzone.scenario import Scenario, load_scenario
from scp_dzone.scenario.model import FAILURE_AWARE, failure_aware_rule

__all__ = [
    "DEFAULT_FORMULATION",
    "PlanStep",
    "Planner",
    "StepState",
    "escape_control",
    "next_positions",
    "paper_objective",
    "plain_settings",
    "planner_defaults",
    "split_settings",
]

#: The formulation of a planner that names none (and whose scenario names none).
DEFAULT_FORMULATION = "paper-baseline"


@dataclass(kw_only=True)
class PlanStep:
    """The result of one :meth:`Planner.plan` call.

    Attributes
    ----------
    u : ndarray (M, 2)
        Controls to execute now.
    objective : float
        The paper's objective w1·Tr(P_{t+1}) + w2·Σ‖u_i‖₂ at ``u`` (true, non-convex; no
        slack penalty), eq. opt_approx_objective.
    x_next : ndarray (M, 2)
        Positions after ``u`` under the nominal dynamics.
    status : str
        ``"optimal"`` (SCP converged, feasible), ``"max_iterations"`` / ``"radius_min"``
        (stopped early, feasible), ``"elastic"`` (started infeasible: a row violated beyond
        ``FEASIBILITY_TOL``, and not certified by the previous plan's direction; slacks moved
        it out or as far as one step allows), ``"escape"`` (one-step escape control), ``"zero"``
        (nothing usable; zero control).
    iterations : int
        Convex solves used.
    violation : float
        Sum of true constraint violations at ``x_next`` (0 when feasible).
    solve_ms : float
        Wall time of the whole plan call, milliseconds.
    solvers : list of str
        Solvers that produced accepted answers (a fallback shows here).
    plan : ndarray (H, M, 2)
        The controls of every planned stage (H = 1 for one-step formulations), for warm
        starts; ``plan[0]`` is ``u``.
    scp : SCPResult
        The engine's record; :attr:`history` is its DataFrame.
    """

    u: np.ndarray
    objective: float
    x_next: np.ndarray
    status: str
    iterations: int
    violation: float
    solve_ms: float
    solvers: list[str]
    plan: np.ndarray
    scp: SCPResult | None = None
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def history(self) -> pd.DataFrame:
        """Per-iteration record of the SCP (empty when no SCP ran)."""
        if self.scp is None:
            return pd.DataFrame()
        return self.scp.history


def escape_control(
    scenario: Scenario, x: np.ndarray, rows: RowLayout | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The paper's one-step escape: for every robot inside a zone (deterministic margin < 0),
    full speed along the sum of unit vectors from each violated zone's mean to the robot.

    ``rows`` are the danger rows whose margins decide "inside" (the formulation's own, with
    its risk model and ε; default the scenario's rows with the paper's Gaussian quantile).

    Returns
    -------
    u : ndarray (M, 2)
        Escape controls; zero for robots not in violation.
    inside : ndarray of bool (M,)
        Which robots were in violation.
    """
    M = scenario.M
    rows = row_layout(scenario) if rows is None else rows
    direction = np.zeros((M, 2))
    inside = np.zeros(M, dtype=bool)
    violated = row_margins(rows, x) < 0 if rows.n else np.zeros(0, dtype=bool)
    # One push per robot and zone, however many of its rows (comm: one per teammate) fail.
    for is_comm, zone in sorted(set(zip(rows.is_comm.tolist(), rows.zone.tolist(), strict=True))):
        rows_of = (rows.is_comm == is_comm) & (rows.zone == zone)
        hit = np.zeros(M, dtype=bool)
        np.logical_or.at(hit, rows.robot[rows_of], violated[rows_of])
        _push(direction, inside, x, rows.mu[rows_of][0], hit)
    u = np.zeros((M, 2))
    norm = np.max(np.abs(direction), axis=1)
    moving = inside & (norm > 0)
    u[moving] = scenario.robots.u_max * direction[moving] / norm[moving, None]
    return u, inside


def _push(
    direction: np.ndarray, inside: np.ndarray, x: np.ndarray, mu: np.ndarray, mask: np.ndarray
) -> None:
    # A robot exactly on the mean has no "away" direction; any fixed one is as good.
    away = kernels.unit_or_e1(x - mu)
    direction[mask] += away[mask]
    inside |= mask


def planner_defaults(scenario: Scenario, formulation: str | type | None):
    """The formulation class to use and the scenario's default settings for it.

    ``formulation=None`` takes the scenario's ``[planner] formulation``, else
    :data:`DEFAULT_FORMULATION`. The table's settings are defaults for the formulation the
    table names (``"paper-baseline"`` when it names none), all of them (an unknown one is
    the usual error). Another formulation takes those of them that it accepts (engine
    settings and its own): settings such as ``effort`` describe the scenario's objective
    (an imported config's squared effort), so a study comparing formulations on it compares
    them on the same problem; the rest do not apply to it. ``run.toml`` records what did.
    """
    table = getattr(scenario, "planner", None)
    named = getattr(table, "formulation", None) or DEFAULT_FORMULATION
    cls = resolve_formulation(named if formulation is None else formulation)
    if table is None:
        return cls, {}
    if cls.name == named:
        return cls, dict(table.settings)
    accepted = SCPSettings.field_names() | {f.name for f in dataclasses.fields(cls.Settings)}
    accepted.add(FAILURE_AWARE)  # the planner's own: it applies to every formulation
    return cls, {k: v for k, v in table.settings.items() if k in accepted}


def split_settings(cls: type, settings: Mapping[str, Any]) -> tuple[SCPSettings, dict[str, Any]]:
    """Route keyword settings: fields of :class:`~scp_dzone.engine.settings.SCPSettings` to the
    engine (validated
    here), the rest to the formulation ``cls`` (which reports an unknown key)."""
    engine_keys = SCPSettings.field_names()
    engine = {k: v for k, v in settings.items() if k in engine_keys}
    own = {k: v for k, v in settings.items() if k not in engine_keys}
    return SCPSettings(**engine), own


def plain_settings(obj: Any) -> dict[str, Any]:
    """A settings dataclass as plain TOML values: tuples become lists, and a setting at
    None is left out.

    A setting may default to None (a value derived from the scenario, such as the engine's
    ``radius_init``, or a formulation's own). TOML has no null, so such a setting is
    recorded by its absence: a rerun passes the recorded settings only, and the one left
    out takes its default, None, again. A setting at None whose default is not None could
    not be restored that way, so it is refused.

    Raises
    ------
    SettingsError
        For a setting at None whose default is not None.
    """
    plain = {}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if value is None:
            if f.default is not None:  # also without a default: nothing would restore it
                rule = "cannot be recorded (TOML has no null): only a default of None can"
                raise SettingsError(f.name, value, rule)
            continue
        plain[f.name] = list(value) if isinstance(value, tuple) else value
    return plain


class Planner:
    """Plan one control step with a formulation, by SCP.

    Parameters
    ----------
    scenario : Scenario, str or Path
        The scenario (or what :func:`~scp_dzone.scenario.load.load_scenario` accepts).
    formulation : str or class, optional
        Registered name (see :func:`scp_dzone.problem.registry.formulation_names`) or a formulation
        class; default the scenario's ``planner.formulation``, else ``"paper-baseline"``.
        Every one is a :class:`~scp_dzone.problem.formulation.Formulation`, solved by the
        engine it names (``"reference-nlp"``: IPOPT in place of SCP).
    **settings
        Engine settings (fields of :class:`~scp_dzone.engine.settings.SCPSettings`) and formulation
        settings, by name; they override the scenario's ``planner.settings``. One setting is the
        planner's own: ``failure_aware`` (bool, default False), which the closed loop
        (:func:`~scp_dzone.loop.simulate.simulate`) reads to plan around lost sensors and
        jammed robots (:mod:`scp_dzone.loop.aware`); it needs ``[simulation] danger =
        "realised"``.

    Examples
    --------
    >>> import scp_dzone as sd
    >>> sc = sd.load_scenario("paper-mixed")
    >>> step = sd.Planner(sc).plan(sc.robots.start, sc.target_positions(0),
    ...                            np.repeat(np.eye(2)[None], sc.N, axis=0))
    >>> step.u.shape
    (3, 2)
    """

    def __init__(
        self, scenario: Scenario | str, formulation: str | type | None = None, **settings: Any
    ):
        self.scenario = load_scenario(scenario)
        cls, defaults = planner_defaults(self.scenario, formulation)
        merged = {**defaults, **settings}
        #: Plan around lost sensors and jammed robots (:mod:`scp_dzone.loop.aware`).
        self.failure_aware = _failure_aware(self.scenario, merged.pop(FAILURE_AWARE, False))
        if self.failure_aware and not getattr(cls, "splittable", True):
            rule = (
                f"cannot be used with {cls.name!r}: its model holds the zones as constants, "
                "so a group of robots cannot plan with it"
            )
            raise SettingsError(FAILURE_AWARE, True, rule)
        self.settings, own = split_settings(cls, merged)
        self.formulation = cls.from_settings(self.scenario, **own)
        self.name = cls.name
        self._engine = self.formulation.engine()
        self._model = None
        self._previous: PlanStep | None = None

    def settings_in_force(self) -> dict[str, Any]:
        """Every setting this planner runs with, defaults included, as plain TOML values.

        Returns
        -------
        dict
            ``{"formulation": name, "engine": {...}, "settings": {...}}``: the fields of
            :class:`~scp_dzone.engine.settings.SCPSettings` and of the formulation's settings
            dataclass (:func:`plain_settings`), and ``failure_aware = true`` among the
            settings when it is on.
        """
        own = plain_settings(self.formulation.settings)
        if self.failure_aware:  # recorded only when on, so other runs keep their records
            own[FAILURE_AWARE] = True
        return {"formulation": self.name, "engine": plain_settings(self.settings), "settings": own}

    @property
    def model(self):
        """The formulation's model (the convex model, for SCP), built on first use and then
        reused (one shape per planner)."""
        if self._model is None:
            self._model = self.formulation.build(self.scenario)
        return self._model

    def promise(self) -> Promise | None:
        """What the formulation promises now: its danger rows with their zone, robot and ε
        (:meth:`~scp_dzone.problem.formulation.Formulation.promise`; None: no rows)."""
        return self.formulation.promise()

    @property
    def _escape_rows(self) -> RowLayout | None:
        """The formulation's danger rows, which decide who escapes (None: the scenario's)."""
        promise = self.promise()
        return None if promise is None else promise.rows

    def reset(self) -> None:
        """Forget the warm start carried from the previous step."""
        self._previous = None

    def plan(self, x: Any, z_hat: Any, P: Any, *, warm_start: bool = True) -> PlanStep:
        """Choose the controls for the current step.

        Parameters
        ----------
        x : array (M, 2)
            Robot positions.
        z_hat : array (N, 2)
            Target estimates.
        P : array (N, 2, 2)
            Target covariances (before the EKF prediction; the planner predicts).
        warm_start : bool
            Pass the previous step to the formulation's ``initial_iterate`` (a horizon
            formulation shifts its plan; one-step formulations start from u = 0).

        Returns
        -------
        PlanStep
        """
        t0 = time.perf_counter()
        sc = self.scenario
        state = StepState.from_arrays(sc, x, z_hat, P)
        form = self.formulation
        previous = self._previous if warm_start else None
        if self.settings.infeasible == "escape":
            u_esc, inside = escape_control(sc, state.x, self._escape_rows)
            if inside.any():
                return self._finish(self._fallback(state, u_esc, "escape", None), t0)
        iterate0 = form.initial_iterate(state, previous)
        error = None
        try:
            result = self._engine(form, self.model, state, iterate0, self.settings)
        except (np.linalg.LinAlgError, FloatingPointError, ArithmeticError) as exc:
            # Numerical trouble in a formulation's own code: recover, never lose the step.
            result, error = None, f"{type(exc).__name__}: {exc}"
        if result is None or result.status == "solver_failed":
            u_esc, inside = escape_control(sc, state.x, self._escape_rows)
            step = self._fallback(state, u_esc, "escape" if inside.any() else "zero", result)
            if error is not None:
                step.info["error"] = error
            return self._finish(step, t0)
        status = {"converged": "optimal"}.get(result.status, result.status)
        if self._started_infeasible(result) and not status.startswith("fallback"):
            status = "elastic"
        u = form.control(result.iterate)
        step = PlanStep(
            u=u,
            objective=paper_objective(sc, state, u),
            x_next=form.next_positions(state, u),
            status=status,
            iterations=result.iterations,
            violation=result.evaluation.total_violation,
            solve_ms=0.0,
            solvers=result.solvers_used,
            plan=_plan(form, result.iterate),
            scp=result,
        )
        return self._finish(step, t0)

    def _started_infeasible(self, result: SCPResult) -> bool:
        """Whether the start violated a row beyond ``FEASIBILITY_TOL`` (the engine's test for
        the model with slacks), counting a danger row as satisfied where the direction the
        previous plan ended with certifies it.

        The engine's first evaluation reads the paper's direction a(x); the previous plan
        may have ended on a row certified by a kept direction instead
        (:func:`~scp_dzone.problem.restriction.linearize_rows`), which for an anisotropic Σ
        reads violated under a(x) although the position is chance-safe: any fixed unit
        direction certifies P ≤ ε. Such a start is not labelled ``"elastic"``.
        """
        initial = result.initial
        if not initial.total_violation > 0:
            return False
        layout = getattr(self.formulation, "layout", None)
        rows = getattr(initial, "rows", None)
        X = getattr(initial, "X", None)
        previous = getattr(getattr(self._previous, "scp", None), "evaluation", None)
        kept = getattr(previous, "rows", None)
        if not isinstance(layout, RowLayout) or rows is None or X is None or kept is None:
            return True
        paper = violation(rows.margin)
        if paper.sum() < initial.total_violation or kept.a.shape[0] < layout.n:
            return True  # a guard row is violated, or the rows are not the layout's
        H, M = X.shape[0], X.shape[1]
        a = np.tile(kept.a[: layout.n], (H, 1))  # the previous plan's first stage: now
        other = direction_margins(layout.stages(H, M), X.reshape(H * M, 2), a)
        return bool(np.any((paper > 0) & (other < -FEASIBILITY_TOL)))

    def _fallback(
        self, state: StepState, u: np.ndarray, kind: str, result: SCPResult | None
    ) -> PlanStep:
        form = self.formulation
        iterate = form.iterate_from_control(u)
        ev: Evaluation = form.evaluate(state, iterate)
        return PlanStep(
            u=u,
            objective=paper_objective(self.scenario, state, u),
            x_next=form.next_positions(state, u),
            status=kind,
            iterations=0 if result is None else result.iterations,
            violation=ev.total_violation,
            solve_ms=0.0,
            solvers=[] if result is None else result.solvers_used,
            plan=_plan(form, iterate),
            scp=result,
        )

    def _finish(self, step: PlanStep, t0: float) -> PlanStep:
        step.solve_ms = 1e3 * (time.perf_counter() - t0)
        self._previous = step
        return step


def _failure_aware(scenario: Scenario, value: Any) -> bool:
    """The ``failure_aware`` setting, checked: a bool, and true only under realised danger.

    TOML's spellings ``"true"`` / ``"false"`` are accepted too: ``--set failure_aware=true``
    hands the word over as a string."""
    value = {"true": True, "false": False}.get(value, value) if isinstance(value, str) else value
    if not isinstance(value, bool | np.bool_):
        raise SettingsError(FAILURE_AWARE, value, "must be true or false")
    danger = scenario.simulation.danger
    if value and danger != "realised":
        raise SettingsError(FAILURE_AWARE, bool(value), failure_aware_rule(danger))
    return bool(value)


def _plan(form: Any, iterate: np.ndarray) -> np.ndarray:
    """The decision as the controls of every stage, (H, M, 2), for warm starts."""
    return form.stages(iterate)
