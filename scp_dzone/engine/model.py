"""The convex model of one SCP iterate: a DPP problem built once per shape, and its strict twin.

A formulation assembles the model from blocks (:mod:`scp_dzone.engine.blocks`); the blocks
load their parameters from the formulation's linearisation through :func:`assign`, the
engine's fast, still-checked parameter assignment.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import cvxpy as cp
import numpy as np

from scp_dzone.engine.iterate import Linearization

__all__ = ["ConvexModel", "assign"]


@dataclass(kw_only=True)
class ConvexModel:
    """A parametrised convex subproblem, built once per problem shape from blocks.

    Attributes
    ----------
    problem : cvxpy.Problem
        DPP problem; its value at the solution is the model merit (objective model plus
        W times the slacks).
    du : cvxpy.Variable
        The step from the iterate (shifted variable, so that products of parameters can
        be folded into one parameter, which keeps the problem DPP). Its shape is the iterate's.
    penalty : cvxpy.Parameter
        Exact-penalty weight W, set by the engine.
    slack : cvxpy.Variable or None
        Elastic slacks, for the record.
    solvers : tuple of str
        Solver preference for ``solver="auto"``.
    blocks : tuple
        The building blocks (:mod:`scp_dzone.engine.blocks`); each loads its own parameters.
    trust : TrustRegion
        The block that owns the trust region (:meth:`set_radius`).
    strict : cvxpy.Problem or None
        The same problem without the elastic slacks (None when the model has no elastic
        block). Where the iterate violates no row every slack is bounded by 0, so both
        problems have the same solutions, and the strict one is smaller: at 12 robots it
        has half the variables and 40 % fewer rows, and Clarabel solves it in about half
        the time (the zero-width slack boxes also slow an interior-point method down).
    elastic : tuple
        The elastic blocks (:class:`~scp_dzone.problem.restriction.ElasticRows`); each knows after
        :meth:`load` whether the iterate violates one of its rows.
    data : dict
        The engine's cache for this model (the fast re-solvers of both problems).
    """

    problem: cp.Problem
    du: cp.Variable
    penalty: cp.Parameter
    slack: cp.Variable | None = None
    solvers: tuple[str, ...] = ("CLARABEL",)
    blocks: tuple[Any, ...] = ()
    trust: Any = None
    strict: cp.Problem | None = None
    elastic: tuple[Any, ...] = ()
    data: dict[str, Any] = field(default_factory=dict)

    @property
    def needs_slacks(self) -> bool:
        """Whether the loaded iterate violates a row of an elastic block, so that only the
        problem with slacks admits it (:meth:`active`)."""
        return any(b.active for b in self.elastic)

    def active(self) -> tuple[cp.Problem, cp.Variable | None]:
        """The problem to solve at the loaded iterate and its slack variable: the strict
        twin when no row is violated, else the problem with slacks."""
        if self.strict is None or self.needs_slacks:
            return self.problem, self.slack
        return self.strict, None

    def block(self, kind: type) -> Any:
        """The first block of type ``kind`` (None if the model has none)."""
        return next((b for b in self.blocks if isinstance(b, kind)), None)

    def load(self, linearization: Linearization) -> None:
        """Set every parameter at the linearisation's iterate (each block its own)."""
        for b in self.blocks:
            b.load(linearization)

    def set_radius(self, radius: float) -> None:
        """Set the trust-region radius η (after :meth:`load` at this iterate)."""
        self.trust.set_radius(radius)


def assign(param: cp.Parameter, value: Any) -> None:
    """Set a parameter's value inside the SCP loop.

    cvxpy validates every assignment (shape, sign, symmetry: a few ``allclose`` calls),
    about 0.1 ms per parameter — more than a fast re-solve costs in total. The first
    assignment of each parameter goes through that validation; later ones, made by the same
    formulation code with arrays of the same shape, keep only the checks that cost one pass
    over the array: the shape, and the sign of a ``nonneg``/``nonpos`` parameter (a negative
    value in a ``nonneg`` one, e.g. a comm row's selector, would make the model's rows
    non-conservative, or the problem no longer DPP-convex, without any error).

    Raises
    ------
    ValueError
        The shape differs from the parameter's, or the sign breaks its attribute.
    """
    if param.value is None:
        param.value = value
        return
    arr = np.asarray(value, dtype=float)
    if arr.shape != param.shape:
        raise ValueError(f"parameter {param.name()} expects shape {param.shape}, got {arr.shape}")
    sign = _sign_of(param)
    # ``not (min >= 0)`` also rejects NaN, which cvxpy's own sign check lets through.
    if sign > 0 and arr.size and not arr.min() >= 0:
        raise ValueError(f"parameter {param.name()} is nonneg; got min {float(arr.min())!r}")
    if sign < 0 and arr.size and not arr.max() <= 0:
        raise ValueError(f"parameter {param.name()} is nonpos; got max {float(arr.max())!r}")
    param._value = arr


def _sign_of(param: cp.Parameter) -> int:
    """+1 for a ``nonneg``/``pos`` parameter, -1 for ``nonpos``/``neg``, 0 otherwise."""
    attrs = param.attributes
    if attrs.get("nonneg") or attrs.get("pos"):
        return 1
    if attrs.get("nonpos") or attrs.get("neg"):
        return -1
    return 0
