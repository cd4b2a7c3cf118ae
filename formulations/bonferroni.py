"""``bonferroni``: one joint chance constraint per robot over all its zones.

P(robot i enters any zone) ≤ ε_i is kept through Boole's inequality, P(any) ≤ Σ_l P_l: the
budget ε_i is split over the robot's n zones, Σ_l ε_il ≤ ε_i, and each zone keeps the
paper's row (eqs. type_I_determin, type_II_determin) at its share ε_il. ``allocation =
"equal"`` takes ε_il = ε_i/n. ``"iterative"`` is iterative risk allocation (Ono & Williams,
2008), started from the equal split and carried from step to step (the executed step
satisfies the rows of the allocation it was planned with, so the next step starts feasible):
after a solve, a zone whose rows are slack gives up half of its unused share, ε_il ← (ε_il +
ε̂_il)/2, where ε̂_il is the share at which its tightest row would bind at the solution (so
the solution still satisfies it), and the freed budget is split equally over the robot's
binding zones; the step is solved again from its solution, ``rounds`` times. Every
allocation keeps Σ_l ε_il ≤ ε_i and every solve is the paper's conservative restriction, so
each executed step keeps P(any) ≤ ε_i. ε_i is ``joint_eps`` when set, else the strictest ε
of the robot's zones.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.special import ndtr

from scp_dzone.errors import SettingsError
from scp_dzone.problem.certify import chain
from scp_dzone.problem.restriction import row_layout
from scp_dzone.problem.risk_model import Promise

from .paper_baseline import PaperBaseline
from .tracking import TrackingSettings

__all__ = ["Bonferroni", "BonferroniSettings"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class BonferroniSettings(TrackingSettings):
    """``allocation`` ("equal" or "iterative"), ``joint_eps`` (ε_i of every robot; None: the
    strictest ε of its zones), ``rounds`` (iterative re-allocations per step), and the
    tracking settings of ``paper-baseline``."""

    allocation: str = "equal"
    joint_eps: float | None = None
    rounds: int = 3

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.allocation not in ("equal", "iterative"):
            raise SettingsError("allocation", self.allocation, "must be 'equal' or 'iterative'")
        if self.joint_eps is not None and not 0 < self.joint_eps < 1:
            raise SettingsError("joint_eps", self.joint_eps, "must lie in (0, 1)")
        if isinstance(self.rounds, bool) or not (isinstance(self.rounds, int) and self.rounds >= 1):
            raise SettingsError("rounds", self.rounds, "must be an integer >= 1")


class Bonferroni(PaperBaseline):
    """The joint per-robot promise over all zones, by a split budget (module docstring)."""

    name = "bonferroni"
    Settings = BonferroniSettings

    def __init__(self, scenario, settings: BonferroniSettings):
        zones = [("sensing", k, z) for k, z in enumerate(scenario.sensing_zones)]
        zones += [("comm", k, z) for k, z in enumerate(scenario.comm_zones)]
        eps = [z.eps for *_, z in zones] or [np.ones(scenario.M)]
        joint = settings.joint_eps
        self.eps_i = np.min(eps, axis=0) if joint is None else np.full(scenario.M, joint)
        self.shares = {(kind, k): self.eps_i / len(zones) for kind, k, _ in zones}  # equal split
        super().__init__(scenario, settings)

    def enforced_eps(self, scenario):
        return self.shares

    def promise(self) -> Promise | None:
        return Promise(rows=self.layout, joint_eps=self.eps_i) if self.layout.n else None

    def engine(self):
        return super().engine() if self.settings.allocation == "equal" else self._iterative

    def _allocate(self, shares) -> None:
        self.shares = shares
        self.layout = row_layout(self.scenario, eps=shares)

    def _iterative(self, formulation, model, state, iterate0, settings):
        run = super().engine()
        result = run(formulation, model, state, iterate0, settings)
        for _ in range(self.settings.rounds):
            if result.status == "solver_failed" or result.evaluation.total_violation > 0:
                break  # nothing planned, or elastic: no slack share to give away
            self._allocate(self._reallocated(result.evaluation.rows))
            again = run(formulation, model, state, result.iterate, settings)
            result = chain(result, again, initial=result.initial)
        return result

    def _reallocated(self, rows):
        """Slack zones give up half of their unused share to the binding zones of the robot."""
        lay, M = self.layout, self.scenario.M
        sigma = np.sqrt(np.einsum("ni,nij,nj->n", rows.a, lay.Sigma, rows.a))
        # The share at which each row would bind here: its factor Φ⁻¹(1 − ε̂) = Φ⁻¹(1 − ε) + m/σ.
        at_bind = ndtr(-(lay.quantile + rows.margin / sigma))
        shares, binds = {}, {}
        for key, share in self.shares.items():
            mine = (lay.is_comm == (key[0] == "comm")) & (lay.zone == key[1])
            need, least = np.zeros(M), np.full(M, np.inf)
            np.maximum.at(need, lay.robot[mine], at_bind[mine])
            np.minimum.at(least, lay.robot[mine], rows.margin[mine])
            binds[key] = least <= 1e-6  # a binding zone: its tightest row within 1e-6 m
            shares[key] = np.where(binds[key], share, (share + need) / 2)
        freed = self.eps_i - np.sum(list(shares.values()), axis=0)
        n_bind = np.maximum(np.sum(list(binds.values()), axis=0), 1)
        return {key: v + np.where(binds[key], freed / n_bind, 0.0) for key, v in shares.items()}
