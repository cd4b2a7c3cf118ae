"""The data of one planning step and the true objective of eq. opt_approx.

:class:`StepState` is what the team knows at time t; :func:`next_positions` is the
dynamics (eq. opt_approx_dynamics); :func:`tracking_objective` is the one true objective
(eq. opt_approx_objective, over H stages with stage weights), used by the planner's
:class:`~scp_dzone.loop.planner.PlanStep`, every formulation's evaluation and the reference NLP's
record; :func:`paper_objective` is its one-step, norm-effort case.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from scp_dzone.errors import SettingsError
from scp_dzone.maths import sensing
from scp_dzone.scenario import Scenario

__all__ = [
    "EFFORTS",
    "StepState",
    "effort_cost",
    "next_positions",
    "paper_objective",
    "tracking_objective",
]

#: The effort terms: the paper's Σ‖u_i‖₂ and its square Σ‖u_i‖₂² (a QP-friendly variant).
EFFORTS = ("norm", "squared")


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


def next_positions(scenario: Scenario, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """x_{t+1} = Φ x_t + Λ u_t per robot (eq. opt_approx_dynamics)."""
    dyn = scenario.dynamics
    return x @ dyn.Phi.T + u @ dyn.Lambda.T


def effort_cost(U: np.ndarray, effort: str = "norm") -> np.ndarray:
    """Σ_i ‖u_i‖₂ (``"norm"``) or Σ_i ‖u_i‖₂² (``"squared"``) per stage: U (..., M, 2) → (...)."""
    if effort == "norm":
        return np.linalg.norm(U, axis=-1).sum(axis=-1)
    return np.sum(U * U, axis=(-2, -1))


def tracking_objective(
    scenario: Scenario,
    trace: np.ndarray,
    U: np.ndarray,
    *,
    c_trace: np.ndarray | None = None,
    c_effort: np.ndarray | None = None,
    effort: str = "norm",
) -> float:
    """Σ_h (c_h·w1·Tr(P_h) + c'_h·w2·effort(u_h)) (eq. opt_approx_objective per stage).

    Parameters
    ----------
    trace : ndarray (H,)
        Σ_j Tr(P_hj) after each stage's update.
    U : ndarray (H, M, 2)
        The controls of every stage.
    c_trace, c_effort : ndarray (H,), optional
        Stage weights (default 1).
    effort : {"norm", "squared"}
    """
    w = scenario.weights
    trace = np.asarray(trace, dtype=float).reshape(-1)
    per_stage = effort_cost(np.asarray(U, dtype=float).reshape(trace.size, -1, 2), effort)
    ct = np.ones(trace.size) if c_trace is None else c_trace
    ce = np.ones(trace.size) if c_effort is None else c_effort
    return float(w.trace * (ct @ trace) + w.effort * (ce @ per_stage))


def paper_objective(
    scenario: Scenario, state: StepState, u: np.ndarray, effort: str = "norm"
) -> float:
    """w1·Tr(P_{t+1}(x_{t+1})) + w2·Σ_i ‖u_i‖₂ (eq. opt_approx_objective) at controls ``u``."""
    x1 = next_positions(scenario, state.x, u)
    trace = sensing.posterior_trace(x1, state.z_hat, state.P_prior, scenario.sensor)
    return tracking_objective(scenario, np.array([trace]), u[None], effort=effort)
