"""Danger constraints as rows, their convex restriction at an iterate, and the model block.

Every danger constraint is written as rows ``aᵀx_i + s·‖x_i − x_j‖ ≤ b``
(``docs/maths/halfspace.md``):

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

:class:`DangerRows` is the block every danger-aware formulation adds to its model: the rows
of every stage, with elastic slacks on the rows the iterate violates. The row values are
whatever the formulation linearised (:class:`Rows`): the half-space restriction here, or
e.g. probit rows of the exact probability.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace

import cvxpy as cp
import numpy as np

from scp_dzone.engine.blocks import ModelBuilder
from scp_dzone.engine.model import assign
from scp_dzone.maths import kernels
from scp_dzone.problem.risk_model import GAUSSIAN, RiskModel
from scp_dzone.scenario import Scenario

__all__ = [
    "FEASIBILITY_TOL",
    "SLACK_CAP",
    "DangerRows",
    "ElasticRows",
    "RowLayout",
    "Rows",
    "direction_margins",
    "linearize_rows",
    "row_layout",
    "row_margins",
    "violation",
]

#: Rows violated by less than this at the iterate count as satisfied (solver noise): the
#: convex model's solution meets its rows only to the solver's accuracy (Clarabel's tol_feas
#: is 1e-8; OSQP's polished QP solutions, taken for the squared effort, land a few 1e-8
#: outside), so a step that ends on a row boundary can be "violated" at the next state by
#: that much. 1e-7 m moves a half-space bound's probability by at most 1e-7 times the
#: density on the boundary, and the exact risk of a half-space step lies further below ε.
FEASIBILITY_TOL = 1e-7
#: Upper bound of an active elastic slack (a finite stand-in for +inf that solvers accept).
SLACK_CAP = 1e6


@dataclass(frozen=True, kw_only=True)
class RowLayout:
    """Index arrays and per-row constants of the danger rows, fixed by the scenario.

    Rows are sensing rows (zone-major, then robot) followed by comm rows (zone, robot i,
    teammate j). Each row knows its zone (``is_comm``, ``zone``: the index among the zones
    of its kind), its robot, the ε it enforces for that robot (``eps``) and the margin
    factor k(ε) of the formulation's risk model (``quantile``;
    :mod:`scp_dzone.problem.risk_model`).
    """

    robot: np.ndarray  # i, per row
    mate: np.ndarray  # j, per row (= i for sensing rows and for M = 1)
    zone: np.ndarray  # index of the row's zone among the zones of its kind
    eps: np.ndarray  # the ε this row enforces for its robot
    mu: np.ndarray  # (n, 2) zone mean per row
    Sigma: np.ndarray  # (n, 2, 2)
    quantile: np.ndarray  # k(ε) per row: Φ⁻¹(1 − ε) for the paper's Gaussian risk model
    offset: np.ndarray  # r_l for sensing rows, 0 for comm rows
    delta: np.ndarray  # δ_k for comm rows, 0 for sensing rows
    is_comm: np.ndarray  # bool
    c_max: float
    n_sensing: int
    # The stacked layouts of :meth:`stages`, built once per (H, M) (the SCP loop asks at
    # every evaluation); not an init field, so ``replace`` gives a copy a cache of its own.
    _stacked: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    @property
    def n(self) -> int:
        return self.robot.shape[0]

    def stages(self, H: int, M: int) -> RowLayout:
        """The rows of H stages of M robots as one layout over the stacked positions
        (H·M, 2), stage-major: stage h's rows are these rows for robots h·M + i. One
        :func:`linearize_rows` call then linearises a whole horizon (a quarter of the time of
        H calls at H = 5, identical rows). Its ``n_sensing`` counts the sensing rows of all
        stages; they are not the first rows (each stage's come before that stage's comm
        rows)."""
        if H == 1:
            return self
        if (H, M) in self._stacked:
            return self._stacked[H, M]
        shift = np.repeat(np.arange(H) * M, self.n)
        stacked = replace(
            self,
            robot=np.tile(self.robot, H) + shift,
            mate=np.tile(self.mate, H) + shift,
            zone=np.tile(self.zone, H),
            eps=np.tile(self.eps, H),
            mu=np.tile(self.mu, (H, 1)),
            Sigma=np.tile(self.Sigma, (H, 1, 1)),
            quantile=np.tile(self.quantile, H),
            offset=np.tile(self.offset, H),
            delta=np.tile(self.delta, H),
            is_comm=np.tile(self.is_comm, H),
            n_sensing=H * self.n_sensing,
        )
        self._stacked[H, M] = stacked
        return stacked

    def nominal(self) -> RowLayout:
        """The same rows with γ = 0: the nominal zones (the source and jammer at their
        means), ignoring Σ."""
        return replace(self, quantile=np.zeros_like(self.quantile))

    def empty(self) -> RowLayout:
        """No rows: every per-row array of this layout with none of its rows (the layout of
        a formulation without danger constraints)."""
        per_row = {
            f.name: getattr(self, f.name)[:0]
            for f in fields(self)
            if f.init and isinstance(getattr(self, f.name), np.ndarray)
        }
        return replace(self, **per_row, n_sensing=0)


def row_layout(
    scenario: Scenario,
    *,
    risk_model: RiskModel = GAUSSIAN,
    eps: Mapping[tuple[str, int], np.ndarray] | None = None,
) -> RowLayout:
    """The row layout of ``scenario`` (build once per planner).

    Parameters
    ----------
    scenario : Scenario
    risk_model : RiskModel
        How ε becomes the margin factor k(ε) (default the paper's Gaussian quantile).
    eps : mapping, optional
        The ε enforced per zone and robot, ``{("sensing", l): (M,), ("comm", k): (M,)}``
        (a budget split); default the scenario's own ``eps`` of each zone.
    """
    M = scenario.M
    zones = [("sensing", k, z) for k, z in enumerate(scenario.sensing_zones)]
    zones += [("comm", k, z) for k, z in enumerate(scenario.comm_zones)]
    pairs = [(i, j) for i in range(M) for j in range(M) if j != i] or [(0, 0)]
    robot, mate, zone, e, mu, Sig, off, dl, comm = [], [], [], [], [], [], [], [], []
    for kind, index, z in zones:
        own = np.asarray(z.eps if eps is None else eps[kind, index], dtype=float)
        for i, j in pairs if kind == "comm" else [(i, i) for i in range(M)]:
            robot.append(i), mate.append(j), zone.append(index), e.append(own[i])
            mu.append(z.mean), Sig.append(z.cov), comm.append(kind == "comm")
            off.append(0.0 if kind == "comm" else z.radius)
            dl.append(z.delta if kind == "comm" else 0.0)
    n_s = len(scenario.sensing_zones) * M
    # Comm rows need comm_range (the schema enforces it); without comm zones it is unused.
    c_max = scenario.robots.comm_range if scenario.robots.comm_range is not None else 0.0
    return RowLayout(
        robot=np.array(robot, dtype=int),
        mate=np.array(mate, dtype=int),
        zone=np.array(zone, dtype=int),
        eps=np.array(e, dtype=float),
        mu=np.array(mu, dtype=float).reshape(-1, 2),
        Sigma=np.array(Sig, dtype=float).reshape(-1, 2, 2),
        quantile=np.asarray(risk_model.quantile(np.array(e, dtype=float)), dtype=float).reshape(-1),
        offset=np.array(off, dtype=float),
        delta=np.array(dl, dtype=float),
        is_comm=np.array(comm, dtype=bool),
        c_max=float(c_max),
        n_sensing=n_s,
    )


@dataclass(frozen=True, kw_only=True)
class Rows:
    """Rows ``a_r·x_{robot r} + sel_r·‖x_{robot r} − x_{mate r}‖ ≤ b_r`` at an iterate.

    Attributes
    ----------
    a : ndarray (n, 2)
        Row coefficients (for the restriction: the frozen unit directions).
    b : ndarray (n,)
        Right-hand sides.
    sel : ndarray (n,)
        Norm coefficient s ≥ 0 (δ for uncapped comm pairs, else 0).
    margin : ndarray (n,)
        b − aᵀx_i − s‖x_i − x_j‖ at the iterate (negative = violated).
    """

    a: np.ndarray
    b: np.ndarray
    sel: np.ndarray
    margin: np.ndarray


def _rows_for(layout: RowLayout, Xr: np.ndarray, a: np.ndarray, dist: np.ndarray):
    """b, sel and the margins of every row with directions ``a`` (n, 2) at the rows' robot
    positions ``Xr`` (n, 2) and pair distances ``dist`` (n,)."""
    a0, a1 = a[:, 0], a[:, 1]
    gamma = kernels.tangent_gamma(a, layout.Sigma, layout.quantile)
    capped = layout.is_comm & (dist >= layout.c_max)
    sel = np.where(layout.is_comm & ~capped, layout.delta, 0.0)
    # The constant piece carries δ·c*_i with c* = capped_distance(dist, c_max) = c_max here.
    mu = layout.mu
    b = a0 * mu[:, 0] + a1 * mu[:, 1] - layout.offset - gamma
    if capped.any():
        b -= np.where(capped, layout.delta * layout.c_max, 0.0)
    margin = b - a0 * Xr[:, 0] - a1 * Xr[:, 1] - sel * dist
    return b, sel, margin


def linearize_rows(layout: RowLayout, X: np.ndarray, keep: np.ndarray | None = None) -> Rows:
    """Restriction of every row at positions ``X`` (M, 2).

    Parameters
    ----------
    layout : RowLayout
    X : ndarray (M, 2)
        Robot positions.
    keep : ndarray (n, 2), optional
        Directions of the current linearisation. A row whose paper direction
        a(X) = (μ − x)/‖μ − x‖ does not certify X (margin < 0) but whose kept direction does,
        to FEASIBILITY_TOL (a convex solve lands on an active kept row only to its accuracy),
        takes the kept one. Either certifies P ≤ ε (any fixed unit a does); for an
        anisotropic Σ the paper's direction at a point the previous restriction accepted can
        fail where the previous one holds, and without the kept one the SCP ratio test would
        reject such chance-safe steps. For isotropic Σ both coincide at the optimum.

    Returns
    -------
    Rows
    """
    Xr = X[layout.robot]
    a = kernels.unit_or_e1(layout.mu - Xr)
    gap = Xr - X[layout.mate]
    dist = np.sqrt(gap[:, 0] * gap[:, 0] + gap[:, 1] * gap[:, 1])
    b, sel, margin = _rows_for(layout, Xr, a, dist)
    if keep is not None and (margin < 0).any():  # else no row could take the kept one
        kb, ksel, kmargin = _rows_for(layout, Xr, keep, dist)
        use = (margin < 0) & (kmargin >= -FEASIBILITY_TOL)
        if use.any():
            a = np.where(use[:, None], keep, a)
            b, sel, margin = (
                np.where(use, k, v) for k, v in ((kb, b), (ksel, sel), (kmargin, margin))
            )
    return Rows(a=a, b=b, sel=sel, margin=margin)


def row_margins(layout: RowLayout, X: np.ndarray) -> np.ndarray:
    """True margins of every row at ``X`` (with a = a(X)); ≥ 0 means satisfied."""
    return linearize_rows(layout, X).margin


def direction_margins(layout: RowLayout, X: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Margins of every row at ``X`` (M, 2) with the fixed unit directions ``a`` (n, 2) in
    place of a(X); each certifies P ≤ ε where it is ≥ 0, as any fixed unit a does
    (:func:`linearize_rows`)."""
    Xr = X[layout.robot]
    dist = np.linalg.norm(Xr - X[layout.mate], axis=1)
    return _rows_for(layout, Xr, np.asarray(a, dtype=float), dist)[2]


def violation(margin: np.ndarray) -> np.ndarray:
    """max(0, −margin) per row, rows within FEASIBILITY_TOL counting as satisfied."""
    return np.where(margin < -FEASIBILITY_TOL, -margin, 0.0)


class ElasticRows:
    """Rows ``lhs ≤ b + s`` with the slacks of elastic mode (``docs/maths/scp.md``), for any block.

    A row the iterate violates gets a slack 0 ≤ s ≤ SLACK_CAP priced by the exact-penalty
    weight W of ``mb``; the other rows get s ≤ 0 and are nudged by their margin when it lies
    within FEASIBILITY_TOL, so the iterate is feasible for the model and the model's
    penalty at Δu = 0 equals W times the true violation. The model records the slacks of
    all its elastic blocks (:meth:`~scp_dzone.engine.blocks.ModelBuilder.build`), and has a strict
    twin with the rows ``lhs ≤ b`` and no slacks, which the engine solves while no row is
    violated (:attr:`active` False after :meth:`load`;
    :class:`~scp_dzone.engine.model.ConvexModel`).

    Parameters
    ----------
    mb : ModelBuilder
    lhs : cvxpy.Expression (n,)
        Left-hand sides, affine or convex in the model's variables.
    n : int
        Number of rows.
    prefix : str
        Prefix of the parameter and variable names (distinct per block).
    """

    def __init__(self, mb: ModelBuilder, lhs: cp.Expression, n: int, prefix: str = ""):
        self.b = cp.Parameter(n, name=f"{prefix}b")
        self.slack_ub = cp.Parameter(n, nonneg=True, name=f"{prefix}slack_ub")
        # A plain variable with explicit bounds, not nonneg=True: cvxpy would substitute
        # that one away, and the fast re-solve reads variables by their columns.
        self.slack = cp.Variable(n, name=f"{prefix}slack")
        mb.elastic_constraints += [
            lhs <= self.b + self.slack,
            self.slack >= 0,
            self.slack <= self.slack_ub,
        ]
        mb.strict_constraints.append(lhs <= self.b)
        mb.elastic_terms.append(mb.penalty * cp.sum(self.slack))
        mb.elastic.append(self)
        self._active = True

    @property
    def active(self) -> bool:
        """Whether the loaded iterate violates a row (a slack may be positive); before the
        first :meth:`load`, True."""
        return self._active

    def load(self, b: np.ndarray, margin: np.ndarray) -> None:
        """Right-hand sides ``b`` and the rows' margins b − lhs at the iterate."""
        violated = margin < -FEASIBILITY_TOL
        assign(self.b, np.where(violated, b, b + np.maximum(0.0, -margin)))
        assign(self.slack_ub, np.where(violated, SLACK_CAP, 0.0))
        self._active = bool(violated.any())


class DangerRows:
    """The danger rows of every stage with elastic slacks: the model block (module docstring).

    Row r of stage h constrains the positions of stage h (``x`` rows h·M + i). The slacks
    are :class:`ElasticRows`' (on the rows the iterate violates). Comm pair rows share one
    second-order cone per unordered pair and stage.

    Reads ``lin.rows`` (:class:`Rows`, stage-major).
    """

    def __init__(self, mb: ModelBuilder, x: cp.Expression, *, layout: RowLayout, H: int, M: int):
        n_r = H * layout.n
        self.layout, self.H = layout, H
        offset = (M * np.arange(H))[:, None]
        robot = (offset + layout.robot).ravel()
        mate = (offset + layout.mate).ravel()
        self.A = cp.Parameter((n_r, 2), name="A")
        lhs = cp.sum(cp.multiply(self.A, x[robot, :]), axis=1)
        self.comm = np.flatnonzero(np.tile(layout.is_comm, H))
        self.sel = None
        if self.comm.size and M > 1:
            self.sel = cp.Parameter(self.comm.size, nonneg=True, name="sel")
            # One cone per unordered pair: rows (i, j), (j, i) and every comm zone of a
            # stage share ‖x_i − x_j‖ (half the cones).
            pairs, row_pair = np.unique(
                np.sort(np.stack([robot[self.comm], mate[self.comm]], axis=1), axis=1),
                axis=0,
                return_inverse=True,
            )
            gap = cp.norm(x[pairs[:, 0], :] - x[pairs[:, 1], :], 2, axis=1)
            spread = np.zeros((self.comm.size, pairs.shape[0]))
            spread[np.arange(self.comm.size), row_pair.ravel()] = 1.0
            pick = np.zeros((n_r, self.comm.size))
            pick[self.comm, np.arange(self.comm.size)] = 1.0
            lhs = lhs + pick @ cp.multiply(self.sel, spread @ gap)
        self.qp = self.sel is None
        self.elastic = ElasticRows(mb, lhs, n_r)
        self.b, self.slack_ub, self.slack = (
            self.elastic.b,
            self.elastic.slack_ub,
            self.elastic.slack,
        )
        mb.add(self)

    def load(self, lin) -> None:
        rows: Rows = lin.rows
        assign(self.A, rows.a)
        self.elastic.load(rows.b, rows.margin)
        if self.sel is not None:
            assign(self.sel, rows.sel[self.comm])

    def local(self, lin):
        """The penalty on the slacks is zero at Δu = 0 when no row is violated (the rows
        themselves only restrict the step: :mod:`scp_dzone.engine.decrement`); else None."""
        return None if np.any(lin.rows.margin < -FEASIBILITY_TOL) else (0.0, 0.0)
