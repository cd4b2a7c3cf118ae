"""The closed-loop simulator: plan, move, measure, update, for a number of steps.

``simulate(scenario, formulation, steps=..., seed=...)`` runs the receding-horizon loop of the paper
(Sec. Simulations) and returns a :class:`~scp_dzone.reporting.result.SimulationResult`: tidy
DataFrames of the robots, the targets, the per-step planner record and the exact risk of every robot
in every danger zone, with summary properties on top (cvxportfolio's backtest-result pattern).

One step k = 0, …, T−1, from the true robot positions x, true targets z and the EKF
estimate (ẑ, P):

1. the planner sees ``x + N(0, σ_loc²)`` (localisation noise, off by default) and
   ``(ẑ, P)``, and returns u (:meth:`~scp_dzone.loop.planner.Planner.plan`, which recovers
   from solver trouble itself and reports how in its status);
2. the robots move, ``x ← Φ x + Λ u + N(0, σ_act²)`` (eq. opt_dynamics, actuation noise);
3. the targets move to ``scenario.target_positions(k + 1)``;
4. danger (``[simulation] danger``, :mod:`scp_dzone.loop.danger`): with ``"observe"`` or
   ``"realised"``, which robots the true sources hit at the new positions; ``"realised"``
   fails their sensors and drops jammed robots' measurements; with ``failure_aware`` on
   (:mod:`scp_dzone.loop.aware`), step 1 at the next step is told what the robots know of
   it (whose sensor is lost, who is jammed) and the robots frame gains a ``group``
   column: who planned with whom;
5. EKF: random-walk prediction ``P⁻ = P + qI``, then range-bearing measurements taken from
   the true robot positions and the Kalman update (:mod:`scp_dzone.maths.sensing`) with the
   *delivered* measurements only (none delivered: the prediction stands). The estimator
   is given the true robot positions: localisation noise models the planner's error only.

Three generators spawned from ``np.random.SeedSequence(seed)`` (measurement, localisation,
actuation) make a run reproducible from its seed, and switching one noise source on leaves
the draws of the others unchanged. Measurements are drawn for every robot, delivered or
not, so realised danger does not shift the measurement stream either. The true sources
come from a fourth stream of their own, seeded by ``[simulation] source_seed``
(:func:`scp_dzone.loop.danger.source_path`); the planner never sees them. With
``danger = "none"`` (the default) nothing is drawn and no column is added.

:func:`prepare` does every check of a run without simulating (a caller can then check its
output folder before the long work); :func:`rerun` runs a saved run folder again from its
``scenario.toml`` and ``run.toml`` (:mod:`scp_dzone.reporting.runs`), with identical frames on the
same machine except the wall-clock ``solve_ms``.
"""

from __future__ import annotations

import math
import numbers
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from scp_dzone.errors import SettingsError
from scp_dzone.loop.aware import GROUP, FailureAware
from scp_dzone.loop.danger import DangerStep, DangerTracker, zone_names
from scp_dzone.loop.planner import Planner, PlanStep, next_positions
from scp_dzone.maths import ekf, risk
from scp_dzone.problem.restriction import row_margins
from scp_dzone.problem.risk_model import Promise
from scp_dzone.reporting.result import RISK_TOL, SimulationResult, frames_differ
from scp_dzone.reporting.runs import DANGER_DEFAULTS, RunRecord, read_run_record
from scp_dzone.scenario import Scenario, load_scenario
from scp_dzone.scenario.model import DANGER_MODES

__all__ = [
    "RISK_TOL",
    "RunSetup",
    "SimulationResult",
    "frames_differ",
    "prepare",
    "prepare_rerun",
    "rerun",
    "simulate",
]

#: Simulation settings that may be overridden by keyword (the rest of ``**settings`` go
#: to the planner).
_NOISE_KEYS = ("localization_noise", "actuation_noise")
#: The danger mode may be overridden by keyword too (``--set danger=realised``): a built-in
#: then runs under realised danger without a copy of its file.
DANGER = "danger"


def _danger(value: Any) -> str:
    if value not in DANGER_MODES:
        raise SettingsError(DANGER, value, f"must be one of {', '.join(DANGER_MODES)}")
    return value


def _count(name: str, value: Any) -> int:
    # bool is an Integral, but `steps=True` is surely a mistake.
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 0:
        raise SettingsError(name, value, "must be an integer >= 0")
    return int(value)


def _noise(name: str, value: Any) -> float:
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool)
    if not (ok and math.isfinite(value) and value >= 0):
        raise SettingsError(name, value, "must be a finite number >= 0")
    return float(value)


def _zone_risk(scenario: Scenario, x: np.ndarray, promise: Promise | None) -> list[tuple]:
    """(zone, kind, robots-frame column, eps (M,), eps of the scenario (M,), margin (M,))
    per zone; the exact probability is :func:`_zone_probabilities`' (for many steps at once).

    ``eps`` is the bound the formulation's rows enforce for each robot (the scenario's when
    it enforces none) and ``margin`` the least margin of those rows at the paper's direction
    a = (μ − x)/‖μ − x‖ (g of eq. type_I_determin, h of eq. type_II_determin with the
    formulation's risk model); margin ≥ 0 implies probability ≤ eps for the sources the
    risk model admits. Without a promise the margin is the paper's Gaussian one.
    The probability is under the zone's true distribution ``zn.source``
    (:mod:`scp_dzone.maths.sources`); the margins, as the planner's, use only μ and Σ.
    """
    M, out = scenario.M, []
    rows = None if promise is None else promise.rows
    margins = None if rows is None else row_margins(rows, x)

    def enforced(kind: str, index: int, zn, paper_margin) -> tuple[np.ndarray, np.ndarray]:
        if rows is None:
            return zn.eps, paper_margin()
        mask = (rows.is_comm == (kind == "comm")) & (rows.zone == index)
        least = np.full(M, np.inf)
        np.minimum.at(least, rows.robot[mask], margins[mask])
        return promise.eps_of(kind, index, M), least

    for i, zn in enumerate(scenario.sensing_zones):
        eps, g = enforced(
            "sensing",
            i,
            zn,
            lambda zn=zn: risk.sensing_margin(x, zn.mean, zn.cov, zn.radius, zn.eps),
        )
        out.append((f"sensing_{i}", "sensing", f"p_sensing_{i}", eps, zn.eps, g))
    if scenario.comm_zones:
        c_max = scenario.robots.comm_range
        c_star = risk.comm_radius(x, c_max)
        for i, zn in enumerate(scenario.comm_zones):
            eps, h = enforced(
                "comm",
                i,
                zn,
                lambda zn=zn: risk.comm_margin(x, c_star, zn.mean, zn.cov, zn.delta, zn.eps),
            )
            out.append((f"comm_{i}", "comm", f"p_jamming_{i}", eps, zn.eps, h))
    return out


def _zone_probabilities(scenario: Scenario, x: np.ndarray) -> list[np.ndarray]:
    """The exact probability of every zone (sensing, then comm) at robot positions ``x``
    (..., M, 2), shape (..., M) each: one vectorised evaluation for any number of steps
    (c*_i of each step from that step's positions, eq. max_dist)."""
    out = [
        risk.sensing_probability(x, zn.mean, zn.cov, zn.radius, source=zn.source)
        for zn in scenario.sensing_zones
    ]
    c_max = scenario.robots.comm_range
    out += [
        risk.jamming_probability(x, zn.mean, zn.cov, zn.delta, c_max, source=zn.source)
        for zn in scenario.comm_zones
    ]
    return out


_ROBOT_COLS = ("step", "robot", "x", "y", "ux", "uy")
_TARGET_COLS = ("step", "target", "x", "y", "x_hat", "y_hat", "P_xx", "P_xy", "P_yy")
_RISK_COLS = (
    "step",
    "robot",
    "zone",
    "kind",
    "distribution",
    "probability",
    "eps",
    "eps_scenario",
    "margin",
    "p_any",
    "eps_any",
)
_STEP_COLS = (
    "objective",
    "iterations",
    "solve_ms",
    "status",
    "violation",
    "solver",
    "failed_solves",
    "error",
)
_INITIAL = (math.nan, 0, math.nan, "initial", math.nan, "", 0, "")


def _cols(names, values) -> dict[str, Any]:
    return dict(zip(names, values, strict=True))


class _Recorder:
    """Accumulates one record per recorded step; builds the tidy frames once at the end
    (appending to DataFrames inside the loop would be quadratic).

    The exact probabilities of the executed positions are computed at the end too, for
    every step at once (:func:`_zone_probabilities`): a call per zone instead of one per
    zone and step, most of whose time was per call.
    """

    def __init__(
        self, scenario: Scenario, promise: Callable[[], Promise | None], *, groups: bool = False
    ):
        self.sc = scenario
        # A failure-aware run records who planned with whom (the `group` column).
        self.groups = groups
        # Asked at every record: a formulation may re-allocate its ε from step to step.
        self.promise = promise
        self.robots: list[dict[str, Any]] = []
        self.targets: list[dict[str, Any]] = []
        self.risk: list[dict[str, Any]] = []
        self.steps: list[dict[str, Any]] = []
        # The risk frame's `distribution` column: each zone's true source law, by zone name.
        zones = (*scenario.sensing_zones, *scenario.comm_zones)
        self.law = {
            name: z.source.name for name, z in zip(zone_names(scenario), zones, strict=True)
        }
        # Per recorded step: positions, its robots-frame record and its risk rows, whose
        # probabilities (and p_any) are filled in by _fill_probabilities.
        self._pending: list[tuple[np.ndarray, dict[str, Any], list[dict[str, Any]]]] = []

    def add(
        self, k: int, x, u, z, z_hat, P, step: PlanStep | None, danger: DangerStep | None = None
    ) -> None:
        M, N = self.sc.M, self.sc.N
        rob = _cols(_ROBOT_COLS, (np.full(M, k), np.arange(M), *x.T, *u.T))
        promise = self.promise()
        zones = _zone_risk(self.sc, x, promise)
        joint = None if promise is None else promise.joint_eps
        eps_any = np.full(M, np.nan) if joint is None else joint
        rows = []
        for zone, kind, col, eps, eps_sc, margin in zones:
            rob[col] = None  # placeholders, in their column's place
            law = [self.law[zone]] * M
            values = (np.full(M, k), np.arange(M), [zone] * M, [kind] * M, law, None, eps, eps_sc)
            rows.append(_cols(_RISK_COLS, (*values, margin, None, eps_any)))
        self.risk.extend(rows)
        self._pending.append((np.array(x, dtype=float), rob, rows))
        if danger is not None:
            for zone, inside in zip(zone_names(self.sc), danger.inside.T, strict=True):
                rob[f"inside_{zone}"] = inside
            rob["sensor_ok"] = danger.sensor_ok
            # Nothing is measured at the initial state.
            rob["delivered"] = danger.delivered if k > 0 else np.zeros(M, dtype=bool)
        if self.groups:  # the group that planned this row's control; -1: nothing planned
            rob["group"] = np.full(M, -1) if step is None else step.info[GROUP]
        self.robots.append(rob)
        est = (*z.T, *z_hat.T, P[:, 0, 0], P[:, 0, 1], P[:, 1, 1])
        self.targets.append(_cols(_TARGET_COLS, (np.full(N, k), np.arange(N), *est)))
        row = _INITIAL  # the initial state: nothing was planned
        if step is not None:
            solver, error = ",".join(step.solvers), str(step.info.get("error", ""))
            failed = 0 if step.scp is None else step.scp.failed_solves
            failed = step.info.get("failed_solves", failed)  # a step planned in groups
            row = (
                float(step.objective),
                int(step.iterations),
                float(step.solve_ms),
                step.status,
                float(step.violation),
                solver,
                failed,
                error,
            )
        trace = float(np.trace(P, axis1=1, axis2=2).sum())
        self.steps.append({"step": k, "trace": trace, **_cols(_STEP_COLS, row)})

    def _fill_probabilities(self) -> None:
        if not self._pending:
            return
        cols = [f"p_sensing_{i}" for i in range(len(self.sc.sensing_zones))]
        cols += [f"p_jamming_{i}" for i in range(len(self.sc.comm_zones))]
        if cols:
            X = np.stack([x for x, _, _ in self._pending])  # (steps, M, 2)
            P = _zone_probabilities(self.sc, X)
            # Union risk over the robot's zones, exact for the independent sources drawn here.
            p_any = 1.0 - np.prod([1.0 - p for p in P], axis=0)
            for t, (_, rob, rows) in enumerate(self._pending):
                for col, p, row in zip(cols, P, rows, strict=True):
                    rob[col] = row["probability"] = p[t]
                    row["p_any"] = p_any[t]
        self._pending = []

    def frames(self) -> dict[str, pd.DataFrame]:
        self._fill_probabilities()

        def stack(rows, cols):
            if not rows:  # a scenario without zones has an empty risk frame
                return pd.DataFrame({c: [] for c in cols})
            return pd.DataFrame({c: np.concatenate([r[c] for r in rows]) for c in rows[0]})

        return {
            "robots": stack(self.robots, _ROBOT_COLS),
            "targets": stack(self.targets, _TARGET_COLS),
            "steps": pd.DataFrame(self.steps),
            "risk": stack(self.risk, _RISK_COLS),
        }


def _fuse(z_hat, P_prior, x, y, sc: Scenario, delivered: np.ndarray):
    """The update with the delivered robots' measurements; the prediction when none is."""
    if delivered.all():
        return ekf.iekf_update(z_hat, P_prior, x, y, sc.sensor)
    if not delivered.any():
        return z_hat, P_prior
    return ekf.iekf_update(z_hat, P_prior, x[delivered], y[delivered], sc.sensor)


@dataclass(frozen=True, kw_only=True)
class RunSetup:
    """A validated run, ready to go: what :func:`prepare` checked before any simulation.

    Attributes
    ----------
    scenario : Scenario
        The scenario as it will run: ``steps`` (when ≥ 1), seed and noise overrides applied.
    planner : Planner
        The planner (its convex model is built on the first step).
    steps, seed : int
        Control steps and seed of the run.
    record : RunRecord
        What ``run.toml`` will hold (settings in force, noise, seed, steps, versions).
    """

    scenario: Scenario
    planner: Any
    steps: int
    seed: int
    record: RunRecord

    def run(self, *, progress: bool = False) -> SimulationResult:
        """Simulate this set-up (:func:`simulate`)."""
        return simulate(
            self.scenario, steps=self.steps, seed=self.seed, progress=progress, planner=self.planner
        )


def prepare(
    scenario: Scenario | str | Path,
    formulation: str | None = None,
    *,
    steps: int | None = None,
    seed: int | None = None,
    source_seed: int | None = None,
    planner: Any = None,
    **settings: Any,
) -> RunSetup:
    """Validate everything a run needs, without simulating (arguments of :func:`simulate`).

    Every user error (scenario, steps, seed, noise, planner settings) is raised here, so a
    caller can also check its output folder (:func:`scp_dzone.reporting.runs.check_output_dir`, with
    :func:`scp_dzone.reporting.runs.default_run_dir` of ``record``) before the long work starts.

    Returns
    -------
    RunSetup
    """
    sc = load_scenario(scenario)
    T = sc.steps if steps is None else _count("steps", steps)
    seed = sc.simulation.seed if seed is None else _count("seed", seed)
    if source_seed is not None:
        source_seed = _count("source_seed", source_seed)
    else:
        source_seed = sc.simulation.source_seed
    noise = {k: _noise(k, settings.pop(k)) for k in _NOISE_KEYS if k in settings}
    if DANGER in settings:  # before the planner, whose failure_aware depends on it
        noise[DANGER] = _danger(settings.pop(DANGER))
    # The scenario as run: its TOML reproduces the run (a 0-step run keeps the scenario's
    # own steps, since a scenario file needs steps >= 1; run.toml records the 0).
    sim = replace(sc.simulation, seed=seed, source_seed=source_seed, **noise)
    sc = replace(sc, steps=T if T >= 1 else sc.steps, simulation=sim)
    if planner is None:
        planner = Planner(sc, formulation, **settings)
    else:
        if settings:
            rule = "give planner settings to the Planner, not with planner="
            raise SettingsError("settings", sorted(settings), rule)
        if planner.scenario.shape != sc.shape:
            rule = f"must match the scenario's shape {sc.shape}"
            raise SettingsError("planner", f"shape {planner.scenario.shape}", rule)
    in_force = getattr(planner, "settings_in_force", None)
    in_force = in_force() if in_force is not None else {"engine": {}, "settings": {}}
    record = RunRecord(
        formulation=planner.name,
        engine=in_force["engine"],
        settings=in_force["settings"],
        seed=seed,
        steps=T,
        localization_noise=sim.localization_noise,
        actuation_noise=sim.actuation_noise,
        danger={k: getattr(sim, k) for k in DANGER_DEFAULTS},
    )
    return RunSetup(scenario=sc, planner=planner, steps=T, seed=seed, record=record)


def prepare_rerun(run_dir: str | Path, *, name: str = "run_dir") -> RunSetup:
    """The set-up of a saved run: its ``scenario.toml`` and every setting of its ``run.toml``
    passed explicitly (so a ``[planner]`` table or a changed default cannot alter it).

    Raises
    ------
    SettingsError
        When ``run_dir`` is not a complete run folder (no ``run.toml``).
    """
    record = read_run_record(run_dir, name=name)
    path = Path(run_dir) / "scenario.toml"
    if not path.is_file():
        raise SettingsError(name, str(run_dir), "has no scenario.toml: not a run folder")
    return prepare(
        path,
        record.formulation,
        steps=record.steps,
        seed=record.seed,
        source_seed=record.danger["source_seed"],
        **record.noise,
        **record.planner_settings(),
    )


def rerun(run_dir: str | Path, *, progress: bool = False) -> SimulationResult:
    """Run a saved run folder again; on the same machine its frames are identical.

    Equal except the wall-clock column ``steps.solve_ms`` (see :func:`prepare_rerun`).
    """
    return prepare_rerun(run_dir).run(progress=progress)


def simulate(
    scenario: Scenario | str | Path,
    formulation: str | None = None,
    *,
    steps: int | None = None,
    seed: int | None = None,
    source_seed: int | None = None,
    progress: bool = False,
    planner: Planner | None = None,
    **settings: Any,
) -> SimulationResult:
    """Run the closed loop and record everything (module docstring for one step).

    Parameters
    ----------
    scenario : Scenario, str or Path
        The scenario, or anything :func:`~scp_dzone.scenario.load.load_scenario` accepts.
    formulation : str, optional
        Registered formulation name, used when ``planner`` is not given; default the
        scenario's ``[planner] formulation``, else ``"paper-baseline"``
        (:class:`~scp_dzone.loop.planner.Planner`).
    steps : int, optional
        Control steps T ≥ 0 (default ``scenario.steps``); 0 records only the initial state.
    seed : int, optional
        Seed ≥ 0 of all noise (default ``scenario.simulation.seed``).
    source_seed : int, optional
        Seed ≥ 0 of the true sources' stream (default ``scenario.simulation.source_seed``;
        used only when ``[simulation] danger`` is not ``"none"``).
    progress : bool
        Show a tqdm progress bar.
    planner : Planner, optional
        A prepared planner (its convex model is reused); it must have the scenario's shape.
        Its warm start is reset so that the run depends only on the seed.
    **settings
        ``localization_noise`` / ``actuation_noise`` override the scenario's simulation
        settings (standard deviations ≥ 0), and ``danger`` its danger mode (one of
        ``"none"``, ``"observe"``, ``"realised"``); everything else goes to
        ``Planner(scenario, formulation, **settings)``, over the scenario's ``[planner]``
        defaults.

    Returns
    -------
    SimulationResult

    Raises
    ------
    SettingsError
        For a bad ``steps``, ``seed``, noise level or planner setting, or a planner whose
        shape differs from the scenario's.

    See Also
    --------
    prepare : the same checks without simulating; rerun : a saved run folder again.
    """
    setup = prepare(
        scenario,
        formulation,
        steps=steps,
        seed=seed,
        source_seed=source_seed,
        planner=planner,
        **settings,
    )
    sc, T, seed, planner = setup.scenario, setup.steps, setup.seed, setup.planner
    formulation = planner.name
    planner.reset()
    sigma_loc, sigma_act = sc.simulation.localization_noise, sc.simulation.actuation_noise
    seeds = np.random.SeedSequence(seed).spawn(3)
    rng_meas, rng_loc, rng_act = map(np.random.default_rng, seeds)

    M, N = sc.M, sc.N
    x = np.array(sc.robots.start, dtype=float)
    z = sc.target_positions(0)
    z_hat = np.stack([np.asarray(tg.z0_hat, dtype=float) for tg in sc.targets])
    P = np.repeat(sc.estimator.initial_cov * np.eye(2)[None], N, axis=0)
    aware = FailureAware(planner) if getattr(planner, "failure_aware", False) else None
    rec = _Recorder(sc, planner.promise, groups=aware is not None)
    tracker = DangerTracker(sc, T) if sc.simulation.danger != "none" else None
    danger = tracker.step(0, x) if tracker is not None else None
    rec.add(0, x, np.zeros((M, 2)), z, z_hat, P, None, danger)

    t0 = time.perf_counter()
    bar = tqdm(total=T, disable=not progress, desc=f"{sc.name} / {formulation}", unit="step")
    try:
        for k in range(T):
            x_seen = x + rng_loc.normal(0.0, sigma_loc, x.shape) if sigma_loc > 0 else x
            if aware is None:
                step = planner.plan(x_seen, z_hat, P)
            else:  # the robots know whose sensor is lost and who is jammed now
                step = aware.plan(k, x_seen, z_hat, P, danger)
            u = np.asarray(step.u, dtype=float)
            x = next_positions(sc, x, u)
            if sigma_act > 0:
                x = x + rng_act.normal(0.0, sigma_act, x.shape)
            z = sc.target_positions(k + 1)
            z_hat, P_prior = ekf.ekf_predict(z_hat, P, sc.estimator.process_noise)
            y = ekf.measure(x, z, sc.sensor, rng_meas)
            if tracker is None:
                z_hat, P = ekf.iekf_update(z_hat, P_prior, x, y, sc.sensor)
            else:
                danger = tracker.step(k + 1, x)
                z_hat, P = _fuse(z_hat, P_prior, x, y, sc, danger.delivered)
            rec.add(k + 1, x, u, z, z_hat, P, step, danger)
            bar.update()
            bar.set_postfix_str(step.status, refresh=False)
    finally:
        bar.close()
    return SimulationResult(
        scenario=sc,
        formulation=formulation,
        seed=seed,
        settings={k: v for k, v in settings.items() if k not in _NOISE_KEYS},
        record=setup.record,
        elapsed_s=time.perf_counter() - t0,
        **rec.frames(),
    )
