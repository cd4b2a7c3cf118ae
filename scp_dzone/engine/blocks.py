"""Building blocks of the convex subproblems: each owns its variables, parameters and terms.

A formulation's convex model (``docs/design.md``, "The formulation contract") is assembled once per
problem shape from
blocks added to a :class:`ModelBuilder`; :meth:`ModelBuilder.build` returns the
:class:`~scp_dzone.engine.model.ConvexModel`. Every block that owns :class:`cvxpy.Parameter`\\ s
also
owns how they are loaded from the formulation's linearisation: ``block.load(lin)`` reads the
fields it documents, so :meth:`~scp_dzone.engine.model.ConvexModel.load` is one loop over the blocks
and no formulation touches a parameter. All blocks are DPP: products of parameters are
folded into one parameter in numpy (the step Δu is the variable, ``docs/maths/scp.md``).

The variable is the step ``du`` = u − u^k of the iterate, shape (H·M, 2) stage-major (one
stage for the one-step problem). Blocks:

* :class:`Dynamics`: u = u^k + Δu and the positions x_h = x_h^k + Σ Φ^{h−s} Λ Δu_s
  (eq. opt_approx_dynamics) as a variable; reads ``lin.iterate``, ``lin.positions``;
* :class:`TrustRegion`: the box ‖u^k + Δu‖∞ ≤ u_max merged with ‖Δu‖∞ ≤ η into one bound
  pair (:meth:`TrustRegion.set_radius`, called by the engine); reads ``lin.iterate``;
* :class:`Effort`: w2·Σ_h c_h Σ_i ‖u_hi‖₂ (eq. opt_approx_objective) or its square;
* :class:`LinearTrace`: f + gᵀΔu, the first-order trace model; reads ``lin.trace``;
* :class:`InformationTrace`: w1·Σ_h c_h Σ_j Tr(Y_hj(Δu)⁻¹) with Y affine in Δu; reads
  ``lin.trace``;
* :class:`Curvature`: ½‖L vec(Δu)‖², a PSD proximal term; reads ``lin.trace.L``;
* :class:`StageCurvature`: Σ_h ½‖L_h vec(x_h − x_h^k)‖², the same kind of term with one
  factor per stage on the planned positions (sparse over a horizon); reads
  ``lin.trace.L_stages`` and ``lin.positions``;
* the danger rows with their elastic slacks: :class:`scp_dzone.problem.restriction.DangerRows`.

Every block also reports its objective's gradient and Hessian at Δu = 0,
``block.local(lin) -> (g, H)`` (0.0 for none; None when it cannot), which
:func:`scp_dzone.engine.decrement.newton_decrement` sums to test convergence without a solve.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cvxpy as cp
import numpy as np
from scipy.linalg import block_diag

from scp_dzone.engine.model import ConvexModel, assign

__all__ = [
    "Curvature",
    "Dynamics",
    "Effort",
    "InformationTrace",
    "LinearTrace",
    "ModelBuilder",
    "StageCurvature",
    "TraceLinearization",
    "TrustRegion",
]


@dataclass(frozen=True, kw_only=True)
class TraceLinearization:
    """What the trace blocks read at an iterate (each block only its own fields).

    Attributes
    ----------
    f : float
        w1 · the trace term at the iterate (:class:`LinearTrace`).
    g : ndarray (H·M, 2) or None
        Its gradient w.r.t. the controls (:class:`LinearTrace`).
    Yk : ndarray (H, 3N) or None
        Entries (Y00, Y01, Y11) of every stage's information (:class:`InformationTrace`).
    G : ndarray (H, 3N, 2HM) or None
        Their Jacobian w.r.t. the controls (:class:`InformationTrace`).
    L : ndarray (2HM, 2HM) or None
        Factor of the PSD curvature (:class:`Curvature`).
    L_stages : ndarray (H, 2M, 2M) or None
        Per-stage factors of the PSD curvature in position coordinates, (robot,
        coordinate) in C order (:class:`StageCurvature`).
    """

    f: float = 0.0
    g: np.ndarray | None = None
    Yk: np.ndarray | None = None
    G: np.ndarray | None = None
    L: np.ndarray | None = None
    L_stages: np.ndarray | None = None


class ModelBuilder:
    """Collects the blocks of one convex model (module docstring).

    Parameters
    ----------
    n_u : int
        Rows of the decision: H·M (stage-major controls).
    """

    def __init__(self, n_u: int):
        self.n_u = n_u
        self.du = cp.Variable((n_u, 2), name="du")
        self.penalty = cp.Parameter(nonneg=True, name="penalty", value=1e3)
        self.terms: list[cp.Expression] = []
        self.constraints: list[cp.Constraint] = []
        self.blocks: list[Any] = []
        # Elastic blocks (in order; each owns its ``slack``) give their rows twice: with
        # slacks (and the slacks' price) for the model, and without for its strict twin
        # (ConvexModel.strict).
        self.elastic: list[Any] = []
        self.elastic_constraints: list[cp.Constraint] = []
        self.elastic_terms: list[cp.Expression] = []
        self.strict_constraints: list[cp.Constraint] = []
        self.trust: TrustRegion | None = None

    def add(self, block):
        """Register ``block`` (its constructor has added its terms); returns it."""
        self.blocks.append(block)
        if isinstance(block, TrustRegion):
            self.trust = block
        return block

    def build(self) -> ConvexModel:
        """The DPP problem min Σ terms s.t. every block's constraints.

        The solver preference is OSQP then Clarabel when every block is a QP piece
        (``block.qp``), else Clarabel. With elastic blocks the model also gets its strict
        twin, the same problem without their slacks (``ConvexModel.strict``).
        """
        if self.trust is None:
            raise ValueError("a convex model needs a TrustRegion block")
        objective = cp.Constant(0.0)
        for term in self.terms:
            objective = objective + term
        constraints = list(self.constraints)
        slacks = [block.slack for block in self.elastic]
        slack = slacks[0] if slacks else None
        strict = None
        if self.elastic:
            strict = cp.Problem(cp.Minimize(objective), constraints + self.strict_constraints)
            for term in self.elastic_terms:
                objective = objective + term
            constraints += self.elastic_constraints
        if len(slacks) > 1:
            # One variable for the record of the model's slacks (the engine sums it).
            slack = cp.Variable(sum(v.size for v in slacks), name="slack_all")
            constraints.append(slack == cp.hstack(slacks))
        problem = cp.Problem(cp.Minimize(objective), constraints)
        qp = all(getattr(b, "qp", True) for b in self.blocks)
        return ConvexModel(
            problem=problem,
            du=self.du,
            penalty=self.penalty,
            slack=slack,
            solvers=("OSQP", "CLARABEL") if qp else ("CLARABEL",),
            blocks=tuple(self.blocks),
            trust=self.trust,
            strict=strict,
            elastic=tuple(self.elastic),
        )


class Dynamics:
    """u = u^k + Δu and the planned positions as an affine function of Δu.

    ``x`` is a variable tied by equalities x_h = x_h^k + Φ(x_{h−1} − x_{h−1}^k) + Λ Δu_h
    (x^k from numpy at the iterate): the recursion stays sparse in the cone program.
    Reads ``lin.iterate`` (u^k) and ``lin.positions`` (x^k), both (H·M, 2).
    """

    qp = True

    def __init__(self, mb: ModelBuilder, *, H: int, M: int, Phi: np.ndarray, Lam: np.ndarray):
        self.u_k = cp.Parameter((mb.n_u, 2), name="u_k")
        self.x_base = cp.Parameter((mb.n_u, 2), name="x_base")
        self.u = self.u_k + mb.du
        self.x = cp.Variable((mb.n_u, 2), name="x_plan")
        dx = None
        for h in range(H):
            rows = slice(h * M, (h + 1) * M)
            dx = mb.du[rows] @ Lam.T if dx is None else dx @ Phi.T + mb.du[rows] @ Lam.T
            mb.constraints.append(self.x[rows] == self.x_base[rows] + dx)
        mb.add(self)

    def load(self, lin) -> None:
        assign(self.u_k, lin.iterate)
        assign(self.x_base, lin.positions)

    def local(self, lin):
        """No objective term."""
        return 0.0, 0.0


class TrustRegion:
    """‖u^k + Δu‖∞ ≤ u_max and ‖Δu‖∞ ≤ η as one pair of bounds on Δu.

    The box is loaded with the iterate (``lin.iterate``); :meth:`set_radius` then only
    intersects it with ±η, so the engine changes η without touching the linearisation.
    """

    qp = True

    def __init__(self, mb: ModelBuilder, *, u_max: float):
        self.u_max = u_max
        self.lo = cp.Parameter((mb.n_u, 2), name="du_lo")
        self.hi = cp.Parameter((mb.n_u, 2), name="du_hi")
        self._box = (np.full((mb.n_u, 2), -u_max), np.full((mb.n_u, 2), u_max))
        mb.constraints += [mb.du >= self.lo, mb.du <= self.hi]
        mb.add(self)

    def load(self, lin) -> None:
        it = lin.iterate
        self._box = (-self.u_max - it, self.u_max - it)

    def set_radius(self, radius: float) -> None:
        lo, hi = self._box
        assign(self.lo, np.maximum(lo, -radius))
        assign(self.hi, np.minimum(hi, radius))

    def local(self, lin):
        """No objective term (the box is the decrement's own business)."""
        return 0.0, 0.0


class Effort:
    """w2·Σ_h c_h Σ_i ‖u_hi‖₂ (``kind="norm"``, eq. opt_approx_objective) or
    w2·Σ_h c_h Σ_i ‖u_hi‖₂² (``"squared"``, a QP term); ``c`` the stage weights (H,)."""

    def __init__(self, mb: ModelBuilder, u: cp.Expression, *, w2: float, c, M: int, kind: str):
        w = np.repeat(np.asarray(c, dtype=float), M)
        if kind == "norm":
            norms = cp.norm(u, 2, axis=1)
            effort = cp.sum(norms) if np.all(w == 1) else w @ norms
        else:
            effort = cp.sum_squares(u if np.all(w == 1) else cp.multiply(np.sqrt(w)[:, None], u))
        self.qp = kind != "norm"
        self.kind, self.weight = kind, w2 * w
        mb.terms.append(w2 * effort)
        mb.add(self)

    def load(self, lin) -> None:
        """No parameters."""

    def local(self, lin):
        """Gradient and Hessian at u^k, and for the norm the kink: where u_i = 0 the
        subdifferential is the ball of radius w2·c_h, returned per row (0 elsewhere)."""
        u = np.asarray(lin.iterate, dtype=float).reshape(-1, 2)
        w = self.weight[:, None]
        if self.kind != "norm":
            return 2.0 * w * u, np.diag(np.repeat(2.0 * self.weight, 2))
        norm = np.linalg.norm(u, axis=1)
        kink = norm <= KINK
        safe = np.where(kink, 1.0, norm)
        unit = np.where(kink[:, None], 0.0, u / safe[:, None])
        scale = np.where(kink, 0.0, self.weight / safe)
        blocks = (np.eye(2) - unit[:, :, None] * unit[:, None, :]) * scale[:, None, None]
        n = u.shape[0]
        H = np.zeros((n, 2, n, 2))
        H[np.arange(n), :, np.arange(n), :] = blocks
        return w * unit, H.reshape(2 * n, 2 * n), np.where(kink, self.weight, 0.0)


class LinearTrace:
    """f + gᵀΔu: the first-order model of the trace term (reads ``lin.trace.f, .g``)."""

    qp = True

    def __init__(self, mb: ModelBuilder):
        self.f = cp.Parameter(name="f")
        self.g = cp.Parameter((mb.n_u, 2), name="g")
        mb.terms.append(self.f + cp.sum(cp.multiply(self.g, mb.du)))
        mb.add(self)

    def load(self, lin) -> None:
        assign(self.f, lin.trace.f)
        assign(self.g, lin.trace.g)

    def local(self, lin):
        return lin.trace.g, 0.0


#: ‖u_i‖ at or below this is the norm's kink u_i = 0 (the solver's zero).
KINK = 1e-9

#: Constant selectors: Y = Y00·E00 + Y01·E01 + Y11·E11 for the entries (00, 01, 11).
_SELECTORS = (
    np.array([[1.0, 0.0], [0.0, 0.0]]),
    np.array([[0.0, 1.0], [1.0, 0.0]]),
    np.array([[0.0, 0.0], [0.0, 1.0]]),
)


class InformationTrace:
    """w1·Σ_h c_h Σ_j Tr(Y_hj(Δu)⁻¹) with Y_h affine in Δu: the ``"information"`` model.

    Stage h's entries are ``y_h = y_h^k + G_h vec(Δu_{1..h})`` (only the controls up to h
    move x_h and its prior), held in an auxiliary variable, so each entry enters the cones
    once, as one column, instead of as a dense row of G_h in every cone that uses it.
    Stages with c_h = 0 are left out.

    ``cone="psd"`` takes cvxpy's ``tr_inv`` (two 3×3 PSD cones per target). ``"soc"`` uses
    the identity, for a 2×2 [[a, b], [b, c]] ≻ 0,

        Tr(Y⁻¹) = 1/(a − b²/c) + 1/(c − b²/a),

    (the diagonal entries of Y⁻¹ as inverse Schur complements), convex in (a, b, c) by the
    DCP rules, with second-order cones only (four of dimension 3 per target): the same
    model, a cheaper cone program. Reads ``lin.trace.Yk`` and ``lin.trace.G``.
    """

    qp = False

    def __init__(self, mb: ModelBuilder, *, H: int, M: int, N: int, c, w1: float, cone: str):
        c = np.asarray(c, dtype=float)
        self.Yk = cp.Parameter((H, 3 * N), name="Yk")
        kept = [h for h in range(H) if c[h] != 0]
        self.y = cp.Variable((len(kept), 3 * N), name="y_info")
        self.G: list[tuple[int, cp.Parameter]] = []
        terms = []
        for r, h in enumerate(kept):
            Gh = cp.Parameter((3 * N, 2 * (h + 1) * M), name=f"G{h}")
            self.G.append((h, Gh))
            du_h = cp.vec(mb.du[: (h + 1) * M, :], order="C")
            mb.constraints.append(self.y[r] == self.Yk[h] + Gh @ du_h)
            a, b, d = self.y[r, 0::3], self.y[r, 1::3], self.y[r, 2::3]
            if cone == "psd":
                for j in range(N):
                    Y = a[j] * _SELECTORS[0] + b[j] * _SELECTORS[1] + d[j] * _SELECTORS[2]
                    terms.append(c[h] * cp.tr_inv(Y))
            else:
                w = cp.Variable((2, N), name=f"w_info{h}")  # w ≥ b²/d, b²/a
                mb.constraints += [cp.quad_over_lin(b[j], d[j]) <= w[0, j] for j in range(N)]
                mb.constraints += [cp.quad_over_lin(b[j], a[j]) <= w[1, j] for j in range(N)]
                terms.append(c[h] * cp.sum(cp.inv_pos(a - w[0]) + cp.inv_pos(d - w[1])))
        mb.terms.append(w1 * (cp.sum(cp.hstack(terms)) if len(terms) > 1 else terms[0]))
        mb.add(self)

    def load(self, lin) -> None:
        assign(self.Yk, lin.trace.Yk)
        for h, Gh in self.G:
            assign(Gh, lin.trace.G[h][:, : Gh.shape[1]])

    def local(self, lin):
        """Not derived here: a model with this block is confirmed by a solve."""
        return None


class Curvature:
    """½‖L vec(Δu)‖² with LᵀL PSD (a proximal term; reads ``lin.trace.L``)."""

    qp = True

    def __init__(self, mb: ModelBuilder):
        n = 2 * mb.n_u
        self.L = cp.Parameter((n, n), name="L")
        mb.terms.append(0.5 * cp.sum_squares(self.L @ cp.reshape(mb.du, (n,), order="C")))
        mb.add(self)

    def load(self, lin) -> None:
        assign(self.L, lin.trace.L)

    def local(self, lin):
        return 0.0, lin.trace.L.T @ lin.trace.L


class StageCurvature:
    """Σ_h ½‖L_h vec(x_h − x_h^k)‖²: a PSD proximal term with one factor per stage, on the
    planned positions ``x`` of :class:`Dynamics` (reads ``lin.trace.L_stages`` and
    ``lin.positions``).

    Over a horizon the factor of :class:`Curvature` is a dense (2HM)² block in the cone
    program, because every control moves every later position; per-stage factors on the
    positions are H blocks of (2M)² (written L_h x_h − L_h x_h^k, the offset folded into one
    parameter to keep the model DPP). ``B`` is the control-to-position map
    (:func:`scp_dzone.formulations.horizon.control_map`), for :meth:`local`.
    """

    qp = True

    def __init__(self, mb: ModelBuilder, x: cp.Variable, *, H: int, M: int, B: np.ndarray):
        k = 2 * M
        self.H, self.M, self.B = H, M, np.asarray(B, dtype=float)
        self.L = [cp.Parameter((k, k), name=f"L_stage{h}") for h in range(H)]
        self.offset = cp.Parameter((H, k), name="L_stage_x_k")
        terms = [
            cp.sum_squares(self.L[h] @ cp.vec(x[h * M : (h + 1) * M], order="C") - self.offset[h])
            for h in range(H)
        ]
        self.term = 0.5 * (cp.sum(cp.hstack(terms)) if H > 1 else terms[0])
        mb.terms.append(self.term)
        mb.add(self)

    def load(self, lin) -> None:
        Ls = lin.trace.L_stages
        for h, param in enumerate(self.L):
            assign(param, Ls[h])
        xk = np.asarray(lin.positions, dtype=float).reshape(self.H, 2 * self.M)
        assign(self.offset, np.einsum("hab,hb->ha", Ls, xk))

    def local(self, lin):
        """Bᵀ diag_h(L_hᵀ L_h) B: the term's Hessian w.r.t. the controls."""
        Hx = block_diag(*(L.T @ L for L in lin.trace.L_stages))
        return 0.0, self.B.T @ Hx @ self.B
