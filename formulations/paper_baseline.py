"""``paper-baseline``: the paper's one-step problem, eq. opt_approx, solved by SCP.

::

    min_u  w1·Tr(P_{t+1}(x_{t+1})) + w2·Σ_i ‖u_i‖₂
    s.t.   x_{t+1} = Φ x_t + Λ u_t,  |u|∞ ≤ u_max,
           g_{S_l}(x_{i,t+1}) ≥ 0 (eq. type_I_determin),
           h_{C_k}(x_{i,t+1}) ≥ 0 (eq. type_II_determin),
           ‖x_i − x_j‖ ≥ d, x in the workspace (when the scenario asks: scp_dzone.problem.guards).

The objective model is the tracking kit's (:mod:`~scp_dzone.formulations.tracking`: trace surrogate,
curvature, effort); the danger constraints are the frozen-direction restriction of
:mod:`scp_dzone.problem.restriction` with elastic slacks
(:class:`~scp_dzone.problem.restriction.DangerRows`).
Every point the restriction admits satisfies the chance constraints: risk-aware.

The class is written for a horizon of H stages (:mod:`~scp_dzone.formulations.multi_step` sets H and
the stage weights); here H = 1.
"""

from __future__ import annotations

import numpy as np

from scp_dzone.engine.blocks import ModelBuilder
from scp_dzone.engine.model import ConvexModel
from scp_dzone.problem.formulation import Engine, Formulation, run_scp
from scp_dzone.problem.guards import guard_layout, guard_violation
from scp_dzone.problem.restart import SecondStart
from scp_dzone.problem.restriction import DangerRows, row_layout, violation
from scp_dzone.problem.risk_model import Promise
from scp_dzone.problem.step import StepState
from scp_dzone.scenario import Scenario

from .horizon import control_map
from .tracking import (
    TrackingEvaluation,
    TrackingLinearization,
    TrackingSettings,
    add_tracking_blocks,
    evaluate_objective,
    linearize_trace,
    stage_rows,
)

__all__ = ["PaperBaseline", "PaperBaselineSettings"]

#: The settings of ``paper-baseline`` are those of the tracking objective model.
PaperBaselineSettings = TrackingSettings


class PaperBaseline(Formulation):
    """The paper's one-step formulation (eq. opt_approx) with the frozen-direction restriction."""

    name = "paper-baseline"
    Settings = TrackingSettings
    risk_aware = True

    def __init__(self, scenario: Scenario, settings: TrackingSettings):
        super().__init__(scenario, settings)
        self.layout = row_layout(
            scenario, risk_model=self.risk_model, eps=self.enforced_eps(scenario)
        )
        self.guards = guard_layout(scenario)
        dyn = scenario.dynamics
        self.B = control_map(self.horizon, scenario.M, dyn.Phi, dyn.Lambda)

    def promise(self) -> Promise | None:
        return Promise(rows=self.layout) if self.layout.n else None

    def engine(self) -> Engine:
        """The plain SCP engine, or with ``second_start`` that engine wrapped in
        :class:`~scp_dzone.problem.restart.SecondStart`."""
        return SecondStart() if self.settings.second_start else run_scp

    def stage_weights(self) -> tuple[np.ndarray, np.ndarray]:
        """Weights (H,) of each stage's trace and effort in the objective."""
        return np.ones(self.horizon), np.ones(self.horizon)

    def _weights(self) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`stage_weights`, made once (the SCP loop asks at every evaluation)."""
        weights = self.__dict__.get("_stage_weights")
        if weights is None:
            weights = self.__dict__["_stage_weights"] = self.stage_weights()
        return weights

    def evaluate(self, state: StepState, iterate: np.ndarray, at=None) -> TrackingEvaluation:
        X, hz, objective = evaluate_objective(self, state, iterate, *self._weights())
        rows = stage_rows(self.layout, X, None if at is None else at.directions)
        viol = np.zeros(0) if rows is None else violation(rows.margin)
        guards, g_viol = guard_violation(self.guards, X)
        return TrackingEvaluation(
            objective=objective,
            violation=np.concatenate([viol, g_viol]),
            X=X,
            horizon=hz,
            rows=rows,
            guards=guards,
        )

    def linearize(
        self, state: StepState, iterate: np.ndarray, evaluation: TrackingEvaluation
    ) -> TrackingLinearization:
        rows = evaluation.rows
        return TrackingLinearization(
            iterate=np.asarray(iterate, dtype=float).reshape(-1, 2),
            positions=evaluation.X.reshape(-1, 2),
            trace=linearize_trace(
                self, state, evaluation.horizon, self.B, self._weights()[0], iterate
            ),
            rows=rows,
            directions=None if rows is None else rows.a,
            guards=evaluation.guards,
        )

    def build(self, scenario: Scenario) -> ConvexModel:
        mb = ModelBuilder(self.horizon * scenario.M)
        dyn = add_tracking_blocks(mb, self, *self.stage_weights())
        if self.layout.n:
            DangerRows(mb, dyn.x, layout=self.layout, H=self.horizon, M=scenario.M)
        return mb.build()
