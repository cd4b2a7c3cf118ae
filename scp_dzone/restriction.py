"""Danger constraints as rows, and their convex restriction at an iterate (DESIGN §1).

Every danger constraint is written as rows ``aᵀx_i + s·‖x_i − x_j‖ ≤ b``:

* sensing zone l, robot i (eq. type_I_determin): a = a_il, s = 0,
  b = aᵀμ_l − r_l − γ(a), γ(a) = Φ⁻¹(1−ε₁)·√(aᵀΣ_l a);
* comm zone k, robot i, teammate j ≠ i (eqs. max_dist, type_II_determin with the authors'
  cap c* = min(max_j ‖x_i − x_j‖, c_max)): the constraint aᵀ(μ_k − x_i) − δ c*_i ≥ γ holds
  iff it holds for each j with ‖x_i − x_j‖ replaced by min(‖x_i − x_j‖, c_max). Each pair row
  is restricted at the iterate to the norm piece (s = δ, b = aᵀμ − γ) where the pair is
  closer than c_max there, else to the constant piece (s = 0, b = aᵀμ − γ − δ c_max). For
  M = 1 there is one row with j = i (‖x_i − x_i‖ = 0: c* = 0).

With a frozen at the iterate (a = (μ − x^k)/‖μ − x^k‖) each row is linear or a second-order
cone, contains the iterate when the iterate satisfies it, and every point satisfying it
satisfies the chance constraint (for any fixed unit a the half-space bound holds). At the
iterate the restricted row's margin equals the true margin, so the model's elastic penalty
at Δu = 0 equals the true penalty (what the SCP ratio test needs).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import risk
from .scenario import Scenario

__all__ = ["RowLayout", "linearize_rows", "row_layout", "row_margins"]


@dataclass(frozen=True, kw_only=True)
class RowLayout:
    """Index arrays and per-row constants of the danger rows, fixed by the scenario.

    Rows are sensing rows (zone-major, then robot) followed by comm rows (zone, robot i,
    teammate j).
    """

    robot: np.ndarray  # i, per row
    mate: np.ndarray  # j, per row (= i for sensing rows and for M = 1)
    mu: np.ndarray  # (n, 2) zone mean per row
    Sigma: np.ndarray  # (n, 2, 2)
    quantile: np.ndarray  # Φ⁻¹(1 − ε_i) per row, with robot i's own ε
    offset: np.ndarray  # r_l for sensing rows, 0 for comm rows
    delta: np.ndarray  # δ_k for comm rows, 0 for sensing rows
    is_comm: np.ndarray  # bool
    c_max: float
    n_sensing: int

    @property
    def n(self) -> int:
        return self.robot.shape[0]


def row_layout(scenario: Scenario) -> RowLayout:
    """The row layout of ``scenario`` (build once per planner)."""
    M = scenario.M
    robot, mate, mu, Sig, q, off, dl, comm = [], [], [], [], [], [], [], []
    for z in scenario.sensing_zones:
        for i in range(M):
            robot.append(i), mate.append(i), mu.append(z.mean), Sig.append(z.cov)
            q.append(risk.risk_quantile(z.eps[i])), off.append(z.radius), dl.append(0.0)
            comm.append(False)
    n_s = len(robot)
    pairs = [(i, j) for i in range(M) for j in range(M) if j != i] or [(0, 0)]
    for z in scenario.comm_zones:
        for i, j in pairs:
            robot.append(i), mate.append(j), mu.append(z.mean), Sig.append(z.cov)
            q.append(risk.risk_quantile(z.eps[i])), off.append(0.0), dl.append(z.delta)
            comm.append(True)
    # Comm rows need comm_range (the schema enforces it); without comm zones it is unused.
    c_max = scenario.robots.comm_range if scenario.robots.comm_range is not None else 0.0
    return RowLayout(
        robot=np.array(robot, dtype=int),
        mate=np.array(mate, dtype=int),
        mu=np.array(mu, dtype=float).reshape(-1, 2),
        Sigma=np.array(Sig, dtype=float).reshape(-1, 2, 2),
        quantile=np.array(q, dtype=float),
        offset=np.array(off, dtype=float),
        delta=np.array(dl, dtype=float),
        is_comm=np.array(comm, dtype=bool),
        c_max=float(c_max),
        n_sensing=n_s,
    )


def _directions(layout: RowLayout, X: np.ndarray) -> np.ndarray:
    v = layout.mu - X[layout.robot]
    d = np.linalg.norm(v, axis=1, keepdims=True)
    # A robot exactly on the mean: any unit a gives a valid bound; take e1.
    return np.where(d > 1e-12, v / np.maximum(d, 1e-12), np.array([1.0, 0.0]))


def _rows_for(layout: RowLayout, X: np.ndarray, a: np.ndarray, dist: np.ndarray):
    # γ = Φ⁻¹(1 − ε)·√(aᵀΣa) as risk.gamma, with the quantile precomputed per row: this runs at
    # every SCP evaluation, where risk.gamma's argument checks would cost more than the rows.
    gamma = layout.quantile * np.sqrt(np.einsum("ni,nij,nj->n", a, layout.Sigma, a))
    capped = layout.is_comm & (dist >= layout.c_max)
    sel = np.where(layout.is_comm & ~capped, layout.delta, 0.0)
    b = (
        np.einsum("ni,ni->n", a, layout.mu)
        - layout.offset
        - gamma
        - np.where(capped, layout.delta * layout.c_max, 0.0)
    )
    margin = b - np.einsum("ni,ni->n", a, X[layout.robot]) - sel * dist
    return b, sel, margin


def linearize_rows(layout: RowLayout, X: np.ndarray, keep: np.ndarray | None = None):
    """Restriction of every row at positions ``X`` (M, 2).

    Parameters
    ----------
    layout : RowLayout
    X : ndarray (M, 2)
        Robot positions.
    keep : ndarray (n, 2), optional
        Directions of the previous linearisation. A row whose paper direction
        a(X) = (μ − x)/‖μ − x‖ does not certify X (margin < 0) but whose kept direction does
        takes the kept one. Either certifies P ≤ ε (any fixed unit a does), and for an
        anisotropic Σ the paper's direction at a point the previous restriction accepted can
        fail where the previous one holds: without this, the SCP ratio test rejects such
        chance-safe steps and crawls (measured: 30 solves instead of 3 on 5 of 60 benchmark
        states). For isotropic Σ both directions coincide at the optimum.

    Returns
    -------
    a : ndarray (n, 2)
        Frozen unit directions.
    b : ndarray (n,)
        Right-hand sides.
    sel : ndarray (n,)
        Norm coefficient s (δ for uncapped comm pairs, else 0).
    margin : ndarray (n,)
        b − aᵀx_i − s‖x_i − x_j‖ at ``X``: the row's margin (negative = violated).
    """
    a = _directions(layout, X)
    dist = np.linalg.norm(X[layout.robot] - X[layout.mate], axis=1)
    b, sel, margin = _rows_for(layout, X, a, dist)
    if keep is not None:
        kb, ksel, kmargin = _rows_for(layout, X, keep, dist)
        use = (margin < 0) & (kmargin >= 0)
        if use.any():
            a = np.where(use[:, None], keep, a)
            b, sel, margin = (
                np.where(use, k, v) for k, v in ((kb, b), (ksel, sel), (kmargin, margin))
            )
    return a, b, sel, margin


def row_margins(layout: RowLayout, X: np.ndarray) -> np.ndarray:
    """True margins of every row at ``X`` (with a = a(X)); ≥ 0 means satisfied."""
    return linearize_rows(layout, X)[3]
