"""One convex solve of an SCP model: the fast Clarabel re-solve, its plain retry, the solvers.

:func:`solve_once` turns every failure of a solve into a status string of a
:class:`ConvexSolution` (the engine records it and moves on, :mod:`scp_dzone.engine.scp`);
:func:`solver_order` is the order the engine tries the solvers in; :func:`resolver` the
model's fast re-solver (:mod:`scp_dzone.engine.fastsolve`), made on first use.
"""

from __future__ import annotations

import functools
import time
import warnings
from dataclasses import dataclass
from typing import TYPE_CHECKING

import cvxpy as cp
import numpy as np

if TYPE_CHECKING:
    from scp_dzone.engine.model import ConvexModel
    from scp_dzone.engine.settings import SCPSettings

__all__ = [
    "SOLVE_ERRORS",
    "USABLE",
    "ConvexSolution",
    "installed_solvers",
    "is_solver_panic",
    "resolver",
    "solve_once",
    "solver_order",
]

#: Solver statuses that give a usable point.
USABLE = (cp.OPTIMAL, cp.OPTIMAL_INACCURATE)


@functools.cache
def installed_solvers() -> frozenset[str]:
    """cvxpy's installed solvers, asked once (cvxpy probes imports each time: ~20 ms)."""
    return frozenset(cp.installed_solvers())


def solver_order(model: ConvexModel, settings: SCPSettings) -> list[str]:
    """The solvers to try, in order: the formulation's (or ``settings.solver``), then
    ``settings.fallback_solvers``, the installed ones only, each once."""
    first = list(model.solvers) if settings.solver == "auto" else [settings.solver.upper()]
    order = []
    for s in (*first, *settings.fallback_solvers):
        s = s.upper()
        if s in installed_solvers() and s not in order:
            order.append(s)
    return order


@dataclass(frozen=True)
class ConvexSolution:
    """One convex solve: cvxpy status, wall milliseconds, and (if usable) the step Δu, the
    model value and the sum of the elastic slacks."""

    status: str
    ms: float
    du: np.ndarray | None = None
    value: float = float("nan")
    slack: float = 0.0
    #: Status of a failed fast Clarabel re-solve that this answer (from ``Problem.solve``)
    #: replaced; empty when the fast path was not tried or succeeded.
    fast_failure: str = ""

    @property
    def usable(self) -> bool:
        return self.status in USABLE and self.du is not None


def resolver(model: ConvexModel, problem: cp.Problem | None = None):
    """The fast Clarabel re-solver of ``problem`` (default: the model's elastic problem),
    made on first use (None if unavailable).

    Building it compiles the problem; if that raises (cvxpy internals the resolver does
    not know), the problem is marked as having none and its solves go through
    ``Problem.solve``.
    """
    problem = model.problem if problem is None else problem
    elastic = problem is model.problem
    key = "resolver" if elastic else "resolver_strict"
    if key not in model.data:
        from scp_dzone.engine.fastsolve import make_resolver

        slack = model.slack if elastic else None
        wanted = [model.du] + ([slack] if slack is not None else [])
        try:
            model.data[key] = make_resolver(problem, wanted)
        except Exception:  # Problem.solve reports its own errors
            model.data[key] = None
    return model.data[key]


#: Exceptions a convex solve may raise that mean "this solve failed", not "the code is wrong".
SOLVE_ERRORS = (cp.error.SolverError, ArithmeticError, ValueError, np.linalg.LinAlgError)


def is_solver_panic(exc: BaseException) -> bool:
    """A Rust panic inside Clarabel reaches Python as pyo3's ``PanicException``, which
    derives from ``BaseException`` (not importable by name): a failed solve, not an exit."""
    return type(exc).__name__ == "PanicException"


def solve_once(model: ConvexModel, solver: str, fast: bool = True) -> ConvexSolution:
    """Solve the model once; exceptions become a status string, never an exception.

    With ``fast`` and Clarabel, the fast re-solve (:mod:`scp_dzone.engine.fastsolve`) goes first;
    if it fails at solve time (a non-usable status or an exception), plain Clarabel is
    retried through ``Problem.solve`` before the caller moves to the next solver: the two
    paths hand Clarabel the same data, but ``Problem.solve`` is the supported one.
    ``ConvexSolution.fast_failure`` then records the fast path's status, and ``ms`` covers
    both attempts.
    """
    t0 = time.perf_counter()
    fast_failure = ""
    problem, slack_var = model.active()
    if fast and solver == "CLARABEL":
        try:
            res = resolver(model, problem)
            if res is not None:
                out = res.solve()
                if out.status in USABLE:
                    slack = (
                        float(np.sum(out.values[slack_var.id])) if slack_var is not None else 0.0
                    )
                    ms = 1e3 * (time.perf_counter() - t0)
                    return ConvexSolution(out.status, ms, out.values[model.du.id], out.value, slack)
                fast_failure = out.status
        except BaseException as exc:  # any fast-path failure falls back to cvxpy
            if not (isinstance(exc, Exception) or is_solver_panic(exc)):
                raise
            fast_failure = f"error: {type(exc).__name__}"
    try:
        with warnings.catch_warnings():
            # "Solution may be inaccurate" is reported through the status we record.
            warnings.simplefilter("ignore", UserWarning)
            problem.solve(solver=solver, warm_start=True)
        ms = 1e3 * (time.perf_counter() - t0)
        status = problem.status
        if status not in USABLE or model.du.value is None:
            return ConvexSolution(status, ms, fast_failure=fast_failure)
        slack = float(np.sum(slack_var.value)) if slack_var is not None else 0.0
        return ConvexSolution(
            status,
            ms,
            np.array(model.du.value),
            float(problem.value),
            slack,
            fast_failure=fast_failure,
        )
    except BaseException as exc:
        if not (isinstance(exc, SOLVE_ERRORS) or is_solver_panic(exc)):
            raise
        return ConvexSolution(
            f"error: {type(exc).__name__}",
            1e3 * (time.perf_counter() - t0),
            fast_failure=fast_failure,
        )
