"""Failure-aware planning: the team plans around its lost sensors and jammed robots.

With ``[planner] failure_aware = true`` (it needs ``[simulation] danger = "realised"``) the
closed loop tells the planner at every step t what the robots themselves know of the danger
at their current positions: whose sensor is lost (:attr:`DangerStep.sensor_ok
<scp_dzone.loop.danger.DangerStep>`) and who is jammed (inside a comm zone's true jamming
disk, :func:`~scp_dzone.loop.danger.zone_events`: this step it neither delivers a
measurement nor sends or receives a message). Then the team splits into groups
(:func:`plan_groups`):

* the robots with a working sensor that are not jammed plan together with the planner's
  formulation (the base formulation);
* every other robot plans alone: a jammed robot from what it last received (its teammates'
  last broadcast positions and plans), a robot without a sensor with no information of its
  own in the predicted trace (it still moves and keeps its chance constraints);
* each group sees the teammates outside it only through what it last received, as the team
  primitive (:mod:`scp_dzone.loop.team`) describes: the information of an outside teammate
  that has a sensor enters the prior at its last broadcast planned position, a lost sensor
  adds nothing, and the comm constraint is kept conservative whatever an outside teammate
  does within its control box since its last broadcast. So every executed step keeps each
  robot's exact risk at most its ε, as the base formulation's step does.

When nobody is hit the team is one group and the step is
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

from dataclasses import dataclass
from typing import Any

import numpy as np

from scp_dzone.loop.danger import DangerStep
from scp_dzone.loop.planner import Planner, PlanStep

__all__ = ["GROUP", "Broadcast", "FailureAware", "plan_groups"]

#: The robots-frame column (and :attr:`PlanStep.info` key) naming each robot's group.
GROUP = "group"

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
        The team's planner: its formulation is the base one, and its :meth:`Planner.plan`
        plans the step whenever nobody is hit.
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
        #: Per robot, the last step at which it received the team's broadcasts.
        self.heard = np.zeros(sc.M, dtype=int)

    # -- what a robot knows -------------------------------------------------------------
    def last_broadcast(self, k: int, until: int) -> Broadcast:
        """Robot k's latest broadcast of a step ≤ ``until``."""
        for b in reversed(self.log[k]):
            if b.step <= until:
                return b
        return self.log[k][0]

    def plan(
        self, t: int, x: np.ndarray, z_hat: np.ndarray, P: np.ndarray, danger: DangerStep
    ) -> PlanStep:
        """Plan step t from positions ``x`` and the team's estimate, given the danger the
        robots know at ``x`` (``danger``: the tracker's record of this step)."""
        raise NotImplementedError
