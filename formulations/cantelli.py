"""``cantelli``: the paper's planner with the distribution-free one-sided Chebyshev margin.

Cantelli's inequality bounds P(aᵀ(μ − x_S) ≥ k·σ) ≤ 1/(1 + k²) for ANY source x_S of mean μ
and covariance Σ (σ² = aᵀΣa). With k(ε) = √((1 − ε)/ε) in place of the paper's Φ⁻¹(1 − ε),
every danger row of eqs. type_I_determin and type_II_determin keeps P(robot in zone) ≤ ε
whatever the source's distribution of those moments: a Student-t, a mixture, anything. The
price is a wider margin (k = 9.95 against Φ⁻¹ = 2.33 at ε = 0.01; 1.0 against 0 at ε = ½).
Everything else is ``paper-baseline``'s
(:class:`~scp_dzone.formulations.paper_baseline.PaperBaseline`).
"""

from __future__ import annotations

import numpy as np

from scp_dzone.problem.risk_model import RiskModel

from .paper_baseline import PaperBaseline

__all__ = ["Cantelli", "CantelliBound"]


class CantelliBound(RiskModel):
    """k(ε) = √((1 − ε)/ε): Cantelli's one-sided bound, valid for every distribution."""

    name = "cantelli"

    def quantile(self, eps: np.ndarray) -> np.ndarray:
        eps = np.asarray(eps, dtype=float)
        return np.sqrt((1.0 - eps) / eps)


class Cantelli(PaperBaseline):
    """``paper-baseline`` with Cantelli's margin (module docstring)."""

    name = "cantelli"
    risk_model = CantelliBound()
