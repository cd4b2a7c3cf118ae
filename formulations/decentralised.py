"""``decentralised``: every robot solves its own step with a base formulation.

Each robot i plans alone (a group S = {i} of :mod:`scp_dzone.problem.team`), knowing only the
teammates within comm range (‖x_i − x_k‖ ≤ c_max, the scenario's ``comm_range``; every
teammate when it has none): their positions now and their last broadcast plans. A step is
``sweeps`` rounds: in a Jacobi round every robot plans at once from the plans of the round
before; in a Gauss–Seidel round the robots plan in turn, each from the newest plans. The
first round starts from the teammates staying where they are. The executed control of each
robot is its plan of the last round.

What robot i solves (``docs/maths/decentralised.md``): the base formulation (setting
``base``, default ``paper-baseline``) on the local scenario of its own robot, with

* the information of every known teammate at its broadcast planned position folded into the
  prior, so that its trace is the team's with the teammates at their plans;
* every sensing zone as in the team (its own ε);
* every comm zone as a sensing-type zone of radius δ·c̄_i, c̄_i = min(c_max, max_k ‖x_i − x_k‖
  + 2r) (an unknown teammate: c_max), r = √2·u_max·‖Λ‖₂ the largest one-step displacement.
  Whatever a teammate does within its box, c*_i of eq. max_dist at the executed positions is
  at most c̄_i, and the probability over nested disks is the larger one's: a local step that
  satisfies this row keeps the true team's jamming risk at most ε.

So a robot whose local start is feasible keeps the promise of a risk-aware base: every
executed step has exact risk ≤ ε in every zone, the comm zones included. The rows the
formulation promises (:meth:`Decentralised.promise`) are the team's rows of the base with the
comm rows' radius δ·min(‖x_i − x_j‖ + 2r, c_max): exactly the local rows at the start, so a
start that satisfies the promise is feasible for every robot. This is not recursive: a
teammate moving away can leave the next start outside a robot's row (its margin then starts
an elastic step, status ``"elastic"``, as any infeasible start).

``min_separation`` d is kept by splitting: robots i and k closer than d + 2r now keep to
their sides of the line through their midpoint normal to x_i − x_k, each at d/2 from it
(:func:`separation_zones`; both compute the same line from the positions now), so
‖x_i' − x_k'‖ ≥ d whatever each does on its side. It is conservative (the pair cannot turn
about each other within one step), recursively feasible (a start at separation d satisfies
both sides), and sound when every such pair knows each other: d + 2r ≤ c_max, or no comm
range. With Φ ≠ I it is not kept. The workspace is kept.

Work. The convex model of one robot's problem has the same shape for every robot and step
with the same number of near zones and is built once per shape (per worker). A robot's problem
weighs every target: its evaluation and linearisation are linear in N (the information sums),
and its convex model does not grow with N (two variables for a one-step base; the trace enters
as a gradient and a 2×2 curvature). Zones that cannot bind within one step are left out
(:func:`~scp_dzone.problem.team.far_zone`), so the rows are those of the zones near the robot.
The robots of a Jacobi round are independent; with ``workers`` ≥ 2 they run on a persistent
process pool of that many workers, each holding its own models (Gauss–Seidel is sequential).
The default is in process: on two shared cores the pool took 0.79 to 1.37 times the
in-process wall time per step at M = 6 … 48, two runs (``benchmarks/NOTES.md``).
"""

from __future__ import annotations

import atexit
import multiprocessing
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from typing import Any, ClassVar

import numpy as np

from scp_dzone.engine.iterate import SCPResult
from scp_dzone.engine.settings import SCPSettings
from scp_dzone.errors import SettingsError
from scp_dzone.loop.team import GroupPlanner, GroupStep
from scp_dzone.maths import kernels
from scp_dzone.problem.formulation import Formulation, unknown_setting
from scp_dzone.problem.registry import (
    formulation_names,
    load_plugins,
    loaded_plugins,
    resolve_formulation,
)
from scp_dzone.problem.risk_model import Promise
from scp_dzone.problem.step import StepState
from scp_dzone.problem.team import Outside, displacement_bound, half_plane_zone
from scp_dzone.scenario import Scenario, SensingZone

__all__ = [
    "SCHEMES",
    "Decentralised",
    "DecentralisedSettings",
    "TeamModels",
    "neighbours",
    "separation_zones",
    "solve_decentralised",
]

#: Values of ``DecentralisedSettings.scheme``.
SCHEMES = ("jacobi", "gauss-seidel")
NAME = "decentralised"


@dataclass(frozen=True, kw_only=True)
class DecentralisedSettings:
    """Settings of ``decentralised``.

    Parameters
    ----------
    scheme : {"jacobi", "gauss-seidel"}
        Every robot at once from the last round's plans, or in turn from the newest.
    sweeps : int
        Rounds per step, ≥ 1.
    base : str
        The registered formulation each robot solves (not ``decentralised``).
    workers : int
        0: the robots' problems run in this process; n ≥ 2: a Jacobi round runs on a
        persistent pool of n worker processes (not inside a worker process, such as a
        study's cell on a local pool: there the robots run in that process).
    base_settings : tuple of (name, value) pairs
        Settings of the base formulation (``effort``, ``horizon``, …). A keyword setting
        that is not one of the above goes here (:meth:`Decentralised.from_settings`), so a
        run records it and a rerun restores it.
    """

    scheme: str = "jacobi"
    sweeps: int = 1
    base: str = "paper-baseline"
    workers: int = 0
    base_settings: tuple = ()

    def __post_init__(self) -> None:
        if self.scheme not in SCHEMES:
            raise SettingsError("scheme", self.scheme, "must be 'jacobi' or 'gauss-seidel'")
        if isinstance(self.sweeps, bool) or not isinstance(self.sweeps, int) or self.sweeps < 1:
            raise SettingsError("sweeps", self.sweeps, "must be an integer >= 1")
        if not isinstance(self.base, str) or self.base == NAME:
            raise SettingsError(
                "base", self.base, f"must be a formulation name other than {NAME!r}"
            )
        if self.base not in formulation_names():
            names = ", ".join(n for n in formulation_names() if n != NAME)
            raise SettingsError("base", self.base, f"must be a registered formulation: {names}")
        w = self.workers
        if isinstance(w, bool) or not isinstance(w, int) or w < 0 or w == 1:
            raise SettingsError("workers", w, "must be 0 (in process) or an integer >= 2")
        object.__setattr__(self, "base_settings", _pairs(self.base_settings))

    def base_kwargs(self) -> dict[str, Any]:
        """The base's settings as keywords."""
        return dict(self.base_settings)


def _frozen(v: Any) -> Any:
    return tuple(_frozen(x) for x in v) if isinstance(v, list | tuple) else v


def _pairs(value: Any) -> tuple:
    """``base_settings`` as a tuple of (name, value) pairs, sorted by name."""
    items = value.items() if isinstance(value, dict) else value
    try:
        pairs = [(k, _frozen(v)) for k, v in items]
    except (TypeError, ValueError):
        raise SettingsError(
            "base_settings", value, "must be a list of [name, value] pairs"
        ) from None
    if not all(isinstance(k, str) for k, _ in pairs) or len({k for k, _ in pairs}) != len(pairs):
        raise SettingsError("base_settings", value, "must be [name, value] pairs, names distinct")
    return tuple(sorted(pairs))


def neighbours(scenario: Scenario, x: np.ndarray) -> np.ndarray:
    """Who knows whom: (M, M) bool, ‖x_i − x_k‖ ≤ c_max for k ≠ i (every k without a
    comm range)."""
    c_max = scenario.robots.comm_range
    d = np.linalg.norm(x[:, None] - x[None], axis=-1)
    known = np.ones_like(d, dtype=bool) if c_max is None else d <= c_max
    np.fill_diagonal(known, False)
    return known


# ------------------------------------------------------------------------ the worker side
_WORKER: dict[str, Any] = {}


def _init_worker(scenario: Scenario, base: str, own: dict, plugins: list[str]) -> None:
    # One BLAS thread per worker: the workers are the parallelism.
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    load_plugins(plugins)
    _WORKER["groups"] = GroupPlanner(scenario, base, **own)


def _light(step: GroupStep) -> GroupStep:
    """A step without its SCP record and local scenario (what travels back from a worker)."""
    return replace(step, scp=None, local=None)


def _plan_robots(task) -> list[GroupStep]:
    """Plan robots ``robots`` in a worker (the Jacobi round's share of one worker)."""
    state, robots, outsides, starts, extras, settings = task
    groups: GroupPlanner = _WORKER["groups"]
    groups.engine_settings = settings
    cpu = time.process_time()
    out = [
        _light(groups.plan(state, [i], o, iterate0=it0, extra=ex))
        for i, o, it0, ex in zip(robots, outsides, starts, extras, strict=True)
    ]
    for st in out:  # the worker's CPU time of the task, for the pool's record
        st.info["worker_cpu_ms"] = 1e3 * (time.process_time() - cpu) / len(out)
    return out


class TeamModels:
    """What ``Decentralised.build`` returns: the group planner (its convex models by shape)
    and, with ``workers`` ≥ 2, the persistent process pool."""

    def __init__(self, scenario: Scenario, settings: DecentralisedSettings, own: dict):
        self.groups = GroupPlanner(scenario, settings.base, **own)
        self.workers = settings.workers
        self._pool: ProcessPoolExecutor | None = None
        self._init = (scenario, settings.base, own, loaded_plugins())

    @property
    def pool(self) -> ProcessPoolExecutor:
        if self._pool is None:
            import sys

            # Forked on Linux (the workers inherit the imported toolkit), spawned elsewhere,
            # as the studies' local pool.
            method = "fork" if sys.platform.startswith("linux") else "spawn"
            ctx = multiprocessing.get_context(method)
            self._pool = ProcessPoolExecutor(
                self.workers, mp_context=ctx, initializer=_init_worker, initargs=self._init
            )
            atexit.register(self.close)
        return self._pool

    def close(self) -> None:
        """Shut the pool down (it is started on first use)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def __del__(self) -> None:
        self.close()


# --------------------------------------------------------------------------- the formulation
_RANK = ("optimal", "radius_min", "max_iterations", "elastic", "escape", "zero")


def _team_status(statuses: list[str]) -> str:
    """The worst of the robots' statuses ("fallback-…" counts as feasible)."""

    def rank(s):
        return _RANK.index(s) if s in _RANK else 1

    worst = max(statuses, key=rank)
    return "converged" if worst == "optimal" else worst


class Decentralised(Formulation):
    """Every robot solves its own step with the base formulation (module docstring).

    ``risk_aware`` is the base's: the class attribute is that of the default base,
    ``paper-baseline``; an instance carries its base's.
    """

    name = NAME
    Settings = DecentralisedSettings
    risk_aware = True
    #: ``min_separation`` is kept by splitting each close pair by a line (module docstring).
    separation_split: ClassVar[bool] = True

    @classmethod
    def from_settings(cls, scenario: Scenario, **values: Any) -> Decentralised:
        """Build from keyword settings: those of :class:`DecentralisedSettings` are its own,
        every other one is the base's (``base_settings``); a key that neither takes is a
        one-line SettingsError."""
        own_names = set(cls.setting_names())
        own = {k: v for k, v in values.items() if k in own_names}
        extra = {k: v for k, v in values.items() if k not in own_names}
        if extra:
            given = dict(_pairs(own.get("base_settings", ())))
            own["base_settings"] = tuple({**given, **extra}.items())
        settings = cls.Settings(**own)
        base = resolve_formulation(settings.base)
        allowed = set(base.setting_names())
        for key, value in settings.base_settings:
            if key not in allowed:
                names = sorted(own_names - {"base_settings"}) + sorted(allowed)
                raise unknown_setting(cls.name, key, value, names)
        return cls(scenario, settings)

    def __init__(self, scenario: Scenario, settings: DecentralisedSettings):
        super().__init__(scenario, settings)
        # The base on the whole team: its evaluation, horizon and rows (the promise's basis).
        self.groups = GroupPlanner(scenario, settings.base, **settings.base_kwargs())
        self.own = self.groups.own
        self.inner = self.groups.cls.from_settings(scenario, **self.own)
        self.risk_aware = bool(self.groups.cls.risk_aware)
        self.risk_model = self.inner.risk_model

    # -- the promise -----------------------------------------------------------------
    def enforced_eps(self, scenario: Scenario):
        return self.inner.enforced_eps(scenario)

    def promise(self) -> Promise | None:
        """The base's team rows with each comm row's radius δ·min(‖x_i − x_j‖ + 2r, c_max)
        (c_max alone when Φ ≠ I): the robots' local rows at the start."""
        promise = self.inner.promise()
        if promise is None or not promise.rows.is_comm.any():
            return promise
        rows = promise.rows
        r = displacement_bound(self.scenario)
        pad = rows.c_max if r is None else min(2.0 * r, rows.c_max)
        # min(d + pad, c_max) is the row's norm piece with offset δ·pad below the cap
        # c_max − pad, and δ·c_max above it (restriction._rows_for).
        offset = np.where(rows.is_comm, rows.delta * pad, rows.offset)
        return replace(promise, rows=replace(rows, offset=offset, c_max=rows.c_max - pad))

    # -- the contract ----------------------------------------------------------------
    @property
    def horizon(self) -> int:
        return self.inner.horizon

    def evaluate(self, state: StepState, iterate: np.ndarray, at=None):
        """The base's true objective and violations on the whole team."""
        return self.inner.evaluate(state, iterate, None)

    def build(self, scenario: Scenario) -> TeamModels:
        """The robots' models (built on first use, by shape) and the worker pool."""
        return TeamModels(scenario, self.settings, self.settings.base_kwargs())

    def engine(self):
        return solve_decentralised

    def initial_iterate(self, state: StepState, previous: Any) -> np.ndarray:
        return self.inner.initial_iterate(state, None)


def separation_zones(
    sc: Scenario, x: np.ndarray, known: np.ndarray, i: int, H: int
) -> list[SensingZone]:
    """The half-planes that keep robot i at ``min_separation`` d from its known teammates
    (:func:`~scp_dzone.problem.team.half_plane_zone`): one per teammate k closer than
    d + 2r now (farther ones cannot come within d in one step), with the normal
    a = (x_i − x_k)/‖x_i − x_k‖ taken from the lower index so that both robots split the
    pair by the same line."""
    d = sc.robots.min_separation
    r = displacement_bound(sc)
    if d is None or r is None:  # Φ ≠ I: no bound on a step, no half-plane (not kept)
        return []
    out = []
    for k in np.flatnonzero(known[i]):
        gap = float(np.linalg.norm(x[i] - x[k]))
        if gap >= d + 2.0 * r:
            continue
        lo, hi = (i, k) if i < k else (k, i)
        a = kernels.unit_or_e1((x[lo] - x[hi])[None])[0] * (1.0 if i == lo else -1.0)
        point = 0.5 * (x[i] + x[k]) + 0.5 * d * a
        # every position of the plan lies within ‖x_i − point‖ + H·r of the point
        reach = float(np.linalg.norm(x[i] - point)) + H * r
        out.append(half_plane_zone(a, point, reach, 1))
    return out


def _outside(sc: Scenario, x: np.ndarray, known: np.ndarray, planned: np.ndarray, i: int):
    """What robot i knows of its teammates: the known ones' positions and plans."""
    return [
        Outside(index=k, position=x[k], planned=planned[k]) if known[i, k] else Outside(index=k)
        for k in range(sc.M)
        if k != i
    ]


def solve_decentralised(
    form: Decentralised,
    model: TeamModels,
    state: StepState,
    iterate0: np.ndarray,
    settings: SCPSettings,
) -> SCPResult:
    """The engine of ``decentralised``: ``sweeps`` rounds of the robots' own steps."""
    t0 = time.perf_counter()
    sc, s = form.scenario, form.settings
    M, H = sc.M, form.horizon
    x = state.x
    known = neighbours(sc, x)
    extras = [separation_zones(sc, x, known, i, H) for i in range(M)]
    U0 = np.asarray(iterate0, dtype=float).reshape(H, M, 2)
    planned = form.inner.next_positions(state, U0[0])
    groups = model.groups
    groups.engine_settings = settings
    steps: list[GroupStep | None] = [None] * M
    records: list[dict] = []
    iterations = 0
    # No pool inside a worker process (a study's cell): a pool nested in a pool's worker
    # hung (forked or spawned); the robots then run in that process.
    nested = multiprocessing.parent_process() is not None
    parallel = s.scheme == "jacobi" and model.workers >= 2 and M > 1 and not nested
    for sweep in range(s.sweeps):
        if s.scheme == "jacobi":
            outs = [_outside(sc, x, known, planned, i) for i in range(M)]
            starts = [None if st is None else st.plan.reshape(H, 2) for st in steps]
            if parallel:
                chunks = np.array_split(np.arange(M), model.workers)
                tasks = [
                    (
                        state,
                        c.tolist(),
                        [outs[i] for i in c],
                        [starts[i] for i in c],
                        [extras[i] for i in c],
                        settings,
                    )
                    for c in chunks
                    if c.size
                ]
                done = [st for part in model.pool.map(_plan_robots, tasks) for st in part]
            else:
                done = [
                    groups.plan(state, [i], outs[i], iterate0=starts[i], extra=extras[i])
                    for i in range(M)
                ]
            for i, st in enumerate(done):
                steps[i] = st
            planned = planned.copy()
            for i, st in enumerate(done):
                planned[i] = x[i] @ sc.dynamics.Phi.T + st.u[0] @ sc.dynamics.Lambda.T
        else:
            for i in range(M):
                # From its own plan of the last round: that plan is feasible for the robot's
                # rows (they depend on the positions now only), and SCP accepts only steps
                # that lower the merit, so every update lowers the team's objective.
                start = None if steps[i] is None else steps[i].plan.reshape(H, 2)
                out = _outside(sc, x, known, planned, i)
                st = groups.plan(state, [i], out, iterate0=start, extra=extras[i])
                steps[i] = st
                planned[i] = x[i] @ sc.dynamics.Phi.T + st.u[0] @ sc.dynamics.Lambda.T
        iterations += sum(st.iterations for st in steps)
        for i, st in enumerate(steps):
            if st.scp is not None:
                records += [{**r, "robot": i, "sweep": sweep} for r in st.scp.records]
    U = np.stack([st.plan[:, 0] for st in steps], axis=1)  # (H, M, 2)
    iterate = U.reshape(H * M, 2)
    statuses = [st.status for st in steps]
    return SCPResult(
        iterate=iterate,
        evaluation=form.evaluate(state, iterate),
        status=_team_status(statuses),
        iterations=int(iterations),
        solve_ms=1e3 * (time.perf_counter() - t0),
        records=records,
        solvers_used=sorted({v for st in steps for v in st.solvers}),
        initial=form.evaluate(state, iterate0),
    )
