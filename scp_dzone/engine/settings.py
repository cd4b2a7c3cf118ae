"""Settings of the trust-region SCP engine, and the convex solvers it may use.

The anchor defaults of the ratio test and the trust region are those of the SCP page of the
documentation (``docs/maths/scp.md``); every field is checked at construction, so a bad
setting is one :class:`~scp_dzone.errors.SettingsError` before any solve.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, fields

import cvxpy as cp

from scp_dzone.errors import SettingsError

__all__ = ["SCPSettings", "installed_solvers"]


@functools.cache
def installed_solvers() -> frozenset[str]:
    """cvxpy's installed solvers, asked once (cvxpy probes imports each time: ~20 ms)."""
    return frozenset(cp.installed_solvers())


@dataclass(frozen=True, kw_only=True)
class SCPSettings:
    """Settings of the trust-region SCP engine (the SCvx anchor defaults).

    Parameters
    ----------
    rho0, rho1, rho2 : float
        Ratio thresholds: reject below ``rho0``; accept and shrink below ``rho1``; accept
        and grow from ``rho2``.
    shrink, grow : float
        Trust-region factors (``shrink`` in (0, 1), ``grow`` > 1).
    radius_init : float, optional
        Initial η; default the scenario's ``u_max``.
    radius_min, radius_max : float, optional
        Clamp [η_lb, η_ub]; ``radius_max`` defaults to 2 ``u_max``. Stop when η < η_lb.
    max_iterations : int
        Cap on convex solves per planning step.
    tol_decrease : float
        Stop when the predicted decrease is below ``tol_decrease · max(1, |merit|)``.
    tol_step : float
        Stop after an accepted step with ‖Δu‖∞ below this.
    slack_penalty : float
        W of the exact L1 penalty (elastic mode); must exceed the constraint multipliers.
    solver : str
        First solver; ``"auto"`` lets the formulation choose (OSQP for a QP, else Clarabel).
    fallback_solvers : tuple of str
        Tried in order when the first fails (only the installed ones).
    infeasible : {"elastic", "escape"}
        What to do when the current position violates a danger constraint: the elastic
        step (default), or the paper's one-step escape control (its hardware fix).
    fast_resolve : bool
        Re-solve with Clarabel directly from cvxpy's compiled parameter map
        (:mod:`scp_dzone.engine.fastsolve`, same answer, about 3x less overhead); ``False`` goes
        through ``Problem.solve`` every time.
    newton_test : bool
        After an accepted step whose predicted decrease was below √tol_decrease (relative),
        stop without a convex solve when the model's Newton decrement at the new iterate
        (:mod:`scp_dzone.engine.decrement`) passes the ``tol_decrease`` test; ``False`` always
        confirms convergence by a solve.
    backtracks : int
        When a step from a feasible iterate is rejected (ρ < ``rho0``), try up to this many
        shorter steps α·Δu along it, α = ``shrink``, ``shrink``², …, before solving again
        with a smaller radius; accept the first whose actual decrease is at least
        ``rho1``·α·predicted. Each such point is a convex combination of the iterate and the
        rejected candidate, both in the convex restriction, so it is in the restriction too
        and satisfies the true constraints; it costs an evaluation instead of a solve.
        0 disables it.
    """

    rho0: float = 0.0
    rho1: float = 0.1
    rho2: float = 0.7
    shrink: float = 0.5
    grow: float = 2.0
    radius_init: float | None = None
    radius_min: float = 1e-6
    radius_max: float | None = None
    max_iterations: int = 30
    tol_decrease: float = 1e-5
    tol_step: float = 1e-7
    slack_penalty: float = 1e3
    solver: str = "auto"
    fallback_solvers: tuple[str, ...] = ("CLARABEL", "SCS")
    infeasible: str = "elastic"
    fast_resolve: bool = True
    newton_test: bool = True
    backtracks: int = 2

    def __post_init__(self) -> None:
        if not (self.rho0 <= self.rho1 <= self.rho2 < 1):
            raise SettingsError(
                "rho0/rho1/rho2", (self.rho0, self.rho1, self.rho2), "need rho0 <= rho1 <= rho2 < 1"
            )
        if not 0 < self.shrink < 1:
            raise SettingsError("shrink", self.shrink, "must lie in (0, 1)")
        if not self.grow > 1:
            raise SettingsError("grow", self.grow, "must be > 1")
        for name in ("radius_init", "radius_max"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0):
                raise SettingsError(name, v, "must be a finite number > 0")
        if not self.radius_min > 0:
            raise SettingsError("radius_min", self.radius_min, "must be > 0")
        if not (isinstance(self.max_iterations, int) and self.max_iterations >= 1):
            raise SettingsError("max_iterations", self.max_iterations, "must be an integer >= 1")
        if isinstance(self.backtracks, bool) or not (
            isinstance(self.backtracks, int) and self.backtracks >= 0
        ):
            raise SettingsError("backtracks", self.backtracks, "must be an integer >= 0")
        if not self.slack_penalty > 0:
            raise SettingsError("slack_penalty", self.slack_penalty, "must be > 0")
        if self.infeasible not in ("elastic", "escape"):
            raise SettingsError("infeasible", self.infeasible, "must be 'elastic' or 'escape'")
        installed = ", ".join(sorted(installed_solvers()))
        if not (
            isinstance(self.solver, str) and self.solver.upper() in installed_solvers() | {"AUTO"}
        ):
            raise SettingsError(
                "solver", self.solver, f"must be 'auto' or an installed solver ({installed})"
            )
        names = self.fallback_solvers
        if not isinstance(names, list | tuple) or not all(isinstance(s, str) for s in names):
            raise SettingsError("fallback_solvers", names, "must be a list of solver names")
        for s in names:
            if s.upper() not in installed_solvers():
                raise SettingsError(
                    "fallback_solvers", names, f"{s!r} is not installed (installed: {installed})"
                )

    @classmethod
    def field_names(cls) -> set[str]:
        return {f.name for f in fields(cls)}
