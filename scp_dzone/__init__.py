"""scp_dzone: risk-aware multi-robot target tracking with danger zones, by SCP.

The public API::

    import scp_dzone as sd
    scenario = sd.load_scenario("paper-mixed")          # a path or a built-in name
    planner = sd.Planner(scenario, formulation="paper-baseline")
    step = planner.plan(x, z_hat, P)                     # one control step
    run = sd.simulate(scenario, steps=60, seed=0)        # closed loop, tidy DataFrames

Its names, each defined in a subpackage: :class:`~scp_dzone.loop.planner.Planner`,
:class:`~scp_dzone.loop.planner.PlanStep`, :class:`~scp_dzone.problem.step.StepState`,
:class:`~scp_dzone.engine.settings.SCPSettings`, :class:`~scp_dzone.scenario.model.Scenario`,
:func:`~scp_dzone.scenario.load.load_scenario`, :func:`~scp_dzone.scenario.load.parse_scenario`,
:func:`~scp_dzone.scenario.load.builtin_scenarios`,
:func:`~scp_dzone.problem.registry.formulation_names`,
:func:`~scp_dzone.loop.simulate.simulate`, :func:`~scp_dzone.loop.simulate.rerun`,
:class:`~scp_dzone.reporting.result.SimulationResult`, the modules :mod:`~scp_dzone.maths.risk`
and :mod:`~scp_dzone.maths.sensing`, and the errors of :mod:`scp_dzone.errors`.
"""

from __future__ import annotations

from scp_dzone.engine.settings import SCPSettings
from scp_dzone.errors import (
    MissingExtraError,
    ScenarioError,
    ScpDzoneError,
    SettingsError,
    SolverError,
    UnknownNameError,
)
from scp_dzone.loop.planner import Planner, PlanStep, StepState
from scp_dzone.loop.simulate import SimulationResult, rerun, simulate
from scp_dzone.maths import risk, sensing
from scp_dzone.problem.registry import formulation_names
from scp_dzone.scenario import Scenario, builtin_scenarios, load_scenario, parse_scenario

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

# The core was one flat package until the subpackages above; the old module names stay
# reachable as attributes (``sd.planner``), with a warning naming the new place.
_MOVED = {
    "authors_config": "scp_dzone.scenario.authors",
    "blocks": "scp_dzone.engine.blocks",
    "certify": "scp_dzone.problem.certify",
    "checks": "scp_dzone.maths.checks",
    "convex": "scp_dzone.engine.convex",
    "danger": "scp_dzone.loop.danger",
    "decrement": "scp_dzone.engine.decrement",
    "disk": "scp_dzone.maths.disk",
    "ekf": "scp_dzone.maths.ekf",
    "fastsolve": "scp_dzone.engine.fastsolve",
    "followup_config": "scp_dzone.scenario.followup",
    "formulation": "scp_dzone.problem.formulation",
    "guards": "scp_dzone.problem.guards",
    "kernels": "scp_dzone.maths.kernels",
    "planner": "scp_dzone.loop.planner",
    "plotting": "scp_dzone.reporting.plotting",
    "registry": "scp_dzone.problem.registry",
    "restriction": "scp_dzone.problem.restriction",
    "result": "scp_dzone.reporting.result",
    "runs": "scp_dzone.reporting.runs",
    "scenario_model": "scp_dzone.scenario.model",
    "scp": "scp_dzone.engine.scp",
    "validation": "scp_dzone.scenario.validation",
}


def __getattr__(name: str):
    if name in _MOVED:
        import importlib
        import warnings

        warnings.warn(f"scp_dzone.{name} is now {_MOVED[name]}", DeprecationWarning, stacklevel=2)
        return importlib.import_module(_MOVED[name])
    raise AttributeError(f"module 'scp_dzone' has no attribute {name!r}")
