"""``deterministic``: the nominal zones only (the "distance" baseline).

    min_u  w1·Tr(P_{t+1}(x_{t+1})) + w2·Σ_i ‖u_i‖₂
    s.t.   ‖μ_l − x_{i,t+1}‖ ≥ r_l           (sensing zone l: the source at its mean)
           ‖μ_k − x_{i,t+1}‖ ≥ δ₂·c*_i        (comm zone k: the jammer at its mean)

Σ and ε are ignored: these are eqs. type_I_determin and type_II_determin with γ = 0
(:meth:`~scp_dzone.restriction.RowLayout.nominal`). The frozen-direction half-space
aᵀ(μ − x) ≥ r with a = (μ − x^k)/‖μ − x^k‖ is a conservative restriction of the nominal
constraint (aᵀ(μ − x) ≤ ‖μ − x‖), so SCP keeps every iterate outside the nominal disks;
the chance constraints are not guaranteed. Not risk-aware. The separation and workspace
rows (:mod:`scp_dzone.guards`) are kept when the scenario has them.
"""

from __future__ import annotations

import numpy as np

from scp_dzone.blocks import ModelBuilder
from scp_dzone.formulation import Formulation
from scp_dzone.guards import guard_layout, guard_violation
from scp_dzone.problem import StepState
from scp_dzone.restriction import DangerRows, row_layout, violation
from scp_dzone.scenario import Scenario
from scp_dzone.scp import ConvexModel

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

__all__ = ["Deterministic"]

ONE_STAGE = np.ones(1)  # stage weights of the one-step problem


class Deterministic(Formulation):
    """eq. opt_approx with the nominal zones (module docstring)."""

    name = "deterministic"
    Settings = TrackingSettings
    risk_aware = False

    def __init__(self, scenario: Scenario, settings: TrackingSettings):
        super().__init__(scenario, settings)
        self.layout = row_layout(scenario).nominal()
        self.B = control_map(1, scenario.M, scenario.dynamics.Phi, scenario.dynamics.Lambda)
        self.guards = guard_layout(scenario)

    def evaluate(self, state: StepState, iterate: np.ndarray, at=None) -> TrackingEvaluation:
        X, hz, objective = evaluate_objective(self, state, iterate)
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
            iterate=iterate,
            positions=evaluation.X.reshape(-1, 2),
            trace=linearize_trace(self, state, evaluation.horizon, self.B, ONE_STAGE, iterate),
            rows=rows,
            directions=None if rows is None else rows.a,
            guards=evaluation.guards,
        )

    def build(self, scenario: Scenario) -> ConvexModel:
        mb = ModelBuilder(scenario.M)
        dyn = add_tracking_blocks(mb, self, ONE_STAGE, ONE_STAGE)
        if self.layout.n:
            DangerRows(mb, dyn.x, layout=self.layout, H=1, M=scenario.M)
        return mb.build()
