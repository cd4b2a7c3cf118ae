"""scp_dzone: risk-aware multi-robot target tracking with danger zones, by SCP.

The public API::

    import scp_dzone as sd
    scenario = sd.load_scenario("paper-mixed")          # a path or a built-in name
    planner = sd.Planner(scenario, formulation="paper-baseline")
    step = planner.plan(x, z_hat, P)                     # one control step
    run = sd.simulate(scenario, steps=60, seed=0)        # closed loop, tidy DataFrames
"""

from __future__ import annotations

from . import risk, sensing
from .errors import (
    MissingExtraError,
    ScenarioError,
    ScpDzoneError,
    SettingsError,
    SolverError,
    UnknownNameError,
)
from .planner import Planner, PlanStep, StepState
from .registry import formulation_names
from .scenario import Scenario, builtin_scenarios, load_scenario, parse_scenario
from .scp import SCPSettings
from .simulate import SimulationResult, rerun, simulate

__all__ = [
    "MissingExtraError",
    "PlanStep",
    "Planner",
    "SCPSettings",
    "Scenario",
    "ScenarioError",
    "ScpDzoneError",
    "SettingsError",
    "SimulationResult",
    "SolverError",
    "StepState",
    "UnknownNameError",
    "builtin_scenarios",
    "formulation_names",
    "load_scenario",
    "parse_scenario",
    "rerun",
    "risk",
    "sensing",
    "simulate",
]

__version__ = "0.1.0"
