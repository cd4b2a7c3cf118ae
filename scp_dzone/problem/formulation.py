"""The formulation contract, stated once: the docstring of
:class:`~scp_dzone.problem.formulation.Formulation`.

Besides the base class, this module holds what the contract refers to: ``Engine``, the type of
the function that solves one step, ``(formulation, model, state, iterate0, settings) ->
SCPResult``; :func:`run_scp`, the plain SCP engine; :class:`NoSettings`, the settings of a
formulation without any; and :func:`unknown_setting`, the one-line error for a key that is
nobody's setting.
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

__all__ = ["Engine", "Formulation", "NoSettings", "run_scp", "unknown_setting"]

#: Solves one planning step: (formulation, model, state, iterate0, engine settings) → result.
#: ``model`` is what the formulation's ``build`` returned (a ConvexModel for SCP).
Engine = Callable[[Any, Any, StepState, np.ndarray, SCPSettings], SCPResult]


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


class Formulation:
    """A pluggable formulation of one planning step; this docstring is the contract.

    A formulation is the part of a planner that knows the problem; the engine knows only
    the method. :class:`~scp_dzone.loop.planner.Planner` makes one from keyword settings
    (:meth:`from_settings`) and builds its model once (:meth:`build`); at every step it
    asks it for the first iterate, solves with the function :meth:`engine` returns and
    executes the first stage of the result. Every formulation is used this way, whatever
    its engine: the registry (:mod:`scp_dzone.problem.registry`) holds only subclasses of
    this class.

    **The decision.** An iterate is the stage-major stack of the controls, shape (H·M, 2)
    with H = :attr:`horizon`. The defaults of :meth:`initial_iterate` (u = 0),
    :meth:`stages`, :meth:`path`, :meth:`control` and :meth:`iterate_from_control` are
    right for every H; a receding-horizon formulation overrides :meth:`initial_iterate` to
    start from its previous plan.

    **What a formulation supplies to the SCP engine** (:func:`run_scp`):

    1. :meth:`evaluate` → an :class:`~scp_dzone.engine.iterate.Evaluation` subclass: the
       true, non-convex objective and constraint violations at an iterate, with typed
       fields for what was computed on the way. The engine's ratio test trusts only this;
       the planner also evaluates its fallback steps with it. ``at`` is the linearisation
       the candidate was found with (None at the start), so state that a formulation keeps
       from one linearisation to the next (the kept directions of
       :func:`~scp_dzone.problem.restriction.linearize_rows`) travels in it.
    2. :meth:`linearize` → a :class:`~scp_dzone.engine.iterate.Linearization` subclass: a
       frozen dataclass with exactly the fields its model's blocks read (no dictionary of
       keys).
    3. :meth:`build` → a DPP :class:`~scp_dzone.engine.model.ConvexModel` from the shared
       blocks of :mod:`scp_dzone.engine.blocks` and
       :class:`~scp_dzone.problem.restriction.DangerRows`, built once per problem shape
       (the planner calls it once and reuses the model at every step). The blocks own
       their variables and parameters and load them from (2); the trust region is a
       block, so a formulation writes no parameter and no radius.

    **The engine.** :meth:`engine` returns the function that solves one step, of type
    ``Engine``: ``(formulation, model, state, iterate0, settings) -> SCPResult``, where
    ``model`` is what :meth:`build` returned; :func:`run_scp` by default. Behaviour shared
    by several formulations wraps the engine instead of replacing it (``exact-integral``
    returns a :class:`~scp_dzone.problem.certify.CertifyOrFallback`). A formulation may
    also replace it (``reference-nlp`` returns its IPOPT solve); it then supplies what its
    engine calls: :meth:`build` returns that engine's model, :meth:`linearize` may be left
    out, and :meth:`evaluate` is still needed. An engine never raises for solver trouble:
    it returns the status ``"solver_failed"`` and the planner falls back to the escape or
    zero control.

    Parameters
    ----------
    scenario : Scenario
        The problem's data; its shape fixes the model's.
    settings : object
        An instance of :attr:`Settings`.

    Attributes
    ----------
    name : str
        The registry key (class attribute).
    Settings : type
        The formulation's own settings (class attribute): a frozen keyword-only dataclass
        whose ``__post_init__`` raises :class:`~scp_dzone.errors.SettingsError` for a bad
        value (:class:`NoSettings` without any). The planner routes keyword settings by
        name, the engine's (:class:`~scp_dzone.engine.settings.SCPSettings`) to the engine
        and the rest here; an unknown key is the error of :func:`unknown_setting`. A
        setting may default to None (a value derived from the scenario, say): TOML has no
        null, so ``run.toml`` leaves it out and a rerun restores it as None, its default
        (:func:`~scp_dzone.loop.planner.plain_settings`).
    risk_aware : bool
        The promise that every step the planner executes from a feasible start keeps the
        exact risk of every robot in every zone at most its ε (class attribute; the
        conservativeness guarantee, checked by the tests on instances built to make the
        constraints bind). False for a baseline that ignores Σ or the zones.
    horizon : int
        H, the number of planned control stages: 1 unless the formulation plans several.
    """

    name: ClassVar[str] = ""
    Settings: ClassVar[type] = NoSettings
    risk_aware: ClassVar[bool] = False
    #: How ε becomes the margin of a danger row (:mod:`scp_dzone.problem.risk_model`).
    risk_model: ClassVar[RiskModel] = GAUSSIAN

    def __init__(self, scenario: Scenario, settings: Any):
        self.scenario = scenario
        self.settings = settings

    @classmethod
    def setting_names(cls) -> list[str]:
        """The fields of :attr:`Settings`."""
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
        """The DPP convex model for the scenario's shape, from blocks (or the model of the
        formulation's own engine)."""
        raise NotImplementedError

    def engine(self) -> Engine:
        """How one step is solved: the plain SCP engine unless a wrapper or a replacement
        is returned."""
        return run_scp

    # -- the decision ----------------------------------------------------------------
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
        restriction conservative from the start (``previous``: the last PlanStep or None)."""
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
        """Positions after the controls ``u`` (M, 2) under the dynamics."""
        return next_positions(self.scenario, state.x, u)
