"""``deterministic``: the nominal zones only (the "distance" baseline).

::

    min_u  w1·Tr(P_{t+1}(x_{t+1})) + w2·Σ_i ‖u_i‖₂
    s.t.   ‖μ_l − x_{i,t+1}‖ ≥ r_l           (sensing zone l: the source at its mean)
           ‖μ_k − x_{i,t+1}‖ ≥ δ₂·c*_i        (comm zone k: the jammer at its mean)

Σ and ε are ignored: these are eqs. type_I_determin and type_II_determin with γ = 0
(:meth:`~scp_dzone.problem.restriction.RowLayout.nominal`). The frozen-direction half-space
aᵀ(μ − x) ≥ r with a = (μ − x^k)/‖μ − x^k‖ is a conservative restriction of the nominal
constraint (aᵀ(μ − x) ≤ ‖μ − x‖), so SCP keeps every iterate outside the nominal disks;
the chance constraints are not guaranteed. Not risk-aware. The separation and workspace
rows (:mod:`scp_dzone.problem.guards`) are kept when the scenario has them.

It is :class:`~scp_dzone.formulations.paper_baseline.PaperBaseline` with the nominal row layout: the
same objective model, blocks and SCP, only the rows' right-hand sides differ.
"""

from __future__ import annotations

from scp_dzone.scenario import Scenario

from .paper_baseline import PaperBaseline
from .tracking import TrackingSettings

__all__ = ["Deterministic"]


class Deterministic(PaperBaseline):
    """eq. opt_approx with the nominal zones (module docstring)."""

    name = "deterministic"
    Settings = TrackingSettings
    risk_aware = False

    def __init__(self, scenario: Scenario, settings: TrackingSettings):
        super().__init__(scenario, settings)
        self.layout = self.layout.nominal()
