"""The risk model of a formulation: how each chance constraint's ε becomes a margin.

Every danger row is a half-space along a unit direction a (eqs. type_I_determin,
type_II_determin; ``docs/maths/halfspace.md``):

    aᵀ(μ − x) ≥ offset + δ·c* + k(ε)·√(aᵀΣa),

and it keeps P(robot in the zone) ≤ ε for every source distribution of mean μ and
covariance Σ for which P(aᵀ(μ − x_S) ≥ k(ε)·√(aᵀΣa)) ≤ ε. The paper's k(ε) = Φ⁻¹(1 − ε) is
right for a Gaussian source (:class:`GaussianQuantile`); a formulation that promises more
(any distribution of those moments) or splits ε differently replaces the factor with its
own :class:`RiskModel` (its class attribute ``risk_model``) and says which ε it enforces per
zone and robot. The rows then carry both (:class:`~scp_dzone.problem.restriction.RowLayout`
``eps`` and ``quantile``), and everything that reports or falls back reads them
(:class:`Promise`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scp_dzone.maths.risk import risk_quantile

__all__ = ["GAUSSIAN", "GaussianQuantile", "Promise", "RiskModel"]


class RiskModel:
    """How ε becomes the factor k(ε) of a danger row's margin (module docstring).

    Subclass it and define :meth:`quantile`; ``name`` is recorded with the rows.
    """

    name: str = "custom"

    def quantile(self, eps: np.ndarray) -> np.ndarray:
        """k(ε) for an array of risk levels ε ∈ (0, 1), elementwise."""
        raise NotImplementedError


class GaussianQuantile(RiskModel):
    """The paper's factor k(ε) = Φ⁻¹(1 − ε): exact for a Gaussian source."""

    name = "gaussian"

    def quantile(self, eps: np.ndarray) -> np.ndarray:
        return risk_quantile(eps)


#: The paper's risk model, the default of every formulation.
GAUSSIAN = GaussianQuantile()


@dataclass(frozen=True, kw_only=True)
class Promise:
    """What a formulation promises: the rows it enforces and, for a joint promise, ε_i.

    Attributes
    ----------
    rows : RowLayout
        The danger rows; each knows its zone (``kind``, ``zone``), robot and the ε it
        enforces, and the margin factor of the risk model (``quantile``).
    joint_eps : ndarray (M,) or None
        ε_i of a per-robot promise over all zones together, P(robot i enters any zone)
        ≤ ε_i, that the per-zone ε of the rows split (Boole: Σ_l ε_il ≤ ε_i); None when
        the promise is per zone only.
    """

    # Not imported: the rows' module builds on this one.
    rows: scp_dzone.problem.restriction.RowLayout  # noqa: F821
    joint_eps: np.ndarray | None = None

    def eps_of(self, kind: str, zone: int, M: int) -> np.ndarray:
        """The ε that the rows of zone ``zone`` of ``kind`` enforce for each robot (M,)."""
        rows = self.rows
        out = np.full(M, np.nan)
        mask = (rows.is_comm == (kind == "comm")) & (rows.zone == zone)
        out[rows.robot[mask]] = rows.eps[mask]
        return out
