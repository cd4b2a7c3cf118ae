"""The base class every formulation derives from: settings, fixed hooks, shared defaults.

The hooks (cvxportfolio's estimator pattern, DESIGN §5):

* ``__init__`` stores the scenario and the settings, nothing else;
* :meth:`Formulation.build` builds the parametrised (DPP) cvxpy problem, once per shape;
* :meth:`Formulation.set_parameters` sets its parameter values at an iterate;
* :meth:`Formulation.evaluate` gives the true non-convex objective and constraint
  violations at a candidate (what the SCP ratio test trusts).

An iterate is the array the model's ``du`` variable steps; one-step formulations use the
controls u (M, 2). Formulations with a longer decision override :meth:`control`,
:meth:`iterate_from_control` and :meth:`initial_iterate`.
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

import numpy as np

from scp_dzone.errors import SettingsError
from scp_dzone.planner import StepState, next_positions
from scp_dzone.scenario import Scenario
from scp_dzone.scp import ConvexModel, Evaluation, SCPResult, SCPSettings, solve_scp

__all__ = ["Formulation", "NoSettings"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class NoSettings:
    """A formulation without settings of its own."""


class Formulation:
    """Base class of the pluggable formulations (see the module docstring for the hooks).

    Subclasses set :attr:`name` (the registry key) and :attr:`Settings` (a keyword-only
    dataclass whose ``__post_init__`` validates with :class:`SettingsError`).
    """

    name: ClassVar[str] = ""
    Settings: ClassVar[type] = NoSettings

    def __init__(self, scenario: Scenario, settings: Any):
        self.scenario = scenario
        self.settings = settings

    @classmethod
    def from_settings(cls, scenario: Scenario, **values: Any) -> Formulation:
        """Build from keyword settings; an unknown key is a one-line SettingsError."""
        allowed = [f.name for f in dataclasses.fields(cls.Settings)]
        for key, value in values.items():
            if key not in allowed:
                rule = (
                    f"not a setting of {cls.name!r}; its settings: {', '.join(allowed)}"
                    if allowed
                    else f"{cls.name!r} takes no settings"
                )
                raise SettingsError(key, value, rule + " (engine settings: see SCPSettings)")
        return cls(scenario, cls.Settings(**values))

    # -- hooks ---------------------------------------------------------------------
    def build(self, scenario: Scenario) -> ConvexModel:
        """Build the parametrised convex model for the scenario's shape."""
        raise NotImplementedError

    def set_parameters(
        self, model: ConvexModel, state: StepState, iterate: np.ndarray, evaluation: Evaluation
    ) -> None:
        """Set the model's parameters at ``iterate`` (``evaluation`` is its true value)."""
        raise NotImplementedError

    def set_radius(self, model: ConvexModel, radius: float) -> None:
        """Set the trust-region radius η (after :meth:`set_parameters` at this iterate)."""
        model.radius.value = radius

    def evaluate(self, state: StepState, iterate: np.ndarray) -> Evaluation:
        """True objective and constraint violations at ``iterate``."""
        raise NotImplementedError

    # -- shared defaults -----------------------------------------------------------
    def initial_iterate(self, state: StepState, previous: Any) -> np.ndarray:
        """Start from u = 0: a feasible iterate whenever the current position is feasible
        (with Φ = I), which is what keeps the restriction conservative from the start.

        (Warm-starting from the previous step's controls was measured on the built-in
        scenarios, 60 steps: no fewer iterations, so the simpler start stays.)
        """
        return np.zeros((self.scenario.M, 2))

    def control(self, iterate: np.ndarray) -> np.ndarray:
        """The controls to execute now, (M, 2)."""
        return np.asarray(iterate, dtype=float).reshape(self.scenario.M, 2)

    def iterate_from_control(self, u: np.ndarray) -> np.ndarray:
        """An iterate whose first control is ``u`` (for fallbacks)."""
        return np.asarray(u, dtype=float).reshape(self.scenario.M, 2)

    def next_positions(self, state: StepState, u: np.ndarray) -> np.ndarray:
        return next_positions(self.scenario, state.x, u)

    def solve(
        self, model: Any, state: StepState, iterate0: np.ndarray, settings: SCPSettings
    ) -> SCPResult:
        """Solve the step from ``iterate0``: the SCP engine, unless a formulation (the
        reference NLP) hands the problem to another solver."""
        return solve_scp(self, model, state, iterate0, settings, u_max=self.scenario.robots.u_max)

    def finalize(self, state: StepState, result: SCPResult) -> SCPResult:
        """Post-process the engine's result (e.g. a conservative fallback); default as is."""
        return result
