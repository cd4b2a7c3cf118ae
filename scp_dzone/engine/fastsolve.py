"""Fast DPP re-solves with Clarabel, from cvxpy's own compiled parameter map.

For a DPP problem cvxpy compiles, once, an affine map from the parameter vector θ to the
cone program's data (P, q, A, b). Re-solving through ``Problem.solve`` then still costs about
1.8 ms per call on a 2-core machine for our 3-robot subproblem — mostly the construction of
a dozen scipy sparse matrices — against 0.4 ms inside Clarabel. :class:`ClarabelResolver`
keeps cvxpy's compiled map (built by the ordinary ``Problem.get_problem_data``), applies it
with one sparse product for all the data blocks into a fixed sparsity pattern, and calls
Clarabel directly; the solution is read off the variable's column range.

This relies on cvxpy's parametric cone program (``ParamConeProg``), which is not public API
(written and tested against cvxpy 1.9). :func:`make_resolver` therefore checks the structure
it needs and returns ``None`` when anything differs; callers then use ``Problem.solve`` as
usual, and tests compare the two paths.
"""

from __future__ import annotations

from dataclasses import dataclass

import cvxpy as cp
import numpy as np
import scipy.sparse as sp

__all__ = ["ClarabelResolver", "Resolved", "make_resolver"]

_STATUS = {"Solved": cp.OPTIMAL, "AlmostSolved": cp.OPTIMAL_INACCURATE}


@dataclass(frozen=True)
class Resolved:
    """Outcome of one fast solve: cvxpy-style status, objective value and variable values."""

    status: str
    value: float
    values: dict[int, np.ndarray]


class _Block:
    """One data block (A with b, or P): a reduced tensor and the CSC matrix it fills.

    The sparsity pattern is fixed by compilation, so the CSC matrices are built once and
    only their ``data`` arrays are overwritten per solve (scipy's constructors and checks
    cost more than the whole product).
    """

    def __init__(self, reduced, n_cols: int, with_offset: bool, upper: bool = False):
        reduced.cache(keep_zeros=False)
        indices, indptr, shape = reduced.problem_data_index
        self.mat = sp.csr_matrix(reduced.reduced_mat)
        n_entries = indptr[n_cols]
        cols = np.repeat(np.arange(n_cols), np.diff(indptr[: n_cols + 1]))
        keep = np.ones(n_entries, dtype=bool)
        if upper:  # Clarabel takes the upper triangle of P
            keep = indices[:n_entries] <= cols
        self.keep = np.flatnonzero(keep)
        counts = np.bincount(cols[self.keep], minlength=n_cols)
        self.matrix = sp.csc_matrix(
            (
                np.zeros(self.keep.size),
                indices[:n_entries][self.keep].copy(),
                np.concatenate([[0], np.cumsum(counts)]),
            ),
            shape=(shape[0], n_cols),
        )
        self.b_rows = indices[n_entries:] if with_offset else None
        self.split = n_entries
        self.m = shape[0]

    def apply(self, theta: np.ndarray):
        vals = self.mat @ theta
        self.matrix.data[:] = vals[self.keep]
        if self.b_rows is None:
            return self.matrix, None
        b = np.zeros(self.m)
        np.add.at(b, self.b_rows, vals[self.split :])
        return self.matrix, b


class _Fill:
    """All of a solve's data (A, b, P, q and the objective offset) as one sparse map of θ.

    Rows: the entries of A (negated: cvxpy's convention is Ax + b in K, Clarabel's
    Ax + s = b), b (the offsets summed per row), the upper-triangle entries of P, then q
    and the offset d. One sparse product per solve then fills every array Clarabel takes,
    instead of a product per block, a negation pass and ``np.add.at`` for b (a sixth of a
    3×3 re-solve's time, a third at 12×12: ``benchmarks/NOTES.md``).
    """

    def __init__(self, A: _Block, P: _Block | None, q: sp.csr_matrix):
        scatter = sp.csr_matrix(
            (np.ones(A.b_rows.size), (A.b_rows, np.arange(A.b_rows.size))),
            shape=(A.m, A.b_rows.size),
        )
        parts = [-A.mat[A.keep], scatter @ A.mat[A.split :]]
        if P is not None:
            parts.append(P.mat[P.keep])
        parts.append(q)
        self.R = sp.csr_matrix(sp.vstack(parts, format="csr"))
        ends = np.cumsum([part.shape[0] for part in parts])
        self.a, self.b = slice(0, ends[0]), slice(ends[0], ends[1])
        self.p = slice(ends[1], ends[2]) if P is not None else None
        self.q = slice(ends[-2], ends[-1])


class ClarabelResolver:
    """Solve a compiled DPP problem repeatedly with new parameter values (see module doc).

    Parameters
    ----------
    problem : cvxpy.Problem
        A DPP problem that Clarabel accepts.
    variables : list of cvxpy.Variable
        The variables whose values the caller reads.
    """

    def __init__(self, problem: cp.Problem, variables: list[cp.Variable]):
        import clarabel
        from cvxpy.reductions.solvers.conic_solvers.clarabel_conif import dims_to_solver_cones
        from cvxpy.reductions.solvers.conic_solvers.conic_solver import ConicSolver

        data, _chain, _inv = problem.get_problem_data(cp.CLARABEL)
        pp = data[cp.settings.PARAM_PROB]
        self._clarabel = clarabel
        self.problem = problem
        self.params = [(p, pp.param_id_to_col[p.id], p.size) for p in problem.parameters()]
        self.n_theta = pp.total_param_size + 1
        self.n = pp.x.size
        self.A = _Block(pp.reduced_A, self.n, with_offset=True)
        self.P = (
            _Block(pp.reduced_P, self.n, with_offset=False, upper=True)
            if pp.P is not None
            else None
        )
        self.q = sp.csr_matrix(pp.q)  # (n + 1, n_theta): q and the objective offset d
        self.cones = dims_to_solver_cones(data[ConicSolver.DIMS])
        self._fill = _Fill(self.A, self.P, self.q)
        self.columns = {v.id: (pp.var_id_to_col[v.id], v.size, v.shape) for v in variables}
        self.settings = clarabel.DefaultSettings()
        self.settings.verbose = False
        # Iterative refinement of the KKT solves is a third of a 12-robot solve and changed
        # no plan on the benchmark's states (benchmarks/NOTES.md); a solve it would have
        # rescued fails here and is retried through Problem.solve at Clarabel's defaults
        # (scp_dzone.engine.convex.solve_once).
        self.settings.iterative_refinement_enable = False
        self._P_empty = sp.csc_matrix((self.n, self.n))

    def theta(self) -> np.ndarray:
        """The parameter vector, laid out as cvxpy's map expects (column-major, 1 last)."""
        th = np.empty(self.n_theta)
        # Each parameter's slice viewed in its own shape (column-major): one assignment,
        # no raveled copy.
        for p, col, size in self.params:
            th[col : col + size].reshape(p.shape, order="F")[...] = p.value
        th[-1] = 1.0
        return th

    def solve(self) -> Resolved:
        fill = self._fill
        vals = fill.R @ self.theta()
        A, P = self.A.matrix, self.P.matrix if self.P is not None else self._P_empty
        A.data[:] = vals[fill.a]
        if self.P is not None:
            P.data[:] = vals[fill.p]
        b, qd = vals[fill.b], vals[fill.q]
        solver = self._clarabel.DefaultSolver(P, qd[:-1], A, b, self.cones, self.settings)
        sol = solver.solve()
        status = _STATUS.get(str(sol.status), f"clarabel: {sol.status}")
        if status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
            return Resolved(status, float("nan"), {})
        x = np.asarray(sol.x)
        values = {
            vid: x[c : c + size].reshape(shape, order="F")
            for vid, (c, size, shape) in self.columns.items()
        }
        return Resolved(status, float(sol.obj_val) + float(qd[-1]), values)


def make_resolver(problem: cp.Problem, variables: list[cp.Variable]) -> ClarabelResolver | None:
    """A :class:`ClarabelResolver`, or ``None`` if this cvxpy's internals differ from the ones
    it was written for (the caller then solves through ``Problem.solve``)."""
    if not problem.is_dpp():
        return None
    try:
        return ClarabelResolver(problem, variables)
    except (AttributeError, KeyError, ImportError, TypeError, ValueError):
        return None
