"""Comparison tolerances derived from the solver and engine tolerances in force.

A test that compares solver outputs uses these instead of a number tuned to one machine.
Each constant is computed from the settings the compared solves run with (Clarabel's and
OSQP's defaults, IPOPT's ``tol`` of ``reference-nlp``, the SCP's ``tol_decrease``), with
the reasoning next to it.
"""

from __future__ import annotations

import clarabel

import scp_dzone as sd
from scp_dzone.formulations.exact_integral import EXACT_TOL

#: Clarabel's settings as cvxpy and :mod:`scp_dzone.engine.fastsolve` use them: its tolerances are
#: the defaults (the fast path turns iterative refinement off, which changes the work per
#: iteration, not the termination test on the residuals).
CLARABEL = clarabel.DefaultSettings()

#: Clarabel declares "Solved" when the duality gap is at most ``tol_gap_abs`` or at most
#: ``tol_gap_rel · max(1, min(|p|, |d|))``, and the scaled primal and dual residuals are at
#: most ``tol_feas``. One solve's value is then within gap + (multiplier × residual) of the
#: optimum; two solves of one model (or of two equivalent conic forms) differ by at most
#: twice that. The residual term is bounded by ``tol_feas`` times the scaled multipliers,
#: which for these models (unit-scale data; the slack penalty W only prices violated rows,
#: whose slacks the comparisons do not involve) stay below a few units:
#: ``MULTIPLIER_BOUND`` is that allowance.
MULTIPLIER_BOUND = 5.0


def clarabel_value_tol(settings=CLARABEL) -> tuple[float, float]:
    """(rtol, atol) for comparing the optimal values of two Clarabel solves of one model.

    Parameters
    ----------
    settings : clarabel.DefaultSettings
        The settings both solves ran with (default: Clarabel's defaults).
    """
    rtol = 2.0 * (settings.tol_gap_rel + MULTIPLIER_BOUND * settings.tol_feas)
    atol = 2.0 * (settings.tol_gap_abs + MULTIPLIER_BOUND * settings.tol_feas)
    return rtol, atol


def tightened_clarabel(factor: float = 100.0) -> dict[str, float]:
    """Clarabel options ``factor`` times tighter than the defaults, as ``Problem.solve``
    keywords, for a test whose comparison needs more than the default accuracy."""
    return {
        "tol_gap_abs": CLARABEL.tol_gap_abs / factor,
        "tol_gap_rel": CLARABEL.tol_gap_rel / factor,
        "tol_feas": CLARABEL.tol_feas / factor,
    }


def with_options(options: dict[str, float]):
    """Clarabel settings with ``options`` applied (to feed :func:`clarabel_value_tol`)."""
    s = clarabel.DefaultSettings()
    for k, v in options.items():
        setattr(s, k, v)
    return s


def value_bound(value: float, settings=CLARABEL) -> float:
    """Absolute bound on the difference of two Clarabel optimal values near ``value``."""
    rtol, atol = clarabel_value_tol(settings)
    return atol + rtol * abs(value)


def step_bound(value: float, curvature: float, settings=CLARABEL) -> float:
    """Bound on the distance between two minimisers whose values differ by at most
    :func:`value_bound`, for a model with curvature (strong convexity) at least
    ``curvature``: quadratic growth f(u) − f* ≥ (μ/2)‖u − u*‖² gives ‖Δu‖ ≤ √(2Δf/μ)."""
    return (2.0 * value_bound(value, settings) / curvature) ** 0.5


#: The SCP engine's settings in force when a test does not override them.
SCP = sd.SCPSettings()

#: Exact risk of a step a risk-aware formulation reports feasible is at most ε plus this. The
#: engine counts a row within FEASIBILITY_TOL of its bound as satisfied (the convex solves
#: meet their rows only to their tolerance); on exact-integral's probit rows that allows a
#: probability excess of 0.4·FEASIBILITY_TOL, the certificate's EXACT_TOL (the restrictions'
#: half-space rows keep the exact risk below ε by more).
RISK_TOL = EXACT_TOL

#: An SCP run stops when one step's predicted decrease of the merit is below
#: ``tol_decrease · max(1, |merit|)``. Near a local optimum the accepted steps shrink the
#: remaining gap at least linearly (ρ ≥ ρ₁ steps; rate ≤ 0.8 assumed), so the gap left is at
#: most 4 times the last decrease, and the end value is within 5·tol_decrease of the
#: optimum's; two runs that reach the same optimum differ by at most twice that, plus the
#: convex solves' own bound.
SCP_GAP_FACTOR = 5.0


def scp_value_tol(settings=SCP, solver=CLARABEL) -> tuple[float, float]:
    """(rtol, atol) for the final objectives of two SCP runs that reach the same optimum."""
    rtol, atol = clarabel_value_tol(solver)
    scp = 2.0 * SCP_GAP_FACTOR * settings.tol_decrease
    return scp + rtol, scp + atol


def tightened_scp(factor: float = 1e3) -> dict[str, float]:
    """SCP stopping tolerances ``factor`` times tighter than the defaults (planner keywords)."""
    return {"tol_decrease": SCP.tol_decrease / factor, "tol_step": SCP.tol_step / factor}


def active_margin_bound(
    objective: float, slope: float, reach: float, settings=SCP, solver=CLARABEL
) -> float:
    """How far inside an active constraint row an SCP run may stop (distance units).

    Two effects leave margin unused. The SCP stops when the predicted decrease is below
    ``tol_decrease · max(1, |f|)`` or an accepted step is below ``tol_step``; with the
    remaining gap at most ``SCP_GAP_FACTOR − 1`` times the last decrease or step (see
    :data:`SCP_GAP_FACTOR`), that is (gap in f) / |∂f/∂margin| plus (steps left) × reach.
    And the interior-point solve itself stops with the row's slack s and multiplier z
    (= |∂f/∂margin| at a KKT point) such that s·z is within the duality gap, so
    s ≤ (tol_gap_abs + tol_gap_rel · max(1, |f|)) / |∂f/∂margin|.

    Parameters
    ----------
    objective : float
        The objective at the end.
    slope : float
        |∂f/∂margin|: how fast the objective improves per unit of margin given up.
    reach : float
        Margin change per unit of ‖Δu‖∞ (≤ √2·dt for Λ = dt·I).
    """
    scale = max(1.0, abs(objective))
    gap = SCP_GAP_FACTOR * settings.tol_decrease * scale
    steps = (SCP_GAP_FACTOR - 1.0) * settings.tol_step * reach
    interior = solver.tol_gap_abs + solver.tol_gap_rel * scale
    return (gap + interior) / abs(slope) + steps


#: How far a Clarabel "Solved" point may violate one constraint row: ``tol_feas`` times the
#: residual's scale ``max(1, ‖b‖ + ‖x‖ + ‖s‖)``, below 10 for these unit-scale models.
CLARABEL_ROW_VIOLATION = 10.0 * CLARABEL.tol_feas


def scp_vs_ipopt_tol(settings=SCP) -> tuple[float, float]:
    """(rtol, atol) for an SCP run against ``reference-nlp`` at one interior optimum.

    IPOPT stops at a scaled KKT error below its ``tol`` (``reference-nlp``'s default), so its
    value is that accurate; the SCP end is within :func:`scp_value_tol` (which already
    allows for two inexact runs).
    """
    from scp_dzone.formulations.reference_nlp import ReferenceNLPSettings

    ipopt = ReferenceNLPSettings().tol
    rtol, atol = scp_value_tol(settings)
    return rtol + ipopt, atol + ipopt


#: cvxpy's default SCS accuracy (``eps_abs = eps_rel = 1e-4``, set in its SCS interface).
SCS_EPS = 1e-4


def scs_value_tol(settings=SCP) -> tuple[float, float]:
    """(rtol, atol) for an SCP run on SCS against one on Clarabel at the same optimum: SCS
    stops when its gap and residuals are below ``eps_abs + eps_rel·scale``, the same form as
    Clarabel's rule (:func:`clarabel_value_tol`) at ``SCS_EPS``."""
    value = 2.0 * (SCS_EPS + MULTIPLIER_BOUND * SCS_EPS)
    rtol, atol = scp_value_tol(settings)
    return rtol + value, atol + value
