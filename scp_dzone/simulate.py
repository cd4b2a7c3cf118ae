"""The closed-loop simulator: plan, move, measure, update, for a number of steps.

``simulate(scenario, formulation, steps=..., seed=...)`` runs the receding-horizon loop of
the paper (Sec. Simulations) and returns a :class:`SimulationResult`: tidy DataFrames of the
robots, the targets, the per-step planner record and the exact risk of every robot in every
danger zone, with summary properties on top (cvxportfolio's backtest-result pattern).

One step k = 0, …, T−1, from the true robot positions x, true targets z and the EKF
estimate (ẑ, P):

1. the planner sees ``x + N(0, σ_loc²)`` (localisation noise, off by default) and
   ``(ẑ, P)``, and returns u (:meth:`~scp_dzone.planner.Planner.plan`, which recovers
   from solver trouble itself and reports how in its status);
2. the robots move, ``x ← Φ x + Λ u + N(0, σ_act²)`` (eq. opt_dynamics, actuation noise);
3. the targets move to ``scenario.target_positions(k + 1)``;
4. EKF: random-walk prediction ``P⁻ = P + qI``, then range-bearing measurements taken from
   the true robot positions and the Kalman update (:mod:`scp_dzone.sensing`). The estimator
   is given the true robot positions: localisation noise models the planner's error only.

Three generators spawned from ``np.random.SeedSequence(seed)`` (measurement, localisation,
actuation) make a run reproducible from its seed, and switching one noise source on leaves
the draws of the others unchanged.
"""

from __future__ import annotations

import json
import math
import numbers
import time
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from . import ekf, risk
from .errors import SettingsError
from .planner import Planner, PlanStep, next_positions
from .scenario import Scenario, load_scenario, parse_scenario

__all__ = ["SimulationResult", "simulate"]

#: Tolerance on ε when counting risk violations (the exact probability is accurate to 1e-10).
RISK_TOL = 1e-9
#: Statuses that are not a fallback (``fallbacks`` counts every other status).
_NORMAL = ("optimal", "initial")
#: Simulation settings that may be overridden by keyword (the rest of ``**settings`` go
#: to the planner).
_NOISE_KEYS = ("localization_noise", "actuation_noise")
_FILES = ("robots", "targets", "steps", "risk")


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


def _zone_risk(scenario: Scenario, x: np.ndarray) -> list[tuple]:
    """(zone, kind, robots-frame column, exact probability (M,), eps (M,), margin (M,)) per
    zone; eps is each robot's own bound.

    The margin is g of eq. type_I_determin or h of eq. type_II_determin at the paper's
    direction a = (μ − x)/‖μ − x‖; margin ≥ 0 implies probability ≤ ε.
    """
    out = []
    for i, zn in enumerate(scenario.sensing_zones):
        p = risk.sensing_probability(x, zn.mean, zn.cov, zn.radius)
        g = risk.sensing_margin(x, zn.mean, zn.cov, zn.radius, zn.eps)
        out.append((f"sensing_{i}", "sensing", f"p_sensing_{i}", p, zn.eps, g))
    if scenario.comm_zones:
        c_max = scenario.robots.comm_range
        c_star = risk.comm_radius(x, c_max)
        for i, zn in enumerate(scenario.comm_zones):
            p = risk.jamming_probability(x, zn.mean, zn.cov, zn.delta, c_max)
            h = risk.comm_margin(x, c_star, zn.mean, zn.cov, zn.delta, zn.eps)
            out.append((f"comm_{i}", "comm", f"p_jamming_{i}", p, zn.eps, h))
    return out


_ROBOT_COLS = ("step", "robot", "x", "y", "ux", "uy")
_TARGET_COLS = ("step", "target", "x", "y", "x_hat", "y_hat", "P_xx", "P_xy", "P_yy")
_RISK_COLS = ("step", "robot", "zone", "kind", "probability", "eps", "margin")
_STEP_COLS = ("objective", "iterations", "solve_ms", "status", "violation", "solver", "error")
_INITIAL = (math.nan, 0, math.nan, "initial", math.nan, "", "")


def _cols(names, values) -> dict[str, Any]:
    return dict(zip(names, values, strict=True))


class _Recorder:
    """Accumulates one record per recorded step; builds the tidy frames once at the end
    (appending to DataFrames inside the loop would be quadratic)."""

    def __init__(self, scenario: Scenario):
        self.sc = scenario
        self.robots: list[dict[str, Any]] = []
        self.targets: list[dict[str, Any]] = []
        self.risk: list[dict[str, Any]] = []
        self.steps: list[dict[str, Any]] = []

    def add(self, k: int, x, u, z, z_hat, P, step: PlanStep | None) -> None:
        M, N = self.sc.M, self.sc.N
        rob = _cols(_ROBOT_COLS, (np.full(M, k), np.arange(M), *x.T, *u.T))
        for zone, kind, col, p, eps, margin in _zone_risk(self.sc, x):
            rob[col] = p
            values = (np.full(M, k), np.arange(M), [zone] * M, [kind] * M, p, eps, margin)
            self.risk.append(_cols(_RISK_COLS, values))
        self.robots.append(rob)
        est = (*z.T, *z_hat.T, P[:, 0, 0], P[:, 0, 1], P[:, 1, 1])
        self.targets.append(_cols(_TARGET_COLS, (np.full(N, k), np.arange(N), *est)))
        row = _INITIAL  # the initial state: nothing was planned
        if step is not None:
            solver, error = ",".join(step.solvers), str(step.info.get("error", ""))
            row = (float(step.objective), int(step.iterations), float(step.solve_ms),
                   step.status, float(step.violation), solver, error)  # fmt: skip
        trace = float(np.trace(P, axis1=1, axis2=2).sum())
        self.steps.append({"step": k, "trace": trace, **_cols(_STEP_COLS, row)})

    def frames(self) -> dict[str, pd.DataFrame]:
        def stack(rows, cols):
            if not rows:  # a scenario without zones has an empty risk frame
                return pd.DataFrame({c: [] for c in cols})
            return pd.DataFrame({c: np.concatenate([r[c] for r in rows]) for c in rows[0]})

        return {"robots": stack(self.robots, _ROBOT_COLS),
                "targets": stack(self.targets, _TARGET_COLS),
                "steps": pd.DataFrame(self.steps),
                "risk": stack(self.risk, _RISK_COLS)}  # fmt: skip


def simulate(
    scenario: Scenario | str | Path,
    formulation: str = "paper-baseline",
    *,
    steps: int | None = None,
    seed: int | None = None,
    progress: bool = False,
    planner: Planner | None = None,
    **settings: Any,
) -> SimulationResult:
    """Run the closed loop and record everything (module docstring for one step).

    Parameters
    ----------
    scenario : Scenario, str or Path
        The scenario, or anything :func:`~scp_dzone.scenario.load_scenario` accepts.
    formulation : str
        Registered formulation name, used when ``planner`` is not given.
    steps : int, optional
        Control steps T ≥ 0 (default ``scenario.steps``); 0 records only the initial state.
    seed : int, optional
        Seed ≥ 0 of all noise (default ``scenario.simulation.seed``).
    progress : bool
        Show a tqdm progress bar.
    planner : Planner, optional
        A prepared planner (its convex model is reused); it must have the scenario's shape.
        Its warm start is reset so that the run depends only on the seed.
    **settings
        ``localization_noise`` / ``actuation_noise`` override the scenario's simulation
        settings (standard deviations ≥ 0); everything else goes to
        ``Planner(scenario, formulation, **settings)``.

    Returns
    -------
    SimulationResult

    Raises
    ------
    SettingsError
        For a bad ``steps``, ``seed``, noise level or planner setting, or a planner whose
        shape differs from the scenario's.
    """
    sc = load_scenario(scenario)
    T = sc.steps if steps is None else _count("steps", steps)
    seed = sc.simulation.seed if seed is None else _count("seed", seed)
    noise = {k: _noise(k, settings.pop(k)) for k in _NOISE_KEYS if k in settings}
    # Record the noise actually used in the scenario, so that save() reproduces the run.
    sc = replace(sc, simulation=replace(sc.simulation, seed=seed, **noise))
    if planner is None:
        planner = Planner(sc, formulation, **settings)
    else:
        if settings:
            rule = "give planner settings to the Planner, not with planner="
            raise SettingsError("settings", sorted(settings), rule)
        if planner.scenario.shape != sc.shape:
            rule = f"must match the scenario's shape {sc.shape}"
            raise SettingsError("planner", f"shape {planner.scenario.shape}", rule)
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
    rec = _Recorder(sc)
    rec.add(0, x, np.zeros((M, 2)), z, z_hat, P, None)

    t0 = time.perf_counter()
    bar = tqdm(total=T, disable=not progress, desc=f"{sc.name} / {formulation}", unit="step")
    try:
        for k in range(T):
            x_seen = x + rng_loc.normal(0.0, sigma_loc, x.shape) if sigma_loc > 0 else x
            step = planner.plan(x_seen, z_hat, P)
            u = np.asarray(step.u, dtype=float)
            x = next_positions(sc, x, u)
            if sigma_act > 0:
                x = x + rng_act.normal(0.0, sigma_act, x.shape)
            z = sc.target_positions(k + 1)
            z_hat, P_prior = ekf.ekf_predict(z_hat, P, sc.estimator.process_noise)
            y = ekf.measure(x, z, sc.sensor, rng_meas)
            z_hat, P = ekf.ekf_update(z_hat, P_prior, x, y, sc.sensor)
            rec.add(k + 1, x, u, z, z_hat, P, step)
            bar.update()
            bar.set_postfix_str(step.status, refresh=False)
    finally:
        bar.close()
    return SimulationResult(scenario=sc, formulation=formulation, seed=seed,
                            settings=dict(settings), elapsed_s=time.perf_counter() - t0,
                            **rec.frames())  # fmt: skip


def _json(v: Any) -> Any:
    """JSON-ready scalars: numpy to Python, NaN/inf to None (JSON has no NaN)."""
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


@dataclass(kw_only=True, eq=False, repr=False)
class SimulationResult:
    """A closed-loop run: the tidy frames and summary metrics on top.

    Attributes
    ----------
    scenario : Scenario
        As simulated (noise overrides and seed included).
    formulation : str
    seed : int
    robots : DataFrame
        One row per step × robot: ``step, robot, x, y, ux, uy`` (the control executed to
        reach the step; 0 at step 0), ``p_sensing_{l}`` and ``p_jamming_{k}`` (exact risk).
    targets : DataFrame
        One row per step × target: ``step, target, x, y`` (true), ``x_hat, y_hat, P_xx,
        P_xy, P_yy`` (the estimate after the step's update).
    steps : DataFrame
        One row per step: ``step, trace`` (Σ_j Tr P_j), ``objective, iterations, solve_ms,
        status, violation, solver, error``; step 0 is the initial state, status "initial".
    risk : DataFrame
        Long form, one row per step × robot × zone: ``step, robot, zone, kind,
        probability, eps, margin`` (margin: g or h of eqs. type_I_determin / type_II_determin).
    settings : dict
        Planner settings passed by keyword.
    elapsed_s : float
        Wall time of the loop, seconds.
    """

    scenario: Scenario
    formulation: str
    seed: int
    robots: pd.DataFrame
    targets: pd.DataFrame
    steps: pd.DataFrame
    risk: pd.DataFrame
    settings: dict[str, Any] = field(default_factory=dict)
    elapsed_s: float = math.nan

    def __repr__(self) -> str:
        s = f"{self.scenario.name!r}, {self.formulation!r}, steps={self.n_steps}"
        return f"SimulationResult({s}, seed={self.seed})"

    @property
    def n_steps(self) -> int:
        """Control steps executed (rows of :attr:`steps` minus the initial state)."""
        return len(self.steps) - 1

    def _executed(self) -> pd.DataFrame:
        # Summary metrics judge the closed loop, so they skip the initial state when there
        # is anything else to judge.
        s = self.steps
        return s[s["step"] > 0] if len(s) > 1 else s

    @property
    def mean_trace(self) -> float:
        """Mean of Σ_j Tr P_j over the executed steps (the initial state if there are none)."""
        return float(self._executed()["trace"].mean())

    @property
    def final_trace(self) -> float:
        """Σ_j Tr P_j after the last step."""
        return float(self.steps["trace"].iloc[-1])

    @property
    def median_solve_ms(self) -> float:
        """Median planner wall time per step, ms (NaN for a run of 0 steps)."""
        return float(self._executed()["solve_ms"].median())

    @property
    def max_risk(self) -> pd.DataFrame:
        """Per zone: ``zone, kind, eps, max_probability`` over every recorded step × robot
        (step 0 included), and ``violated_steps``, the step × robot pairs with
        probability > ε + 1e-9."""
        cols = ["zone", "kind", "eps", "max_probability", "violated_steps"]
        r = self.risk
        if r.empty:
            return pd.DataFrame({c: [] for c in cols})
        over = r["probability"] > r["eps"] + RISK_TOL
        g = r.assign(over=over).groupby(["zone", "kind", "eps"], sort=False)
        return g.agg(
            max_probability=("probability", "max"), violated_steps=("over", "sum")
        ).reset_index()[cols]

    @property
    def fallbacks(self) -> dict[str, int]:
        """Count of each status other than "optimal" and "initial" (recoveries, early stops)."""
        s = self.steps["status"]
        counts = s[~s.isin(_NORMAL)].value_counts()
        return {str(k): int(v) for k, v in counts.items()}

    def to_frame(self) -> pd.DataFrame:
        """The per-step frame (:attr:`steps`)."""
        return self.steps

    def summary(self) -> dict[str, Any]:
        """JSON-ready summary: scenario, formulation, steps, seed, traces, median solve time,
        the max risk of each zone with its ε, and the fallbacks used."""
        zones = {row.zone: {"kind": row.kind, "eps": _json(row.eps),
                            "max_probability": _json(row.max_probability),
                            "violated_steps": int(row.violated_steps)}
                 for row in self.max_risk.itertuples()}  # fmt: skip
        return {"scenario": self.scenario.name, "formulation": self.formulation,
                "steps": self.n_steps, "seed": int(self.seed),
                "mean_trace": _json(self.mean_trace), "final_trace": _json(self.final_trace),
                "median_solve_ms": _json(self.median_solve_ms), "max_risk": zones,
                "fallbacks": self.fallbacks}  # fmt: skip

    def summary_text(self) -> str:
        """A short human-readable summary (one line per metric and per zone)."""
        head = f"{self.scenario.name} / {self.formulation}: {self.n_steps} steps"
        lines = [f"{head}, seed {self.seed}",
                 f"  mean trace {self.mean_trace:.4g}, final trace {self.final_trace:.4g}",
                 f"  median solve {self.median_solve_ms:.1f} ms"]  # fmt: skip
        for r in self.max_risk.itertuples():
            verdict = f"EXCEEDED ({r.violated_steps} step×robot)" if r.violated_steps else "OK"
            lines.append(f"  {r.zone:<10} max risk {r.max_probability:.3g} vs eps {r.eps:g}: "
                         f"{verdict}")  # fmt: skip
        used = ", ".join(f"{k} x{v}" for k, v in self.fallbacks.items())
        return "\n".join([*lines, f"  fallbacks: {used or 'none'}"])

    def save(self, out_dir: str | Path) -> Path:
        """Write robots/targets/steps/risk ``.parquet``, ``scenario.toml`` and
        ``summary.json`` into ``out_dir`` (created if needed); returns the directory."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        for name in _FILES:
            getattr(self, name).to_parquet(out / f"{name}.parquet", index=False)
        (out / "scenario.toml").write_text(self.scenario.to_toml(), encoding="utf-8")
        with open(out / "summary.json", "w", encoding="utf-8") as fh:
            json.dump(self.summary(), fh, indent=2)
        return out

    @classmethod
    def load(cls, out_dir: str | Path) -> SimulationResult:
        """Read back a directory written by :meth:`save`."""
        out = Path(out_dir)
        text = (out / "scenario.toml").read_text(encoding="utf-8")
        scenario = parse_scenario(tomllib.loads(text), source=str(out / "scenario.toml"))
        summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
        frames = {name: pd.read_parquet(out / f"{name}.parquet") for name in _FILES}
        meta = {"formulation": summary["formulation"], "seed": summary["seed"]}
        return cls(scenario=scenario, **meta, **frames)

    def plot(self, ax=None, path: str | Path | None = None):
        """Trajectories and zones (:func:`scp_dzone.plotting.plot_trajectories`), saved to
        ``path`` if given (:func:`scp_dzone.plotting.save_figure`); returns the Axes."""
        from . import plotting  # matplotlib only when plotting

        ax = plotting.plot_trajectories(self, ax=ax)
        if path is not None:
            plotting.save_figure(ax.figure, path)
        return ax
