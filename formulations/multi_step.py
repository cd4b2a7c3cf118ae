"""``multi-step``: receding-horizon planning over H control steps, solved by SCP.

::

    min_{u_t … u_{t+H−1}}  Σ_h γ^{h−1}·(c_h·w1·Tr(P_{t+h}) + w2·Σ_i ‖u_{i,t+h−1}‖₂)
    s.t.   x_{t+h} = Φ x_{t+h−1} + Λ u_{t+h−1},  |u|∞ ≤ u_max,
           the danger constraints (eqs. type_I_determin, type_II_determin) at every x_{t+h},

with the targets predicted by the estimator's random walk (the mean stays, the covariance
grows by Q each stage) and the information accumulated along the planned path,
P_{t+h}⁻¹ = (P_{t+h−1} + Q)⁻¹ + Σ_i Hᵀ R⁻¹ H (x_{t+h}) (:mod:`~scp_dzone.formulations.horizon`).
c_h = 1 for every stage (``stage_cost="sum"``) or only for the last
(``stage_cost="terminal"``, as the authors' code does); γ is ``discount``.

The convex model is :class:`~scp_dzone.formulations.paper_baseline.PaperBaseline`'s over all stages:
the trace model is taken w.r.t. every stage's position through the recursion, and each
stage's danger rows are the frozen-direction restriction at that stage's iterate. Its
curvature term is by default per stage, on the positions (``curvature="stage"``,
:class:`~scp_dzone.engine.blocks.StageCurvature`): the dense factor over all controls made the
cone program's constraint matrix 70 % curvature at H = 5 and cost more solves, not fewer
(benchmarks/NOTES.md). With H = 1 it is ``paper-baseline``.

Receding horizon: the first control is executed; the next step starts from the previous
plan shifted by one stage (zeros appended) when that is feasible in the new state, else
from u = 0 (which keeps the robots where they are: feasible whenever the start is, with
Φ = I). The engine steps the stage-major stack of the controls, shape (H·M, 2) (a 3-D cvxpy
variable would switch cvxpy to its slower SciPy canonicalisation); the plan in
:attr:`~scp_dzone.loop.planner.PlanStep.plan` is (H, M, 2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from scp_dzone.errors import SettingsError
from scp_dzone.problem.guards import guard_violation
from scp_dzone.problem.restriction import FEASIBILITY_TOL
from scp_dzone.problem.step import StepState

from .paper_baseline import PaperBaseline
from .tracking import TrackingSettings, stage_rows

__all__ = ["MultiStep", "MultiStepSettings"]


@dataclass(frozen=True, kw_only=True)
class MultiStepSettings(TrackingSettings):
    """Settings of ``multi-step``: those of ``paper-baseline`` and

    Parameters
    ----------
    horizon : int
        H ≥ 1, the number of planned control steps.
    stage_cost : {"sum", "terminal"}
        Trace term at every stage, or only at the last one (the authors' code).
    discount : float
        γ in (0, 1]: stage h's cost (trace and effort) is weighted by γ^{h−1}.
    curvature : {"stage", "hessian", "none"}
        As for ``paper-baseline``, with ``"stage"`` the default here: per-stage blocks of
        the trace Hessian w.r.t. the positions, sparse in the cone program; ``"hessian"``
        is the dense (2HM)² factor w.r.t. the controls (benchmarks/NOTES.md has both).
    """

    curvature: str = "stage"
    horizon: int = 3
    stage_cost: str = "sum"
    discount: float = 1.0

    def __post_init__(self) -> None:
        super().__post_init__()
        h = self.horizon
        if isinstance(h, bool) or not isinstance(h, int) or h < 1:
            raise SettingsError("horizon", h, "must be an integer >= 1")
        if self.stage_cost not in ("sum", "terminal"):
            raise SettingsError("stage_cost", self.stage_cost, "must be 'sum' or 'terminal'")
        if (
            isinstance(self.discount, bool)
            or not isinstance(self.discount, float | int)
            or not (math.isfinite(self.discount) and 0 < self.discount <= 1)
        ):
            raise SettingsError("discount", self.discount, "must be a number in (0, 1]")


class MultiStep(PaperBaseline):
    """Receding-horizon SCP over H stages (module docstring); H = 1 is ``paper-baseline``."""

    name = "multi-step"
    Settings = MultiStepSettings

    @property
    def horizon(self) -> int:
        return self.settings.horizon

    def stage_weights(self) -> tuple[np.ndarray, np.ndarray]:
        s = self.settings
        gamma = float(s.discount) ** np.arange(s.horizon)
        trace = gamma.copy()
        if s.stage_cost == "terminal":
            trace[:-1] = 0.0
        return trace, gamma

    def initial_iterate(self, state: StepState, previous: Any) -> np.ndarray:
        """The previous plan shifted by one stage (zeros last) if it is feasible now, else 0."""
        H, M = self.horizon, self.scenario.M
        zeros = np.zeros((H * M, 2))
        plan = getattr(previous, "plan", None)
        if plan is None or np.shape(plan) != (H, M, 2) or H == 1:
            return zeros
        shifted = np.concatenate([np.asarray(plan, dtype=float)[1:], np.zeros((1, M, 2))])
        shifted = shifted.reshape(H * M, 2)
        if not np.all(np.abs(shifted) <= self.scenario.robots.u_max):
            return zeros
        # The paper's directions only: what the engine's first evaluation will use.
        X = self.path(state, shifted)
        rows = stage_rows(self.layout, X, None)
        if rows is not None and np.any(rows.margin < -FEASIBILITY_TOL):
            return zeros
        if guard_violation(self.guards, X)[1].any():
            return zeros
        return shifted
