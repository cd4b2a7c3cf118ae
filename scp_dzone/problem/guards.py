"""Separation and workspace: the team's geometric constraints, their restriction and block.

Two constraints of ``[robots]`` (:class:`~scp_dzone.scenario.model.Robots`) on every
planned position x_{t+h} (every stage of a horizon):

* ``min_separation`` d: ‖x_i − x_j‖ ≥ d for every pair i < j. The set is not convex; at the
  iterate x^k it is restricted with the unit vector a_ij = (x_i^k − x_j^k)/‖x_i^k − x_j^k‖
  to the half-space a_ijᵀ(x_i − x_j) ≥ d, which implies the constraint because
  ‖v‖ ≥ aᵀv for every unit a (a conservative restriction, like the danger rows'). At the
  iterate aᵀ(x_i − x_j) = ‖x_i − x_j‖, so the restricted margin is the true margin
  ‖x_i − x_j‖ − d and the model's elastic penalty at Δu = 0 equals the true one.
* ``workspace`` [[xmin, xmax], [ymin, ymax]]: xmin ≤ x_i ≤ xmax, ymin ≤ y_i ≤ ymax, linear.

No kept directions. The danger rows keep the previous linearisation's direction where the new one
fails to certify a point the old one accepted
(:func:`~scp_dzone.problem.restriction.linearize_rows`): with an anisotropic Σ, γ(a) =
Φ⁻¹(1−ε)·√(aᵀΣa) depends on a, so the paper's direction is not the best one. Here the rows have no
γ: a_ij at X maximises aᵀ(x_i − x_j) over all unit a, so wherever any kept direction certifies X the
new one does too, and the rule would never apply.

Both kinds are rows ``lhs ≤ b`` with the elastic slacks of
:class:`~scp_dzone.problem.restriction.ElasticRows` (a start closer than d, or outside the
workspace, is recovered like a start inside a danger zone). Row order per model: the separation rows
stage-major (stage h, pair p), then the workspace rows bound-major (x ≤ xmax, −x ≤ −xmin, y ≤ ymax,
−y ≤ −ymin), each over the stage-major positions h·M + i.
"""

from __future__ import annotations

from dataclasses import dataclass

import cvxpy as cp
import numpy as np

from scp_dzone.engine.blocks import ModelBuilder
from scp_dzone.engine.model import assign
from scp_dzone.maths import kernels
from scp_dzone.problem.restriction import FEASIBILITY_TOL, ElasticRows, violation
from scp_dzone.scenario import Scenario

__all__ = [
    "GuardLayout",
    "GuardRows",
    "GuardValues",
    "guard_layout",
    "guard_values",
    "guard_violation",
]


@dataclass(frozen=True, kw_only=True)
class GuardLayout:
    """The pairs and bounds of a scenario's separation and workspace constraints.

    Attributes
    ----------
    first, second : ndarray (p,)
        Robots i < j of each separation pair (empty without ``min_separation``).
    d : float
        The minimum separation (0 when there are no pairs).
    bounds : ndarray (4,) or None
        (xmax, −xmin, ymax, −ymin): right-hand sides of the workspace rows.
    M : int
    """

    first: np.ndarray
    second: np.ndarray
    d: float
    bounds: np.ndarray | None
    M: int

    @property
    def n_pairs(self) -> int:
        return self.first.shape[0]

    def n(self, H: int) -> int:
        """Rows of a model over H stages."""
        return H * (self.n_pairs + (0 if self.bounds is None else 4 * self.M))


def guard_layout(scenario: Scenario) -> GuardLayout | None:
    """The guard layout of ``scenario``; None when it has neither constraint (or M = 1 and
    no workspace: a single robot has no pair)."""
    r, M = scenario.robots, scenario.M
    pairs = np.array(
        [(i, j) for i in range(M) for j in range(i + 1, M)] if r.min_separation else [],
        dtype=int,
    ).reshape(-1, 2)
    bounds = None
    if r.workspace is not None:
        w = np.asarray(r.workspace, dtype=float)
        bounds = np.array([w[0, 1], -w[0, 0], w[1, 1], -w[1, 0]])
    if not pairs.shape[0] and bounds is None:
        return None
    return GuardLayout(
        first=pairs[:, 0],
        second=pairs[:, 1],
        d=float(r.min_separation or 0.0) if pairs.shape[0] else 0.0,
        bounds=bounds,
        M=M,
    )


@dataclass(frozen=True, kw_only=True)
class GuardValues:
    """The guard rows restricted at positions X (module docstring for the row order).

    Attributes
    ----------
    a : ndarray (H·p, 2)
        a_ij of every stage's pairs (the frozen directions).
    b : ndarray (n,)
        Right-hand sides: −d for separation rows (−a_ijᵀ(x_i − x_j) ≤ −d), the bounds.
    margin : ndarray (n,)
        b − lhs at X: ‖x_i − x_j‖ − d and the distances to the workspace edges (negative =
        violated); the true margins.
    """

    a: np.ndarray
    b: np.ndarray
    margin: np.ndarray


def guard_values(layout: GuardLayout, X: np.ndarray) -> GuardValues:
    """Restriction of the guard rows at the stage positions ``X`` (H, M, 2)."""
    X = np.asarray(X, dtype=float)
    H = X.shape[0]
    v = X[:, layout.first] - X[:, layout.second]  # (H, p, 2)
    a = kernels.unit_or_e1(v).reshape(-1, 2)
    sep_margin = np.einsum("nk,nk->n", a, v.reshape(-1, 2)) - layout.d
    b = [np.full(H * layout.n_pairs, -layout.d)]
    margin = [sep_margin]
    if layout.bounds is not None:
        flat = X.reshape(-1, 2)
        lhs = np.concatenate([flat[:, 0], -flat[:, 0], flat[:, 1], -flat[:, 1]])
        wb = np.repeat(layout.bounds, flat.shape[0])
        b.append(wb)
        margin.append(wb - lhs)
    return GuardValues(a=a, b=np.concatenate(b), margin=np.concatenate(margin))


def guard_violation(
    layout: GuardLayout | None, X: np.ndarray
) -> tuple[GuardValues | None, np.ndarray]:
    """The guard rows at ``X`` (H, M, 2) and their true violations (distance units);
    (None, empty) without guards."""
    if layout is None:
        return None, np.zeros(0)
    g = guard_values(layout, X)
    return g, violation(g.margin)


class GuardRows:
    """The separation and workspace rows of every stage with elastic slacks: the block.

    Reads ``lin.guards`` (:class:`GuardValues`). Separation rows are linear in x with the
    frozen directions as a parameter; workspace rows are constant but elastic too.
    """

    qp = True

    def __init__(self, mb: ModelBuilder, x: cp.Expression, *, layout: GuardLayout, H: int):
        M, p = layout.M, layout.n_pairs
        parts = []
        self.A = None
        if p:
            offset = (M * np.arange(H))[:, None]
            first = (offset + layout.first).ravel()
            second = (offset + layout.second).ravel()
            self.A = cp.Parameter((H * p, 2), name="guard_A")
            parts.append(-cp.sum(cp.multiply(self.A, x[first, :] - x[second, :]), axis=1))
        if layout.bounds is not None:
            parts += [x[:, 0], -x[:, 0], x[:, 1], -x[:, 1]]
        lhs = parts[0] if len(parts) == 1 else cp.hstack(parts)
        self.elastic = ElasticRows(mb, lhs, layout.n(H), prefix="guard_")
        mb.add(self)

    def load(self, lin) -> None:
        g: GuardValues | None = getattr(lin, "guards", None)
        if g is None:
            raise TypeError(
                f"{type(lin).__name__} carries no guards: a model with separation or "
                "workspace rows needs them in its linearisation (guard_violation)"
            )
        if self.A is not None:
            assign(self.A, g.a)
        self.elastic.load(g.b, g.margin)

    def local(self, lin):
        """No objective term at Δu = 0 unless a row is violated (its slack's penalty):
        then None (:mod:`scp_dzone.engine.decrement`)."""
        g: GuardValues = lin.guards
        return None if np.any(g.margin < -FEASIBILITY_TOL) else (0.0, 0.0)
