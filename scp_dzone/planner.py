"""The planner: one control step of eq. opt_approx, by SCP with a pluggable formulation.

``Planner(scenario, formulation="paper-baseline", **settings).plan(x, z_hat, P)`` returns a
:class:`PlanStep`. Keyword settings are routed by name: those of :class:`SCPSettings` go to
the engine, the rest to the formulation's own settings dataclass (an unknown name is a
:class:`~scp_dzone.errors.SettingsError`). The convex model is built once, on the first
call, and reused for every later step (the scenario fixes the problem shape).

Recovery, in order (DESIGN §3): elastic slacks inside the SCP; other solvers; the paper's
one-step escape control for robots that are inside a zone; zero control. Whichever acted
is in :attr:`PlanStep.status`; no solver trouble raises out of :meth:`Planner.plan`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
import pandas as pd

from . import risk, sensing
from .errors import SettingsError
from .registry import formulation_class
from .scenario import Scenario, load_scenario
from .scp import Evaluation, SCPResult, SCPSettings

__all__ = [
    "DEFAULT_FORMULATION",
    "PlanStep",
    "Planner",
    "StepState",
    "escape_control",
    "next_positions",
    "paper_objective",
]


#: Formulation used when neither the caller nor the scenario's ``[planner]`` table names one.
DEFAULT_FORMULATION = "paper-baseline"


@dataclass(frozen=True, kw_only=True)
class StepState:
    """What the team knows at time t: robots ``x`` (M, 2), estimates ``z_hat`` (N, 2),
    covariances ``P`` (N, 2, 2), and the EKF prediction ``P_prior`` = A P Aᵀ + Q."""

    x: np.ndarray
    z_hat: np.ndarray
    P: np.ndarray
    P_prior: np.ndarray

    @classmethod
    def from_arrays(cls, scenario: Scenario, x: Any, z_hat: Any, P: Any) -> StepState:
        M, N = scenario.M, scenario.N
        x = _checked("x", x, (M, 2))
        z_hat = _checked("z_hat", z_hat, (N, 2))
        P = _checked("P", P, (N, 2, 2))
        P_prior = sensing.predict_covariance(P, scenario.estimator.process_noise)
        return cls(x=x, z_hat=z_hat, P=P, P_prior=P_prior)


def _checked(name: str, a: Any, shape: tuple[int, ...]) -> np.ndarray:
    arr = np.asarray(a, dtype=float)
    if arr.shape != shape:
        raise SettingsError(name, f"array of shape {arr.shape}", f"must have shape {shape}")
    if not np.all(np.isfinite(arr)):
        raise SettingsError(name, "array with non-finite entries", "every entry must be finite")
    return arr


@dataclass(kw_only=True)
class PlanStep:
    """The result of one :meth:`Planner.plan` call.

    Attributes
    ----------
    u : ndarray (M, 2)
        Controls to execute now.
    objective : float
        The paper's objective w1·Tr(P_{t+1}) + w2·Σ‖u_i‖₂ at ``u`` (true, non-convex; no
        slack penalty), eq. opt_approx_objective.
    x_next : ndarray (M, 2)
        Positions after ``u`` under the nominal dynamics.
    status : str
        ``"optimal"`` (SCP converged, feasible), ``"max_iterations"`` / ``"radius_min"``
        (stopped early, feasible), ``"elastic"`` (started infeasible; slacks moved it out or
        as far as one step allows), ``"escape"`` (one-step escape control), ``"zero"``
        (nothing usable; zero control).
    iterations : int
        Convex solves used.
    violation : float
        Sum of true constraint violations at ``x_next`` (0 when feasible).
    solve_ms : float
        Wall time of the whole plan call, milliseconds.
    solvers : list of str
        Solvers that produced accepted answers (a fallback shows here).
    plan : ndarray
        The formulation's full decision (e.g. (H, M, 2) for a horizon), for warm starts.
    scp : SCPResult
        The engine's record; :attr:`history` is its DataFrame.
    """

    u: np.ndarray
    objective: float
    x_next: np.ndarray
    status: str
    iterations: int
    violation: float
    solve_ms: float
    solvers: list[str]
    plan: np.ndarray
    scp: SCPResult | None = None
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def history(self) -> pd.DataFrame:
        """Per-iteration record of the SCP (empty when no SCP ran)."""
        if self.scp is None:
            return pd.DataFrame()
        return self.scp.history


def next_positions(scenario: Scenario, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """x_{t+1} = Φ x_t + Λ u_t per robot (eq. opt_approx_dynamics)."""
    dyn = scenario.dynamics
    return x @ dyn.Phi.T + u @ dyn.Lambda.T


def paper_objective(scenario: Scenario, state: StepState, u: np.ndarray) -> float:
    """w1·Tr(P_{t+1}(x_{t+1})) + w2·Σ_i ‖u_i‖₂ (eq. opt_approx_objective), at controls ``u``."""
    x1 = next_positions(scenario, state.x, u)
    trace = sensing.posterior_trace(x1, state.z_hat, state.P_prior, scenario.sensor)
    w = scenario.weights
    return float(w.trace * trace + w.effort * np.sum(np.linalg.norm(u, axis=1)))


def escape_control(scenario: Scenario, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The paper's one-step escape: for every robot inside a zone (deterministic margin < 0),
    full speed along the sum of unit vectors from each violated zone's mean to the robot.

    Returns
    -------
    u : ndarray (M, 2)
        Escape controls; zero for robots not in violation.
    inside : ndarray of bool (M,)
        Which robots were in violation.
    """
    M = scenario.M
    direction = np.zeros((M, 2))
    inside = np.zeros(M, dtype=bool)
    c_star = risk.comm_radius(x, scenario.robots.comm_range) if scenario.comm_zones else None
    for zone in scenario.sensing_zones:
        g = risk.sensing_margin(x, zone.mean, zone.cov, zone.radius, zone.eps)
        _push(direction, inside, x, zone.mean, g < 0)
    for zone in scenario.comm_zones:
        h = risk.comm_margin(x, c_star, zone.mean, zone.cov, zone.delta, zone.eps)
        _push(direction, inside, x, zone.mean, h < 0)
    u = np.zeros((M, 2))
    norm = np.max(np.abs(direction), axis=1)
    moving = inside & (norm > 0)
    u[moving] = scenario.robots.u_max * direction[moving] / norm[moving, None]
    return u, inside


def _push(
    direction: np.ndarray, inside: np.ndarray, x: np.ndarray, mu: np.ndarray, mask: np.ndarray
) -> None:
    away = x - mu
    dist = np.linalg.norm(away, axis=1)
    # A robot exactly on the mean has no "away" direction; any fixed one is as good.
    away = np.where(dist[:, None] > 1e-12, away / np.maximum(dist, 1e-12)[:, None], [1.0, 0.0])
    direction[mask] += away[mask]
    inside |= mask


class Planner:
    """Plan one control step with a named formulation.

    Parameters
    ----------
    scenario : Scenario, str or Path
        The scenario (or what :func:`~scp_dzone.scenario.load_scenario` accepts).
    formulation : str, optional
        Registered name (see :func:`scp_dzone.registry.formulation_names`); default the
        scenario's ``[planner] formulation``, else ``"paper-baseline"``.
    **settings
        Engine settings (fields of :class:`SCPSettings`) and formulation settings, by name.
        They override the scenario's ``[planner]`` settings, which apply only when the
        formulation in use is the one the table names (``"paper-baseline"`` when it names
        none): another formulation starts from its own defaults.

    Examples
    --------
    >>> import scp_dzone as sd
    >>> sc = sd.load_scenario("paper-mixed")
    >>> step = sd.Planner(sc).plan(sc.robots.start, sc.target_positions(0),
    ...                            np.repeat(np.eye(2)[None], sc.N, axis=0))
    >>> step.u.shape
    (3, 2)
    """

    def __init__(self, scenario: Scenario | str, formulation: str | None = None, **settings: Any):
        self.scenario = load_scenario(scenario)
        table = self.scenario.planner
        named = table.formulation or DEFAULT_FORMULATION
        formulation = named if formulation is None else formulation
        if formulation == named:
            settings = {**table.settings, **settings}
        cls = formulation_class(formulation)
        engine_keys = SCPSettings.field_names()
        engine = {k: v for k, v in settings.items() if k in engine_keys}
        own = {k: v for k, v in settings.items() if k not in engine_keys}
        try:
            self.settings = SCPSettings(**engine)
        except TypeError as exc:  # pragma: no cover - keys are filtered above
            raise SettingsError("settings", engine, str(exc)) from None
        self.formulation = cls.from_settings(self.scenario, **own)
        self.name = formulation
        self._model = None
        self._previous: PlanStep | None = None

    @property
    def model(self):
        """The convex model, built on first use and then reused (one shape per planner)."""
        if self._model is None:
            self._model = self.formulation.build(self.scenario)
        return self._model

    def settings_in_force(self) -> dict[str, Any]:
        """Every setting this planner runs with, defaults included, as plain TOML values.

        Returns
        -------
        dict
            ``{"formulation": name, "engine": {...}, "settings": {...}}``: the fields of
            :class:`SCPSettings` and of the formulation's settings dataclass. Tuples become
            lists; a field left at ``None`` (derived from the scenario, e.g. ``radius_init``)
            is omitted, since TOML has no null and omitting it gives the same default back.
        """

        def plain(obj: Any) -> dict[str, Any]:
            values = {f.name: getattr(obj, f.name) for f in fields(obj)}
            return {k: list(v) if isinstance(v, tuple) else v
                    for k, v in values.items() if v is not None}  # fmt: skip

        engine, own = plain(self.settings), plain(self.formulation.settings)
        return {"formulation": self.name, "engine": engine, "settings": own}

    def reset(self) -> None:
        """Forget the warm start carried from the previous step."""
        self._previous = None

    def plan(self, x: Any, z_hat: Any, P: Any, *, warm_start: bool = True) -> PlanStep:
        """Choose the controls for the current step.

        Parameters
        ----------
        x : array (M, 2)
            Robot positions.
        z_hat : array (N, 2)
            Target estimates.
        P : array (N, 2, 2)
            Target covariances (before the EKF prediction; the planner predicts).
        warm_start : bool
            Pass the previous step to the formulation's ``initial_iterate`` (a horizon
            formulation shifts its plan; one-step formulations start from u = 0).

        Returns
        -------
        PlanStep
        """
        t0 = time.perf_counter()
        sc = self.scenario
        state = StepState.from_arrays(sc, x, z_hat, P)
        form = self.formulation
        previous = self._previous if warm_start else None
        if self.settings.infeasible == "escape":
            u_esc, inside = escape_control(sc, state.x)
            if inside.any():
                return self._finish(self._fallback(state, u_esc, "escape", None), t0)
        iterate0 = form.initial_iterate(state, previous)
        error = None
        try:
            result = form.solve(self.model, state, iterate0, self.settings)
        except (np.linalg.LinAlgError, FloatingPointError, ArithmeticError) as exc:
            # Numerical trouble in a formulation's own code: recover, never lose the step.
            result, error = None, f"{type(exc).__name__}: {exc}"
        if result is None or result.status == "solver_failed":
            u_esc, inside = escape_control(sc, state.x)
            step = self._fallback(state, u_esc, "escape" if inside.any() else "zero", result)
            if error is not None:
                step.info["error"] = error
            return self._finish(step, t0)
        result = form.finalize(state, result)
        status = {"converged": "optimal"}.get(result.status, result.status)
        if result.initial.total_violation > 0 and not status.startswith("fallback"):
            status = "elastic"
        u = form.control(result.iterate)
        step = PlanStep(
            u=u,
            objective=paper_objective(sc, state, u),
            x_next=form.next_positions(state, u),
            status=status,
            iterations=result.iterations,
            violation=result.evaluation.total_violation,
            solve_ms=0.0,
            solvers=result.solvers_used,
            plan=result.iterate,
            scp=result,
        )
        return self._finish(step, t0)

    def _fallback(
        self, state: StepState, u: np.ndarray, kind: str, result: SCPResult | None
    ) -> PlanStep:
        form = self.formulation
        iterate = form.iterate_from_control(u)
        ev: Evaluation = form.evaluate(state, iterate)
        return PlanStep(
            u=u,
            objective=paper_objective(self.scenario, state, u),
            x_next=form.next_positions(state, u),
            status=kind,
            iterations=0 if result is None else result.iterations,
            violation=ev.total_violation,
            solve_ms=0.0,
            solvers=[] if result is None else result.solvers_used,
            plan=iterate,
            scp=result,
        )

    def _finish(self, step: PlanStep, t0: float) -> PlanStep:
        step.solve_ms = 1e3 * (time.perf_counter() - t0)
        self._previous = step
        return step
