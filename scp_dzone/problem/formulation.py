"""The formulation contract: what a pluggable formulation supplies to the SCP engine.

A formulation of the one-step (or H-step) problem supplies three things (``docs/design.md``, "The
formulation contract"):

(a) :meth:`Formulation.evaluate` — its true (non-convex) objective and constraint
    violations at an iterate, as an :class:`~scp_dzone.engine.iterate.Evaluation` (a subclass with
    typed fields for what it computed on the way). The engine trusts only this: the SCP
    ratio test compares true and predicted decrease of objective + W·violation. ``at`` is
    the linearisation the candidate was found with (None at the start), so state that a
    formulation keeps from one linearisation to the next (for instance the kept
    directions of :func:`~scp_dzone.problem.restriction.linearize_rows`) travels in it.
(b) :meth:`Formulation.linearize` — a typed linearisation at an iterate: a dataclass of
    its own (subclass of :class:`~scp_dzone.engine.iterate.Linearization`) with the fields the
    model's
    blocks read.
(c) :meth:`Formulation.build` — the DPP convex model, built once per problem shape from
    the blocks of :mod:`scp_dzone.engine.blocks` and
    :class:`scp_dzone.problem.restriction.DangerRows`.
    The blocks load their parameters from (b) and own the trust region; a formulation
    writes no parameter and no radius.

The decision's shape is the stage-major stack of the controls, (H·M, 2); the defaults of
:meth:`Decision.initial_iterate`, :meth:`Decision.control` and
:meth:`Decision.iterate_from_control` are right for every H (:attr:`Decision.horizon`, 1
unless a formulation plans several stages).

Behaviour shared by several formulations wraps the engine instead of replacing it:
:meth:`Formulation.engine` returns the function that solves one step (default
:func:`run_scp`), and a formulation returns a wrapper of it (e.g.
:class:`scp_dzone.problem.certify.CertifyOrFallback`).

Settings are a keyword-only dataclass (:attr:`Formulation.Settings`) whose ``__post_init__``
raises :class:`~scp_dzone.errors.SettingsError`; :attr:`Formulation.risk_aware` says whether
every executed step keeps the exact risk ≤ ε (the conservativeness guarantee).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, ClassVar

import numpy as np

from scp_dzone.engine.iterate import Evaluation, Linearization, SCPResult
from scp_dzone.engine.model import ConvexModel
from scp_dzone.engine.scp import solve_scp
from scp_dzone.engine.settings import SCPSettings
from scp_dzone.errors import SettingsError
from scp_dzone.problem.risk_model import GAUSSIAN, Promise, RiskModel
from scp_dzone.problem.step import StepState, next_positions
from scp_dzone.scenario import Scenario

__all__ = ["Decision", "Engine", "Formulation", "NoSettings", "run_scp", "unknown_setting"]

#: Solves one planning step: (formulation, model, state, iterate0, engine settings) → result.
Engine = Callable[[Any, ConvexModel, StepState, np.ndarray, SCPSettings], SCPResult]


@dataclasses.dataclass(frozen=True, kw_only=True)
class NoSettings:
    """A formulation without settings of its own."""


def unknown_setting(name: str, key: str, value: Any, own: list[str]) -> SettingsError:
    """The one-line error for a setting that is neither the engine's nor ``name``'s."""
    mine = f"{name!r} settings: {', '.join(own)}" if own else f"{name!r} takes no settings"
    engine = ", ".join(sorted(SCPSettings.field_names()))
    return SettingsError(
        key, value, f"not a setting of {name!r}; {mine}; engine settings: {engine}"
    )


def run_scp(
    formulation: Any,
    model: ConvexModel,
    state: StepState,
    iterate0: np.ndarray,
    settings: SCPSettings,
) -> SCPResult:
    """The plain engine: trust-region SCP (:func:`scp_dzone.engine.scp.solve_scp`) from
    ``iterate0``."""
    return solve_scp(
        formulation, model, state, iterate0, settings, u_max=formulation.scenario.robots.u_max
    )


class Decision:
    """The decision's shape: the stage-major stack of the controls, (H·M, 2).

    Shared by the formulations and the peer solvers: what the planner needs to start a
    step, execute its first control and fall back to a given control.
    """

    def __init__(self, scenario: Scenario, settings: Any):
        self.scenario = scenario
        self.settings = settings

    @property
    def horizon(self) -> int:
        """H, the number of planned control stages."""
        return 1

    def stages(self, iterate: np.ndarray) -> np.ndarray:
        """The controls of every stage, (H, M, 2)."""
        return np.asarray(iterate, dtype=float).reshape(self.horizon, self.scenario.M, 2)

    def path(self, state: StepState, iterate: np.ndarray) -> np.ndarray:
        """Positions x_{t+1} … x_{t+H}, (H, M, 2), under the dynamics."""
        U = self.stages(iterate)
        X, x = np.empty(U.shape), state.x
        for h in range(U.shape[0]):
            x = X[h] = next_positions(self.scenario, x, U[h])
        return X

    def initial_iterate(self, state: StepState, previous: Any) -> np.ndarray:
        """u = 0: feasible whenever the current position is (with Φ = I), which keeps the
        restriction conservative from the start."""
        return np.zeros((self.horizon * self.scenario.M, 2))

    def control(self, iterate: np.ndarray) -> np.ndarray:
        """The controls to execute now (the first stage), (M, 2)."""
        return self.stages(iterate)[0]

    def iterate_from_control(self, u: np.ndarray) -> np.ndarray:
        """An iterate whose first control is ``u`` and later ones zero (for fallbacks)."""
        it = np.zeros((self.horizon * self.scenario.M, 2))
        it[: self.scenario.M] = np.asarray(u, dtype=float).reshape(self.scenario.M, 2)
        return it

    def next_positions(self, state: StepState, u: np.ndarray) -> np.ndarray:
        return next_positions(self.scenario, state.x, u)


class Formulation(Decision):
    """Base class of the pluggable formulations (the contract is the module docstring).

    Subclasses set :attr:`name` (the registry key), :attr:`Settings`, :attr:`risk_aware`,
    and implement :meth:`evaluate`, :meth:`linearize` and :meth:`build`.
    """

    name: ClassVar[str] = ""
    Settings: ClassVar[type] = NoSettings
    risk_aware: ClassVar[bool] = False
    #: How ε becomes the margin of a danger row (:mod:`scp_dzone.problem.risk_model`).
    risk_model: ClassVar[RiskModel] = GAUSSIAN

    @classmethod
    def setting_names(cls) -> list[str]:
        return [f.name for f in dataclasses.fields(cls.Settings)]

    @classmethod
    def from_settings(cls, scenario: Scenario, **values: Any) -> Formulation:
        """Build from keyword settings; an unknown key is a one-line SettingsError."""
        allowed = cls.setting_names()
        for key, value in values.items():
            if key not in allowed:
                raise unknown_setting(cls.name, key, value, allowed)
        return cls(scenario, cls.Settings(**values))

    # -- the promise -----------------------------------------------------------------
    def enforced_eps(self, scenario: Scenario) -> dict[tuple[str, int], np.ndarray] | None:
        """The ε it enforces per zone and robot, ``{(kind, zone): (M,)}`` (a budget split);
        None (the default) enforces each zone's own ``eps`` of the scenario."""
        return None

    def promise(self) -> Promise | None:
        """The danger rows it enforces, each with its zone, robot and ε (None: it enforces
        none). Reports (the risk frame, the summary) and the escape control read these."""
        return None

    # -- the contract ----------------------------------------------------------------
    def evaluate(
        self, state: StepState, iterate: np.ndarray, at: Linearization | None = None
    ) -> Evaluation:
        """True objective and constraint violations at ``iterate`` (``at``: the current
        linearisation, None at the start)."""
        raise NotImplementedError

    def linearize(
        self, state: StepState, iterate: np.ndarray, evaluation: Evaluation
    ) -> Linearization:
        """The linearisation at ``iterate`` (``evaluation`` is its true value)."""
        raise NotImplementedError

    def build(self, scenario: Scenario) -> ConvexModel:
        """The DPP convex model for the scenario's shape, from blocks."""
        raise NotImplementedError

    def engine(self) -> Engine:
        """How one step is solved: the plain SCP engine unless a wrapper is returned."""
        return run_scp
