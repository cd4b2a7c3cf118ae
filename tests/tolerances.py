"""Comparison tolerances derived from the solver and engine tolerances in force.

A test that compares solver outputs uses these instead of a number tuned to one machine.
Each constant is computed from the settings the compared solves run with (Clarabel's and
OSQP's defaults, IPOPT's ``tol`` of ``reference-nlp``, the SCP's ``tol_decrease``), with
the reasoning next to it.
"""

from __future__ import annotations

import clarabel

#: Clarabel's settings as cvxpy and :mod:`scp_dzone.fastsolve` use them (no overrides).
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
