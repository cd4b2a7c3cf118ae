"""``risk-neutral``: the paper's objective with no danger constraints.

::

    min_u  w1·Tr(P_{t+1}(x_{t+1})) + w2·Σ_i ‖u_i‖₂   s.t.  x_{t+1} = Φ x_t + Λ u_t, |u|∞ ≤ u_max

The tracking optimum a risk-aware planner gives up: the gap between its trace and
``paper-baseline``'s is the price of safety. Not risk-aware (it ignores the zones).

It is :class:`~scp_dzone.formulations.paper_baseline.PaperBaseline` with no danger rows (an
empty row layout, :meth:`~scp_dzone.problem.restriction.RowLayout.empty`): the same objective
model, blocks and SCP, and the separation and workspace rows
(:mod:`scp_dzone.problem.guards`) when the scenario has them.
"""

from __future__ import annotations

from scp_dzone.scenario import Scenario

from .paper_baseline import PaperBaseline
from .tracking import TrackingSettings

__all__ = ["RiskNeutral"]


class RiskNeutral(PaperBaseline):
    """eq. opt_approx without the danger constraints (module docstring)."""

    name = "risk-neutral"
    Settings = TrackingSettings
    risk_aware = False

    def __init__(self, scenario: Scenario, settings: TrackingSettings):
        super().__init__(scenario, settings)
        self.layout = self.layout.empty()
