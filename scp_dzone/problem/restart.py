"""Engine wrapper: a second SCP start where the first run ends on an active danger row.

SCP from u = 0 converges to a local optimum. Where that optimum lies on a danger row, a
robot may have slid along the zone's boundary to one side while the other side is better
(the rows are non-convex in the positions: a zone is a hole in the plane). With
:class:`SecondStart`, a step

1. runs the wrapped engine from the planner's iterate;
2. if the result is feasible and a danger row is active at it (margin ≤ ``active_tol``),
   runs it again from the *escape start* (:func:`escape_start`): the first result with
   every robot of an active row at full speed away from that zone's mean, along the row's
   normal −a;
3. keeps the second result only if it is feasible and its true objective is lower.

Both runs are SCP on the same convex model, so the step keeps every guarantee of the
first (the second is taken only when feasible). The record concatenates the runs
(:func:`~scp_dzone.problem.certify.chain`), so ``iterations`` counts every convex solve;
``initial`` stays the first run's start (the ``"elastic"`` status reads it). The measured
cost and gain are in ``benchmarks/NOTES.md``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from scp_dzone.engine.iterate import SCPResult
from scp_dzone.engine.model import ConvexModel
from scp_dzone.engine.settings import SCPSettings
from scp_dzone.problem.certify import chain
from scp_dzone.problem.formulation import Engine, run_scp
from scp_dzone.problem.step import StepState

__all__ = ["ACTIVE_TOL", "SecondStart", "escape_start"]

#: A danger row with margin (distance units) at most this at the first result is active.
ACTIVE_TOL = 1e-6


def escape_start(form: Any, result: SCPResult, active_tol: float = ACTIVE_TOL):
    """The second start of the module docstring, or None where no row is active.

    Row r of stage h (stage-major, :meth:`~scp_dzone.problem.restriction.RowLayout.stages`)
    belongs to robot ``layout.robot[r mod n]`` at stage h; that robot's control at stage h
    becomes u_max·(−Σ a_r)/‖Σ a_r‖ over its active rows (a_r the row's direction at the
    result, pointing from the robot to the zone's mean), kept in the box.
    """
    layout = getattr(form, "layout", None)
    rows = getattr(result.evaluation, "rows", None)
    if layout is None or rows is None or not layout.n:
        return None
    active = np.flatnonzero(rows.margin <= active_tol)
    if not active.size:
        return None
    M, u_max = form.scenario.M, form.scenario.robots.u_max
    index = (active // layout.n) * M + layout.robot[active % layout.n]
    away = np.zeros((result.iterate.shape[0], 2))
    np.add.at(away, index, -rows.a[active])
    start = np.array(result.iterate, dtype=float)
    norm = np.linalg.norm(away, axis=1)
    moved = norm > 0
    start[moved] = u_max * away[moved] / norm[moved, None]
    return np.clip(start, -u_max, u_max)


@dataclass(frozen=True, kw_only=True)
class SecondStart:
    """The wrapper of the module docstring; call it like the engine it wraps.

    Parameters
    ----------
    engine : Engine
        The engine being wrapped.
    active_tol : float
        Margin at or below which a danger row counts as active.
    """

    engine: Engine = run_scp
    active_tol: float = ACTIVE_TOL

    def __call__(
        self,
        form: Any,
        model: ConvexModel,
        state: StepState,
        iterate0: np.ndarray,
        settings: SCPSettings,
    ) -> SCPResult:
        first = self.engine(form, model, state, iterate0, settings)
        if first.status == "solver_failed" or first.evaluation.total_violation > 0:
            return first
        start = escape_start(form, first, self.active_tol)
        if start is None:
            return first
        second = self.engine(form, model, state, start, settings)
        better = (
            second.status != "solver_failed"
            and second.evaluation.total_violation == 0
            and second.evaluation.objective < first.evaluation.objective
        )
        both = chain(first, second, initial=first.initial)
        if better:
            return replace(both, path=[*first.path, *second.path])
        return replace(
            both,
            iterate=first.iterate,
            evaluation=first.evaluation,
            status=first.status,
            path=first.path,
        )
