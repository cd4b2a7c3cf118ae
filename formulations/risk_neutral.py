"""``risk-neutral``: the paper's objective with no danger constraints.

::

    min_u  w1·Tr(P_{t+1}(x_{t+1})) + w2·Σ_i ‖u_i‖₂   s.t.  x_{t+1} = Φ x_t + Λ u_t, |u|∞ ≤ u_max

The tracking optimum a risk-aware planner gives up: the gap between its trace and
``paper-baseline``'s is the price of safety. Not risk-aware (it ignores the zones); the
separation and workspace rows (:mod:`scp_dzone.problem.guards`) are kept when the scenario has them.
"""

from __future__ import annotations

import numpy as np

from scp_dzone.engine.blocks import ModelBuilder
from scp_dzone.engine.model import ConvexModel
from scp_dzone.problem.formulation import Formulation
from scp_dzone.problem.guards import guard_layout, guard_violation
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
)

__all__ = ["RiskNeutral"]

ONE_STAGE = np.ones(1)  # stage weights of the one-step problem


class RiskNeutral(Formulation):
    """eq. opt_approx without the danger constraints (module docstring)."""

    name = "risk-neutral"
    Settings = TrackingSettings
    risk_aware = False

    def __init__(self, scenario: Scenario, settings: TrackingSettings):
        super().__init__(scenario, settings)
        self.B = control_map(1, scenario.M, scenario.dynamics.Phi, scenario.dynamics.Lambda)
        self.guards = guard_layout(scenario)

    def evaluate(self, state: StepState, iterate: np.ndarray, at=None) -> TrackingEvaluation:
        X, hz, objective = evaluate_objective(self, state, iterate)
        guards, viol = guard_violation(self.guards, X)
        return TrackingEvaluation(
            objective=objective, violation=viol, X=X, horizon=hz, guards=guards
        )

    def linearize(
        self, state: StepState, iterate: np.ndarray, evaluation: TrackingEvaluation
    ) -> TrackingLinearization:
        return TrackingLinearization(
            iterate=iterate,
            positions=evaluation.X.reshape(-1, 2),
            trace=linearize_trace(self, state, evaluation.horizon, self.B, ONE_STAGE, iterate),
            guards=evaluation.guards,
        )

    def build(self, scenario: Scenario) -> ConvexModel:
        mb = ModelBuilder(scenario.M)
        add_tracking_blocks(mb, self, ONE_STAGE, ONE_STAGE)
        return mb.build()
