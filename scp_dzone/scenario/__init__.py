"""Scenarios: the model, its TOML schema and validation, the built-ins, the two importers.

:mod:`~scp_dzone.scenario.model` (the frozen dataclasses and the way back to TOML),
:mod:`~scp_dzone.scenario.validation` (the schema reader), :mod:`~scp_dzone.scenario.load`
(loading by path or built-in name), :mod:`~scp_dzone.scenario.authors` (the authors' MATLAB
``config.json``) and :mod:`~scp_dzone.scenario.followup` (the follow-up's ``exp*.yaml``).
The built-in TOML files live in ``scp_dzone/scenario/builtin``. Imports the mathematics.

The types of :mod:`~scp_dzone.scenario.model` and the loaders of
:mod:`~scp_dzone.scenario.load` are re-exported here.
"""

from scp_dzone.scenario.load import (
    SCENARIO_MIN_RANGE,
    builtin_scenarios,
    load_scenario,
    parse_scenario,
)
from scp_dzone.scenario.model import (
    CommZone,
    Dynamics,
    Estimator,
    PlannerDefaults,
    Robots,
    Scenario,
    SensingZone,
    Simulation,
    Target,
    Weights,
)

__all__ = [
    "SCENARIO_MIN_RANGE",
    "CommZone",
    "Dynamics",
    "Estimator",
    "PlannerDefaults",
    "Robots",
    "Scenario",
    "SensingZone",
    "Simulation",
    "Target",
    "Weights",
    "builtin_scenarios",
    "load_scenario",
    "parse_scenario",
]
