"""What the engine and a formulation exchange at an iterate, and what one SCP solve returns.

:class:`Evaluation` is a formulation's true values at a candidate, :class:`Linearization`
what the model's blocks read at an iterate (a formulation subclasses both with typed
fields), :class:`SCPResult` the final iterate with the record of every convex solve.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

__all__ = ["HISTORY_COLUMNS", "Evaluation", "Linearization", "SCPResult"]


@dataclass(kw_only=True)
class Evaluation:
    """True (non-convex) values at a candidate: the objective and the violations.

    ``violation`` holds one non-negative entry per constraint row, in the units the model's
    slacks use, so that ``objective + W·sum(violation)`` at the iterate equals the model's
    value at Δu = 0. A formulation returns a subclass with typed fields for what it
    computed on the way (positions, rows) and reuses in
    :meth:`~scp_dzone.problem.formulation.Formulation.linearize`.
    """

    objective: float
    violation: np.ndarray

    @functools.cached_property
    def total_violation(self) -> float:
        """Σ violation (asked several times per candidate by the engine: computed once)."""
        return float(np.sum(self.violation))

    def merit(self, penalty: float) -> float:
        return self.objective + penalty * self.total_violation


@dataclass(frozen=True, kw_only=True)
class Linearization:
    """What the convex model's blocks read at an iterate; a formulation subclasses it with
    the fields its blocks document (:mod:`scp_dzone.engine.blocks`).

    Attributes
    ----------
    iterate : ndarray (H·M, 2)
        u^k, stage-major.
    positions : ndarray (H·M, 2)
        x^k of every stage under the dynamics.
    """

    iterate: np.ndarray
    positions: np.ndarray


@dataclass(kw_only=True)
class SCPResult:
    """Outcome of one SCP solve: the final iterate, its evaluation and the full record
    (``path`` holds the start and every accepted iterate, in order)."""

    iterate: np.ndarray
    evaluation: Evaluation
    status: str
    iterations: int
    solve_ms: float
    records: list[dict[str, Any]]
    solvers_used: list[str]
    initial: Evaluation
    path: list[np.ndarray] = field(default_factory=list)

    @property
    def failed_solves(self) -> int:
        """Convex solve attempts without a usable answer (the fast re-solve's included):
        those a retry or another solver recovered, and iterations that none answered."""
        return sum(r.get("failed_attempts", 0) for r in self.records)

    @property
    def history(self) -> pd.DataFrame:
        """One row per convex solve (see :func:`~scp_dzone.engine.scp.solve_scp` for the
        columns)."""
        return pd.DataFrame.from_records(self.records, columns=HISTORY_COLUMNS)


HISTORY_COLUMNS = [
    "iteration",
    "radius",
    "solver",
    "solver_status",
    "fast_failure",
    "failed_solvers",
    "failed_attempts",
    "elastic",
    "solve_ms",
    "merit",
    "model_value",
    "predicted",
    "actual",
    "rho",
    "objective",
    "slack",
    "violation",
    "accepted",
    "backtrack",
    "step",
]
