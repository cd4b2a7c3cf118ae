"""Failure-aware planning: the team plans around its lost sensors and jammed robots.

With ``[planner] failure_aware = true`` (it needs ``[simulation] danger = "realised"``) the
closed loop tells the planner at every step t what the robots themselves know of the danger
at their current positions: whose sensor is lost (``sensor_ok`` of
:class:`~scp_dzone.loop.danger.DangerStep`) and who is jammed (inside a comm zone's true
jamming disk, :func:`~scp_dzone.loop.danger.zone_events`: this step it neither delivers a
measurement nor sends or receives a message). Then the team splits into groups
(:func:`plan_groups`):

* the robots with a working sensor that are not jammed plan together with the planner's
  formulation (the base formulation);
* every other robot plans alone: a jammed robot from what it last received (its teammates'
  last broadcast positions and plans), a robot without a sensor with no information of its
  own in the predicted trace (it still moves and keeps its chance constraints);
* each group sees the teammates outside it only through what it last received, as the team
  primitive (:mod:`scp_dzone.problem.team`) describes: the information of an outside teammate
  that has a sensor enters the prior at its last broadcast planned position, a lost sensor
  adds nothing, and the comm constraint is kept conservative whatever an outside teammate
  does within its control box since its last broadcast. So every executed step keeps each
  robot's exact risk at most its ε, as the base formulation's step does.

**Hazards.** A lost sensor also says where the danger is. With a persistent source
(``[simulation] source = "per-run"``), a robot whose sensor failed at x_f inside sensing zone
l tells the team that the source lies within r_l of x_f, so a robot farther than 2·r_l from
x_f cannot be hit by it. Every group with a working sensor then keeps that clearance (and,
when sensors recover, ``sensor_failure = "while-inside"``, every group): a sensing zone of
radius 2·r_l centred at x_f with a vanishing covariance (:data:`HAZARD_COV`), added to the
zones it plans with. An added constraint only shrinks the feasible set, so every promise of the
scenario's own zones holds as before; a robot that is nearer than the clearance when it is
learnt is moved out by the elastic mode (the scenario's rows stay hard there). With
``"per-step"`` sources a hit says nothing about the next draw, and nothing is learnt.

When nobody has been hit the team is one group and the step is
:meth:`~scp_dzone.loop.planner.Planner.plan`'s, bit for bit: a failure-aware run equals the
unaware one up to its first failure.

**Broadcasts.** A robot that is not jammed at step s broadcasts its position x_s, whether its
sensor works, and its plan (the planned positions of its H stages) made at s; a robot that is
not jammed at s receives every broadcast of s. The start positions are known to every robot
(a broadcast of step 0 with a plan that stays put). Planning is simultaneous, so a group
knows an outside teammate's plan of the previous broadcast only. The estimate (ẑ, P) is the
team's one filter (the simulator runs one); a jammed robot uses it as it stands.

The per-step record is the ``group`` column of the robots frame: the lowest robot index of
the group that planned the robot's control (−1 at the initial state).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from scp_dzone.loop.danger import DangerStep
from scp_dzone.loop.planner import Planner, PlanStep
from scp_dzone.loop.team import GroupPlanner
from scp_dzone.problem.step import StepState, next_positions, paper_objective
from scp_dzone.problem.team import Outside, sliced_zone
from scp_dzone.scenario import SensingZone

__all__ = ["GROUP", "HAZARD_COV", "Broadcast", "FailureAware", "jammed_robots", "plan_groups"]

#: The robots-frame column (and ``PlanStep.info`` key) naming each robot's group.
GROUP = "group"

#: Covariance (·I) of a hazard's zone: its source is the failure point, so the row is the
#: clearance ‖x − x_f‖ ≥ 2 r_l up to Φ⁻¹(1 − ε)·1e-4.
HAZARD_COV = 1e-8

#: How a combined step's status is chosen: the first of these that some group has, else
#: the main group's (a fallback anywhere is what the record must show).
_STATUS_ORDER = ("zero", "escape", "elastic", "radius_min", "max_iterations")


def plan_groups(sensor_ok: np.ndarray, jammed: np.ndarray) -> list[np.ndarray]:
    """The groups that plan together: the robots with a sensor that are not jammed, then
    every other robot alone; each an ascending index array, in order of their first robot.

    Parameters
    ----------
    sensor_ok, jammed : ndarray of bool (M,)
    """
    sensor_ok = np.asarray(sensor_ok, dtype=bool)
    jammed = np.asarray(jammed, dtype=bool)
    together = np.flatnonzero(sensor_ok & ~jammed)
    alone = [np.array([i]) for i in np.flatnonzero(~(sensor_ok & ~jammed))]
    groups = ([together] if together.size else []) + alone
    return sorted(groups, key=lambda g: int(g[0]))


@dataclass(frozen=True, kw_only=True)
class Broadcast:
    """What robot k last sent: at ``step``, its position ``x`` (2,), whether its sensor
    worked (``sensing``) and the positions its plan of that step reaches at each stage,
    ``path`` (H, 2)."""

    step: int
    x: np.ndarray
    sensing: bool
    path: np.ndarray

    def predicted(self, t: int) -> np.ndarray:
        """Its planned position at step t + 1 (the last planned one once the plan ends)."""
        h = min(t - self.step, len(self.path) - 1)
        return self.path[max(h, 0)]


def jammed_robots(scenario: Any, danger: DangerStep) -> np.ndarray:
    """Robots inside some comm zone's true jamming disk at this step, (M,) bool."""
    L = len(scenario.sensing_zones)
    return np.asarray(danger.inside[:, L:].any(axis=1), dtype=bool)


class FailureAware:
    """The failure-aware planning of one run (module docstring); the closed loop makes one
    per run around its planner.

    Parameters
    ----------
    planner : Planner
        The team's planner: its formulation is the base one, and its
        :meth:`~scp_dzone.loop.planner.Planner.plan` plans the step whenever nobody has
        been hit.
    """

    def __init__(self, planner: Planner):
        self.planner = planner
        sc = planner.scenario
        self.scenario = sc
        H = planner.formulation.horizon
        start = np.asarray(sc.robots.start, dtype=float)
        #: Per robot, its broadcasts so far (the first: the common knowledge of the start).
        self.log: list[list[Broadcast]] = [
            [Broadcast(step=0, x=start[k], sensing=True, path=np.repeat(start[k][None], H, 0))]
            for k in range(sc.M)
        ]
        #: Per robot, the steps at which it received the team's broadcasts.
        self.heard: list[set[int]] = [set() for _ in range(sc.M)]
        # The groups' steps: the base formulation with the planner's settings, one model per
        # group shape. No zone is left out (``prune``), so a group plans with every zone the
        # team does.
        values = {
            f.name: getattr(obj, f.name)
            for obj in (planner.settings, planner.formulation.settings)
            for f in dataclasses.fields(obj)
        }
        self.groups = GroupPlanner(sc, type(planner.formulation), prune=False, **values)
        # Whether the last step was planned in groups (the team's warm start is then stale).
        self._split = False
        #: A persistent source (``[simulation] source = "per-run"``) stays where it hit.
        self.persistent = sc.simulation.source == "per-run"
        #: The clearances learnt from lost sensors, as sensing zones (ε per team robot).
        self.hazards: list[SensingZone] = []
        # A lost sensor stays lost (``sensor_failure = "permanent"``).
        self.permanent = sc.simulation.sensor_failure == "permanent"
        self._sensing = np.ones(sc.M, dtype=bool)

    # -- what a robot knows -------------------------------------------------------------
    def last_broadcast(self, k: int, heard: set[int]) -> Broadcast:
        """Robot k's latest broadcast of one of the steps ``heard`` (else the start)."""
        for b in reversed(self.log[k][1:]):
            if b.step in heard:
                return b
        return self.log[k][0]

    def outside_of(
        self, members: np.ndarray, t: int, x: np.ndarray, sensor_ok: np.ndarray, jammed: np.ndarray
    ) -> list[Outside]:
        """What the group ``members`` knows at step t of every teammate outside it.

        A group that is not jammed receives the broadcasts of step t: the current position
        of every teammate that is not jammed (staleness 0) and whether its sensor works;
        their plans of step t are made at the same time, so the planned positions come from
        the broadcasts before. Of a jammed teammate, and of everyone when the group is jammed
        (a lone robot), it knows the last broadcast that one of its members received."""
        receives = not jammed[members].any()
        heard = set().union(*(self.heard[i] for i in members))
        out = []
        for k in range(self.scenario.M):
            if k in members:
                continue
            if receives and not jammed[k]:
                before = self.last_broadcast(k, heard)
                out.append(
                    Outside(
                        index=k,
                        position=x[k],
                        planned=before.predicted(t),
                        staleness=0,
                        sensing=bool(sensor_ok[k]),
                    )
                )
                continue
            b = self.last_broadcast(k, heard)
            out.append(
                Outside(
                    index=k,
                    position=b.x,
                    planned=b.predicted(t),
                    staleness=t - b.step,
                    sensing=b.sensing,
                )
            )
        return out

    def plan(
        self, t: int, x: np.ndarray, z_hat: np.ndarray, P: np.ndarray, danger: DangerStep
    ) -> PlanStep:
        """Plan step t from positions ``x`` and the team's estimate, given the danger the
        robots know at ``x`` (``danger``: the tracker's record of this step).

        Returns
        -------
        PlanStep
            The team's step; ``info["group"]`` (M,) is each robot's group (its lowest
            robot index) and ``info["groups"]`` the groups as lists. Its status is the worst
            of the groups' (a fallback, then elastic, then an early stop; else the first
            group's), its iterations, violation and failed solves the groups' sums.
        """
        t0 = time.perf_counter()
        sc, M = self.scenario, self.scenario.M
        x = np.asarray(x, dtype=float)
        sensor_ok = np.asarray(danger.sensor_ok, dtype=bool)
        jammed = jammed_robots(sc, danger)
        groups = plan_groups(sensor_ok, jammed)
        label = np.empty(M, dtype=int)
        for g in groups:
            label[g] = g[0]
        self._learn_hazards(x, sensor_ok, danger)
        if len(groups) == 1 and sensor_ok.all() and not self.hazards:
            # Nobody is hit: the team's own step (the warm start only if the last was too).
            step = self.planner.plan(x, z_hat, P, warm_start=not self._split)
            self._split = False
            step.info.update({GROUP: label, "groups": [g.tolist() for g in groups]})
            self._broadcast(t, x, sensor_ok, jammed, self._paths(x, step.plan))
            return step
        self._split = True
        state = StepState.from_arrays(sc, x, z_hat, P)
        H = self.planner.formulation.horizon
        U = np.zeros((H, M, 2))
        steps = []
        for g in groups:
            outside = self.outside_of(g, t, x, sensor_ok, jammed)
            sensing = bool(sensor_ok[g].any())
            # A sensor lost for good has nothing left to lose to a sensing source: the
            # clearances are for the robots that still sense (or may again).
            keeps = sensing or not self.permanent
            hazards = [sliced_zone(h, g) for h in self.hazards] if keeps else []
            step = self.groups.plan(state, g, outside, sensing=sensing, extra=hazards)
            U[:, g] = step.plan
            steps.append(step)
        u = U[0]
        statuses = [s.status for s in steps]
        status = next((s for s in _STATUS_ORDER if s in statuses), statuses[0])
        status = next((s for s in statuses if s.startswith("fallback")), status)
        errors = [str(s.info["error"]) for s in steps if "error" in s.info]
        info: dict[str, Any] = {
            GROUP: label,
            "groups": [g.tolist() for g in groups],
            "failed_solves": sum(0 if s.scp is None else s.scp.failed_solves for s in steps),
        }
        if errors:
            info["error"] = "; ".join(errors)
        team = PlanStep(
            u=u,
            objective=paper_objective(sc, state, u),
            x_next=next_positions(sc, x, u),
            status=status,
            iterations=sum(s.iterations for s in steps),
            violation=float(sum(s.violation for s in steps)),
            solve_ms=1e3 * (time.perf_counter() - t0),
            solvers=sorted({v for s in steps for v in s.solvers}),
            plan=U,
            scp=None,
            info=info,
        )
        self._broadcast(t, x, sensor_ok, jammed, self._paths(x, U))
        return team

    def _learn_hazards(self, x: np.ndarray, sensor_ok: np.ndarray, danger: DangerStep) -> None:
        """A sensor newly lost inside sensing zone l at x_f: with a persistent source, the
        source lies within r_l of x_f, so no robot farther than 2 r_l from x_f can be hit
        there again (module docstring)."""
        lost = self._sensing & ~sensor_ok
        self._sensing = sensor_ok.copy()
        if not self.persistent or not lost.any():
            return
        for k in np.flatnonzero(lost):
            for zone, hit in zip(self.scenario.sensing_zones, danger.inside[k], strict=False):
                # A second failure at the same place adds nothing (and no model shape).
                if hit and not any(
                    h.radius == 2.0 * zone.radius
                    and np.linalg.norm(h.mean - x[k]) <= 0.1 * zone.radius
                    for h in self.hazards
                ):
                    self.hazards.append(
                        SensingZone(
                            mean=x[k].copy(),
                            cov=HAZARD_COV * np.eye(2),
                            radius=2.0 * zone.radius,
                            eps=zone.eps,
                        )
                    )

    def _paths(self, x: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Positions x_{t+1} … x_{t+H} of every robot under the planned controls, (H, M, 2)."""
        X, pos = np.empty(U.shape), x
        for h in range(U.shape[0]):
            pos = X[h] = next_positions(self.scenario, pos, U[h])
        return X

    def _broadcast(
        self, t: int, x: np.ndarray, sensor_ok: np.ndarray, jammed: np.ndarray, X: np.ndarray
    ) -> None:
        """Every robot that is not jammed sends its position and plan of step t, and hears
        the others'."""
        for k in np.flatnonzero(~jammed):
            self.log[k].append(
                Broadcast(step=t, x=x[k].copy(), sensing=bool(sensor_ok[k]), path=X[:, k].copy())
            )
            self.heard[k].add(t)
