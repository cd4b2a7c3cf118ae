"""Engine wrapper: start from a baseline's solution, then certify or fall back.

A formulation whose rows are not a restriction (for example exact probabilities, which are
linearised rather than bounded) cannot promise that its SCP ends feasible. Wrapped with
:class:`CertifyOrFallback`, a step

1. runs the baseline formulation's SCP on the same convex model (a restriction: feasible by
   construction from a feasible start), unless ``start="iterate"``;
2. runs the formulation's own SCP from the baseline's solution (skipped when ``settled``
   says the baseline's result already is the formulation's optimum);
3. keeps the result if ``certify(state, iterate)`` holds, else executes the baseline's step
   with status ``"fallback-baseline"`` (running the baseline now if step 1 did not).

Accepted SCP steps never raise the merit, so from the baseline's solution the result is
never worse than the baseline whenever it is feasible, and the fallback covers the rest.
The record concatenates the phases (iterations numbered on), so ``iterations`` counts every
convex solve of the step.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from scp_dzone.engine.iterate import SCPResult
from scp_dzone.engine.model import ConvexModel
from scp_dzone.engine.settings import SCPSettings
from scp_dzone.problem.formulation import Engine, run_scp
from scp_dzone.problem.step import StepState

__all__ = ["FALLBACK", "CertifyOrFallback", "chain"]

#: Status of a step that executed the baseline's plan.
FALLBACK = "fallback-baseline"


def chain(first: SCPResult, second: SCPResult, **changes: Any) -> SCPResult:
    """One record of two consecutive SCP runs (iterations numbered on), then ``changes``."""
    k = len(first.records)
    records = [*first.records, *({**r, "iteration": r["iteration"] + k} for r in second.records)]
    merged = replace(
        second,
        iterations=len(records),
        solve_ms=first.solve_ms + second.solve_ms,
        records=records,
        solvers_used=list(dict.fromkeys(first.solvers_used + second.solvers_used)),
    )
    return replace(merged, **changes)


@dataclass(frozen=True, kw_only=True)
class CertifyOrFallback:
    """The wrapper of the module docstring; call it like the engine it wraps.

    Parameters
    ----------
    baseline : Formulation
        Solves on the same convex model (its linearisation loads the same blocks).
    certify : callable (state, iterate) -> bool
        Whether the wrapped formulation's final iterate may be executed.
    settled : callable (SCPResult) -> bool, optional
        Whether the baseline's result needs no second phase.
    start : {"baseline", "iterate"}
        Start the formulation's SCP from the baseline's solution, or from the planner's
        iterate (the baseline then runs only for a fallback).
    engine : Engine
        The engine being wrapped.
    """

    baseline: Any
    certify: Callable[[StepState, np.ndarray], bool]
    settled: Callable[[SCPResult], bool] | None = None
    start: str = "baseline"
    engine: Engine = run_scp

    def __call__(
        self,
        form: Any,
        model: ConvexModel,
        state: StepState,
        iterate0: np.ndarray,
        settings: SCPSettings,
    ) -> SCPResult:
        base = None
        if self.start == "iterate":
            result = self.engine(form, model, state, iterate0, settings)
        else:
            base = self.engine(self.baseline, model, state, iterate0, settings)
            if base.status == "solver_failed":  # nothing to warm-start from
                base = None
                result = self.engine(form, model, state, iterate0, settings)
            else:
                # The start's violation in the formulation's units (for the "elastic" status).
                initial = base.initial
                if initial.total_violation > 0:
                    initial = form.evaluate(state, iterate0)
                if self.settled is not None and self.settled(base):
                    result = replace(base, initial=initial)
                else:
                    own = self.engine(form, model, state, base.iterate, settings)
                    result = chain(base, own, initial=initial)
                    if own.status == "solver_failed":  # it never moved: keep the baseline
                        return self._fallback(form, state, result, base)
        if result.status == "solver_failed" or self.certify(state, result.iterate):
            return result
        if base is None:
            base = self.engine(
                self.baseline, model, state, form.initial_iterate(state, None), settings
            )
            result = chain(result, base)
        return self._fallback(form, state, result, base)

    @staticmethod
    def _fallback(form, state: StepState, result: SCPResult, base: SCPResult) -> SCPResult:
        return replace(
            result,
            iterate=base.iterate,
            evaluation=form.evaluate(state, base.iterate),
            status=FALLBACK,
        )
