"""One planning step of a group of robots with a base formulation, models cached by shape.

:class:`GroupPlanner` is the planner of :mod:`scp_dzone.loop.planner` for a group S of a
team whose other teammates are outside the problem (:mod:`scp_dzone.problem.team`): it builds
the group's local scenario and state, solves the base formulation's step on them with the
convex model built once per local shape (a new formulation instance per step, since the zone
values of a local scenario change, on a model that holds only parameters for them), and
recovers as the planner does (the escape control of the local rows when a robot starts
inside one and ``infeasible = "escape"``; the escape or zero control when the engine fails).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from scp_dzone.engine.iterate import SCPResult
from scp_dzone.errors import SettingsError
from scp_dzone.loop.planner import escape_control, planner_defaults, split_settings
from scp_dzone.problem.formulation import Formulation
from scp_dzone.problem.step import StepState
from scp_dzone.problem.team import Outside, local_scenario, local_state, shape_key
from scp_dzone.scenario import Scenario, SensingZone
from scp_dzone.scenario.model import FAILURE_AWARE

__all__ = ["GroupPlanner", "GroupStep"]


@dataclass(kw_only=True)
class GroupStep:
    """The result of :meth:`GroupPlanner.plan` for a group S.

    Attributes
    ----------
    members : ndarray of int (M_S,)
        The group's robots, in the order of ``u``'s rows.
    u : ndarray (M_S, 2)
        Controls to execute now.
    plan : ndarray (H, M_S, 2)
        Every planned stage (``plan[0]`` is ``u``).
    status : str
        As :attr:`scp_dzone.loop.planner.PlanStep.status` (``"elastic"`` when the local
        start violated a local row: the step then carries no risk promise).
    iterations : int
    violation : float
        Total violation of the local rows at the planned next positions.
    initial_violation : float
        Total violation of the local rows at the start (0: a feasible start).
    solvers : list of str
    solve_ms : float
    local : Scenario
        The local scenario solved.
    scp : SCPResult or None
    """

    members: np.ndarray
    u: np.ndarray
    plan: np.ndarray
    status: str
    iterations: int
    violation: float
    initial_violation: float
    solvers: list[str]
    solve_ms: float
    local: Scenario
    scp: SCPResult | None = None
    info: dict[str, Any] = field(default_factory=dict)


class GroupPlanner:
    """Plan the steps of groups of one team with a base formulation.

    Parameters
    ----------
    scenario : Scenario
        The team's scenario.
    base : str or class
        The formulation each group solves (default the scenario's, else
        ``"paper-baseline"``), with the scenario's ``[planner]`` settings that it accepts.
    prune : bool
        Leave out the zones far from the group (``prune`` of
        :func:`~scp_dzone.problem.team.local_scenario`, with the base's risk model, over the
        H steps of the base's plan); only
        for a base without a budget split of ε (its ``enforced_eps`` is the default), else
        ignored.
    **settings
        Engine and base-formulation settings, routed as by the planner.

    Examples
    --------
    >>> gp = GroupPlanner(sc)                                   # doctest: +SKIP
    >>> step = gp.plan(state, [2], [Outside(index=0, position=x[0], planned=x[0]), ...])
    """

    def __init__(
        self,
        scenario: Scenario,
        base: str | type | None = None,
        *,
        prune: bool = True,
        **settings: Any,
    ):
        self.scenario = scenario
        self.cls, defaults = planner_defaults(scenario, base)
        if not getattr(self.cls, "splittable", True):
            # Its model is built once per shape with the zones as constants: a group's zones
            # change every step (the comm bound, the sliced ε), which that model would miss.
            rule = "cannot plan a group: its model holds the zones as constants"
            raise SettingsError("base", self.cls.name, rule)
        merged = {**defaults, **settings}
        merged.pop(FAILURE_AWARE, None)  # the closed loop's setting, not the base's
        self.engine_settings, self.own = split_settings(self.cls, merged)
        # Check the base's settings now (one error line before any work).
        team = self.cls.from_settings(scenario, **self.own)
        split = type(team).enforced_eps is not Formulation.enforced_eps
        self.prune = team.risk_model if prune and not split else None
        self.horizon = team.horizon  # a plan's reach: H steps
        self.models: dict[tuple, Any] = {}

    def formulation(self, local: Scenario):
        """A base formulation instance on ``local``."""
        return self.cls.from_settings(local, **self.own)

    def model(self, form, local: Scenario):
        """The convex model for ``local``'s shape, built on first use."""
        key = shape_key(local)
        if key not in self.models:
            self.models[key] = form.build(local)
        return self.models[key]

    def plan(
        self,
        state: StepState,
        members: Sequence[int],
        outside: Sequence[Outside],
        *,
        sensing: bool = True,
        iterate0: np.ndarray | None = None,
        extra: Sequence[SensingZone] = (),
    ) -> GroupStep:
        """The group's step from the team's ``state`` (module docstring).

        Parameters
        ----------
        state : StepState
            The team's state (positions of every robot, estimates, prior).
        members, outside, sensing
            As in :func:`~scp_dzone.problem.team.local_scenario`.
        iterate0 : ndarray (H·M_S, 2), optional
            The first iterate (default the base's own, u = 0 for one-step formulations).
        extra : sequence of SensingZone
            More zones for the group (``extra`` of
            :func:`~scp_dzone.problem.team.local_scenario`).
        """
        t0 = time.perf_counter()
        idx = np.asarray(members, dtype=int)
        local = local_scenario(
            self.scenario,
            idx,
            outside,
            x=state.x,
            sensing=sensing,
            prune=self.prune,
            prune_steps=self.horizon,
            extra=extra,
        )
        lstate = local_state(self.scenario, state, idx, outside)
        form = self.formulation(local)
        promise = form.promise()
        rows = None if promise is None else promise.rows
        settings = self.engine_settings
        if iterate0 is None:
            iterate0 = form.initial_iterate(lstate, None)
        initial = form.evaluate(lstate, iterate0).total_violation
        result, error = None, None
        if settings.infeasible == "escape":
            u_esc, inside = escape_control(local, lstate.x, rows)
            if inside.any():
                return self._fallback(form, local, lstate, idx, u_esc, "escape", None, initial, t0)
        try:
            result = form.engine()(form, self.model(form, local), lstate, iterate0, settings)
        except (np.linalg.LinAlgError, FloatingPointError, ArithmeticError) as exc:
            result, error = None, f"{type(exc).__name__}: {exc}"
        if result is None or result.status == "solver_failed":
            u_esc, inside = escape_control(local, lstate.x, rows)
            kind = "escape" if inside.any() else "zero"
            step = self._fallback(form, local, lstate, idx, u_esc, kind, result, initial, t0)
            if error is not None:
                step.info["error"] = error
            return step
        status = {"converged": "optimal"}.get(result.status, result.status)
        if initial > 0 and not status.startswith("fallback"):
            status = "elastic"
        return GroupStep(
            members=idx,
            u=form.control(result.iterate),
            plan=form.stages(result.iterate),
            status=status,
            iterations=result.iterations,
            violation=result.evaluation.total_violation,
            initial_violation=initial,
            solvers=result.solvers_used,
            solve_ms=1e3 * (time.perf_counter() - t0),
            local=local,
            scp=result,
        )

    def _fallback(self, form, local, lstate, idx, u, kind, result, initial, t0) -> GroupStep:
        iterate = form.iterate_from_control(u)
        return GroupStep(
            members=idx,
            u=np.asarray(u, dtype=float),
            plan=form.stages(iterate),
            status=kind,
            iterations=0 if result is None else result.iterations,
            violation=form.evaluate(lstate, iterate).total_violation,
            initial_violation=initial,
            solvers=[] if result is None else result.solvers_used,
            solve_ms=1e3 * (time.perf_counter() - t0),
            local=local,
            scp=result,
        )
