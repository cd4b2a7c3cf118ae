"""The result of a closed-loop run: tidy frames, summary metrics, the run folder.

:class:`SimulationResult` holds the four frames of a run (robots, targets, per-step planner
record, exact risk) with summary properties on top (cvxportfolio's backtest-result
pattern): traces, estimate RMSE and NEES, the worst risk per zone (telling a start inside a
zone from a violation), the true fallbacks apart from benign events. :meth:`~SimulationResult.save`
and :meth:`~SimulationResult.load` write and read a run folder (:mod:`scp_dzone.reporting.runs`).
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from scp_dzone.errors import SettingsError
from scp_dzone.reporting.runs import (
    RUN_FILE,
    RunRecord,
    read_run_record,
    write_run_folder,
    write_run_toml,
)
from scp_dzone.scenario import Scenario, parse_scenario

__all__ = ["BENIGN_STATUSES", "FRAMES", "RISK_TOL", "SimulationResult", "frames_differ"]

#: Tolerance on ε when counting risk violations (the exact probability is accurate to 1e-10).
RISK_TOL = 1e-9
#: Statuses of a normal step (neither a fallback nor an event).
_NORMAL = ("optimal", "initial")
#: Benign statuses: the step was planned and is feasible, or recovered by design
#: (``SimulationResult.events``); every other status is a fallback.
BENIGN_STATUSES = ("elastic", "max_iterations", "radius_min")
#: Columns of the steps frame that are wall-clock time, hence differ between reruns.
WALL_CLOCK_COLUMNS = ["solve_ms"]
#: The frames of a run, each saved as ``<name>.parquet``.
FRAMES = ("robots", "targets", "steps", "risk")


def _json(v: Any) -> Any:
    """JSON-ready scalars: numpy to Python, NaN/inf to None (JSON has no NaN)."""
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def _eps_of_zone(eps: pd.Series, robot: pd.Series) -> float | tuple[float, ...]:
    """A zone's ε: one number, or the per-robot values (robot order) when they differ."""
    per_robot = eps.groupby(robot.to_numpy()).first().sort_index()
    if per_robot.nunique() == 1:
        return float(per_robot.iloc[0])
    return tuple(float(e) for e in per_robot)


@dataclass(kw_only=True, eq=False, repr=False)
class SimulationResult:
    """A closed-loop run: the tidy frames and summary metrics on top.

    Attributes
    ----------
    scenario : Scenario
        As simulated (steps, noise overrides and seed included).
    formulation : str
    seed : int
    robots : DataFrame
        One row per step × robot: ``step, robot, x, y, ux, uy`` (the control executed to
        reach the step; 0 at step 0), ``p_sensing_{l}`` and ``p_jamming_{k}`` (exact risk).
        With ``[simulation] danger`` other than ``"none"`` also, per zone, the boolean
        ``inside_sensing_{l}`` (within the true source's disk) and ``inside_comm_{k}``
        (jammed), and ``sensor_ok`` and ``delivered`` (the robot's measurements reached the
        filter at this step; False at step 0, where nothing is measured; all True in
        ``"observe"`` mode) (:mod:`scp_dzone.loop.danger`).
    targets : DataFrame
        One row per step × target: ``step, target, x, y`` (true), ``x_hat, y_hat, P_xx,
        P_xy, P_yy`` (the estimate after the step's update).
    steps : DataFrame
        One row per step: ``step, trace`` (Σ_j Tr P_j), ``objective, iterations, solve_ms,
        status, violation, solver, error``; step 0 is the initial state, status "initial".
        ``solve_ms`` is wall-clock time, the only column that differs between reruns.
    risk : DataFrame
        Long form, one row per step × robot × zone: ``step, robot, zone, kind,
        distribution`` (the zone's true source law), ``probability`` (exact under it),
        ``eps`` (the ε the formulation enforces for that zone and robot), ``eps_scenario``
        (the zone's own), ``margin`` (the least margin of the formulation's rows there: g or
        h of eqs. type_I_determin / type_II_determin with its risk model), ``p_any`` (the
        robot's union risk over its zones) and ``eps_any`` (ε_i of a joint per-robot
        promise, NaN when there is none).
    settings : dict
        Planner settings passed by keyword.
    record : RunRecord, optional
        Provenance (settings in force, noise, versions): what ``run.toml`` holds. A result
        without one (built by hand) cannot be saved.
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
    record: RunRecord | None = None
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

    def _estimate_errors(self) -> tuple[np.ndarray, np.ndarray]:
        """e = ẑ − z (n, 2) and the covariance entries (P_xx, P_xy, P_yy) of the executed
        steps' target rows."""
        t = self.targets[self.targets["step"] > 0]
        e = np.column_stack([t["x_hat"] - t["x"], t["y_hat"] - t["y"]]).astype(float)
        return e, t[["P_xx", "P_xy", "P_yy"]].to_numpy(dtype=float)

    @property
    def rmse(self) -> float:
        """Estimate RMSE √(mean ‖ẑ − z‖²) over executed steps and targets, m (NaN for 0
        steps)."""
        e, _ = self._estimate_errors()
        return float(np.sqrt(np.mean(np.sum(e**2, axis=1)))) if len(e) else math.nan

    @property
    def nees(self) -> np.ndarray:
        """Normalised estimation error squared eᵀP⁻¹e per executed step × target, in the
        order of :attr:`targets`; χ²₂-distributed (mean 2) for a consistent filter."""
        e, cov = self._estimate_errors()
        P_xx, P_xy, P_yy = cov.T
        det = P_xx * P_yy - P_xy**2
        return (P_yy * e[:, 0] ** 2 - 2 * P_xy * e[:, 0] * e[:, 1] + P_xx * e[:, 1] ** 2) / det

    @property
    def mean_nees(self) -> float:
        """Mean of :attr:`nees` (expected 2; NaN for 0 steps)."""
        n = self.nees
        return float(n.mean()) if len(n) else math.nan

    @property
    def danger_zones(self) -> list[str]:
        """Zones with an ``inside_<zone>`` column (empty when ``danger = "none"``)."""
        return [c[len("inside_") :] for c in self.robots.columns if c.startswith("inside_")]

    def _hit(self) -> pd.Series:
        """Per robots row: some zone's true source hits the robot."""
        cols = [f"inside_{z}" for z in self.danger_zones]
        return self.robots[cols].any(axis=1)

    @property
    def failures(self) -> dict[str, int]:
        """Per zone, the executed robot-steps (steps ≥ 1) at which its true source hit a
        robot: within the disk (sensing) or jammed (comm). Empty when ``danger = "none"``."""
        r = self.robots[self.robots["step"] > 0]
        return {z: int(r[f"inside_{z}"].sum()) for z in self.danger_zones}

    @property
    def first_failure_step(self) -> int | None:
        """First step (0 is the initial state) at which any zone's true source hit any
        robot; None when none did or ``danger = "none"``."""
        if not self.danger_zones:
            return None
        hit = self.robots.loc[self._hit(), "step"]
        return int(hit.min()) if len(hit) else None

    def _rmse_where(self, keep) -> float:
        t = self.targets[self.targets["step"] > 0]
        t = t[keep(t["step"])]
        e2 = (t["x_hat"] - t["x"]) ** 2 + (t["y_hat"] - t["y"]) ** 2
        return float(np.sqrt(e2.mean())) if len(t) else math.nan

    @property
    def rmse_before_failure(self) -> float:
        """Estimate RMSE over the executed steps before :attr:`first_failure_step` (all of
        them when there is none; NaN when there are none before it)."""
        k = self.first_failure_step
        return self.rmse if k is None else self._rmse_where(lambda s: s < k)

    @property
    def rmse_after_failure(self) -> float:
        """Estimate RMSE over the executed steps from :attr:`first_failure_step` on (NaN
        when there is no failure)."""
        k = self.first_failure_step
        return math.nan if k is None else self._rmse_where(lambda s: s >= k)

    def _danger_summary(self) -> dict[str, Any]:
        sim = self.scenario.simulation
        return {
            "mode": sim.danger,
            "source": sim.source,
            "sensor_failure": sim.sensor_failure,
            "source_seed": int(sim.source_seed),
            "failures": self.failures,
            "first_failure_step": self.first_failure_step,
            "rmse_before_failure": _json(self.rmse_before_failure),
            "rmse_after_failure": _json(self.rmse_after_failure),
        }

    def _initial_stretch(self) -> pd.Series:
        """True on the risk rows of a robot that has been over ε since step 0 (a zone it
        started inside and has not yet left)."""
        r = self.risk.sort_values(["zone", "robot", "step"], kind="stable")
        over = (r["probability"] > r["eps"] + RISK_TOL).astype(int)
        stretch = over.groupby([r["zone"], r["robot"]]).cummin().astype(bool)
        return stretch.reindex(self.risk.index)

    @property
    def started_inside(self) -> dict[str, dict[int, int | None]]:
        """Per zone, the robots whose risk exceeded ε already at the initial state, with the
        steps each took to get back within ε (``None``: still over ε at the end)."""
        r = self.risk
        if r.empty:
            return {}
        stretch = self._initial_stretch()
        last = int(r["step"].max())
        out: dict[str, dict[int, int | None]] = {}
        for (zone, robot), rows in r[stretch].groupby(["zone", "robot"], sort=True):
            n = len(rows)  # steps 0 … n−1 over ε, hence back within ε at step n
            out.setdefault(str(zone), {})[int(robot)] = n if n <= last else None
        return out

    @property
    def max_risk(self) -> pd.DataFrame:
        """Per zone: ``zone, kind, eps`` (a number, or per-robot values), ``max_probability``
        over every recorded step × robot (step 0 included), ``violated_steps``, the step ×
        robot pairs with probability > ε + 1e-9 outside a start inside the zone, and
        ``started_inside``, the robots already over ε at step 0 (:attr:`started_inside`)."""
        cols = ["zone", "kind", "eps", "max_probability", "violated_steps", "started_inside"]
        r = self.risk
        if r.empty:
            return pd.DataFrame({c: [] for c in cols})
        over = (r["probability"] > r["eps"] + RISK_TOL) & ~self._initial_stretch()
        g = r.assign(over=over).groupby(["zone", "kind"], sort=False)
        out = g.agg(max_probability=("probability", "max"), violated_steps=("over", "sum"))
        out = out.reset_index()
        eps = {zone: _eps_of_zone(rows["eps"], rows["robot"]) for (zone, _), rows in g}
        out["eps"] = [eps[zone] for zone in out["zone"]]
        inside = self.started_inside
        out["started_inside"] = [len(inside.get(zone, {})) for zone in out["zone"]]
        return out[cols]

    @property
    def union_risk(self) -> dict[str, Any] | None:
        """The union risk ``p_any`` = 1 − Π_l (1 − P_l) of each robot over its zones (exact
        for the independent sources the simulator draws): ``max_probability`` over every
        recorded step × robot and, for a formulation with a joint per-robot promise, its
        ``eps`` per robot and ``violated_steps`` (outside a start over it). None for a run
        folder written before the column existed, or without zones."""
        r = self.risk
        if r.empty or "p_any" not in r:
            return None
        # A robot still leaving a zone it started inside is not a violation (as per zone).
        stretch = r.assign(stretch=self._initial_stretch()).groupby(["step", "robot"])["stretch"]
        per_robot = r.drop_duplicates(["step", "robot"]).set_index(["step", "robot"])
        per_robot = per_robot.assign(stretch=stretch.any()).reset_index()
        out: dict[str, Any] = {"max_probability": _json(per_robot["p_any"].max())}
        if "eps_any" in r and per_robot["eps_any"].notna().all():
            over = (per_robot["p_any"] > per_robot["eps_any"] + RISK_TOL) & ~per_robot["stretch"]
            eps = per_robot.groupby("robot")["eps_any"].first().sort_index()
            out.update(eps=[float(e) for e in eps], violated_steps=int(over.sum()))
        return out

    @property
    def fallbacks(self) -> dict[str, int]:
        """Count of each true fallback: a step whose plan the engine could not produce
        (solver failure or numerical error, hence ``"escape"`` or ``"zero"`` control, or
        ``"fallback-baseline"``), and any status not known to be benign."""
        s = self.steps["status"]
        counts = s[~s.isin(_NORMAL + BENIGN_STATUSES)].value_counts()
        return {str(k): int(v) for k, v in counts.items()}

    @property
    def events(self) -> dict[str, int]:
        """Count of each benign event: ``"elastic"`` (started infeasible, recovered by the
        elastic slacks), ``"max_iterations"`` and ``"radius_min"`` (stopped early, feasible)."""
        s = self.steps["status"]
        counts = s[s.isin(BENIGN_STATUSES)].value_counts()
        return {str(k): int(v) for k, v in counts.items()}

    @property
    def failed_solves(self) -> int:
        """Convex solve attempts that gave no usable answer, over the run (``steps`` column
        ``failed_solves``; 0 for runs saved before it existed). Where the step's status is
        normal or benign, a retry or another solver recovered them."""
        if "failed_solves" not in self.steps:
            return 0
        return int(self.steps["failed_solves"].sum())

    def to_frame(self) -> pd.DataFrame:
        """The per-step frame (:attr:`steps`)."""
        return self.steps

    def summary(self) -> dict[str, Any]:
        """JSON-ready summary: scenario, formulation, steps, seed, traces, estimate RMSE and
        mean NEES, median solve time, per zone its ε, max risk, violations and the robots
        that started inside it, the true fallbacks and the benign events; with realised or
        observed danger also ``danger``: the mode, :attr:`failures`,
        :attr:`first_failure_step` and the RMSE before and after it."""
        inside = self.started_inside
        zones = {}
        for row in self.max_risk.itertuples():
            eps = list(row.eps) if isinstance(row.eps, tuple) else _json(row.eps)
            started = [
                {"robot": robot, "steps_to_leave": n}
                for robot, n in inside.get(row.zone, {}).items()
            ]
            zones[row.zone] = {
                "kind": row.kind,
                "eps": eps,
                "max_probability": _json(row.max_probability),
                "violated_steps": int(row.violated_steps),
                "started_inside": started,
            }
        out = {
            "scenario": self.scenario.name,
            "formulation": self.formulation,
            "steps": self.n_steps,
            "seed": int(self.seed),
            "mean_trace": _json(self.mean_trace),
            "final_trace": _json(self.final_trace),
            "rmse": _json(self.rmse),
            "mean_nees": _json(self.mean_nees),
            "median_solve_ms": _json(self.median_solve_ms),
            "max_risk": zones,
            "fallbacks": self.fallbacks,
            "events": self.events,
            "failed_solves": self.failed_solves,
        }
        union = self.union_risk
        if union is not None:
            out["union_risk"] = union
        if self.danger_zones:
            out["danger"] = self._danger_summary()
        if self.record is not None:
            out["settings_hash"] = self.record.settings_hash
        return out

    def summary_text(self) -> str:
        """A short human-readable summary (one line per metric and per zone)."""
        head = f"{self.scenario.name} / {self.formulation}: {self.n_steps} steps"
        lines = [
            f"{head}, seed {self.seed}",
            f"  mean trace {self.mean_trace:.4g}, final trace {self.final_trace:.4g}",
            f"  estimate RMSE {self.rmse:.3g} m, mean NEES {self.mean_nees:.3g} "
            "(consistent filter: 2)",
            f"  median solve {self.median_solve_ms:.1f} ms",
        ]
        inside = self.started_inside
        for r in self.max_risk.itertuples():
            eps = "/".join(f"{e:g}" for e in r.eps) if isinstance(r.eps, tuple) else f"{r.eps:g}"
            verdicts = []
            if r.zone in inside:
                left = ", ".join(
                    f"robot {i} " + (f"out after {n} steps" if n else "still inside")
                    for i, n in inside[r.zone].items()
                )
                verdicts.append(f"started inside ({left})")
            if r.violated_steps:
                verdicts.append(f"EXCEEDED ({r.violated_steps} step×robot)")
            verdict = "; ".join(verdicts) or "OK"
            lines.append(f"  {r.zone:<10} max risk {r.max_probability:.3g} vs eps {eps}: {verdict}")
        union = self.union_risk
        if union is not None:
            promise = union.get("eps")
            verdict = (
                ""
                if promise is None
                else (
                    f" vs joint eps {'/'.join(f'{e:g}' for e in promise)}: "
                    + (
                        f"EXCEEDED ({union['violated_steps']} step×robot)"
                        if union["violated_steps"]
                        else "OK"
                    )
                )
            )
            lines.append(
                f"  {'any zone':<10} max risk {union['max_probability']:.3g} (union){verdict}"
            )
        if self.danger_zones:
            sim, k = self.scenario.simulation, self.first_failure_step
            hits = ", ".join(f"{z} x{n}" for z, n in self.failures.items())
            first = (
                "none"
                if k is None
                else (
                    f"step {k}; RMSE {self.rmse_before_failure:.3g} m before, "
                    f"{self.rmse_after_failure:.3g} m after"
                )
            )
            lines.append(
                f"  danger {sim.danger} (source seed {sim.source_seed}): "
                f"hits {hits}; first failure {first}"
            )
        used = ", ".join(f"{k} x{v}" for k, v in self.fallbacks.items())
        benign = ", ".join(f"{k} x{v}" for k, v in self.events.items())
        lines += [f"  fallbacks: {used or 'none'}", f"  benign events: {benign or 'none'}"]
        if self.failed_solves:
            n = self.failed_solves
            lines.append(f"  failed convex solve attempts: {n} (recovered unless a fallback)")
        return "\n".join(lines)

    def save(self, out_dir: str | Path, *, overwrite: bool = False, figure: bool = False) -> Path:
        """Write the run folder: robots/targets/steps/risk ``.parquet``, ``scenario.toml``,
        ``summary.json``, ``trajectories.png``, ``trace.png`` and ``risk.png`` when ``figure``,
        and ``run.toml`` last.

        The files are written into a temporary sibling and moved into place
        (:func:`scp_dzone.reporting.runs.write_run_folder`), so an interrupted save never leaves a
        folder that looks complete.

        Parameters
        ----------
        out_dir : path
            The run folder (created, parents included).
        overwrite : bool
            Allow replacing the run files of a non-empty folder (other files stay).
        figure : bool
            Also draw the trajectories (:meth:`plot`), the trace and the risk per robot
            (:func:`scp_dzone.reporting.plotting.plot_trace`,
            :func:`~scp_dzone.reporting.plotting.plot_risk`).

        Returns
        -------
        Path
            The folder.

        Raises
        ------
        SettingsError
            When ``out_dir`` is an existing file or lies under one, is non-empty without
            ``overwrite``, or the result has no :attr:`record`.
        """
        if self.record is None:
            rule = "a result without a run record (built by hand) cannot be saved to rerun"
            raise SettingsError("record", None, rule)
        record = self.record

        def write(folder: Path) -> None:
            for name in FRAMES:
                getattr(self, name).to_parquet(folder / f"{name}.parquet", index=False)
            (folder / "scenario.toml").write_text(self.scenario.to_toml(), encoding="utf-8")
            with open(folder / "summary.json", "w", encoding="utf-8") as fh:
                json.dump(self.summary(), fh, indent=2)
            if figure:
                import matplotlib.pyplot as plt

                from scp_dzone.reporting import plotting

                drawn = [self.plot(path=folder / "trajectories.png")]
                for name, draw in (("trace", plotting.plot_trace), ("risk", plotting.plot_risk)):
                    drawn.append(draw(self))
                    plotting.save_figure(drawn[-1], folder / f"{name}.png")
                for ax in drawn:
                    plt.close(ax.figure)
            write_run_toml(record, folder / RUN_FILE)

        return write_run_folder(out_dir, write, force=overwrite)

    @classmethod
    def load(cls, out_dir: str | Path) -> SimulationResult:
        """Read back a folder written by :meth:`save` (``run.toml`` and ``scenario.toml``
        included).

        Raises
        ------
        SettingsError
            When the folder is not a complete run folder.
        """
        out = Path(out_dir)
        record = read_run_record(out, name="out_dir")
        text = (out / "scenario.toml").read_text(encoding="utf-8")
        scenario = parse_scenario(tomllib.loads(text), source=str(out / "scenario.toml"))
        frames = {name: pd.read_parquet(out / f"{name}.parquet") for name in FRAMES}
        if "distribution" not in frames["risk"]:  # saved before other laws existed: Gaussian
            r = frames["risk"]
            r.insert(r.columns.get_loc("kind") + 1, "distribution", ["gaussian"] * len(r))
        return cls(
            scenario=scenario,
            formulation=record.formulation,
            seed=record.seed,
            record=record,
            **frames,
        )

    def plot(self, ax=None, path: str | Path | None = None):
        """Trajectories and zones (:func:`scp_dzone.reporting.plotting.plot_trajectories`), saved to
        ``path`` if given (:func:`scp_dzone.reporting.plotting.save_figure`); returns the Axes."""
        from scp_dzone.reporting import plotting  # matplotlib only when plotting

        ax = plotting.plot_trajectories(self, ax=ax)
        if path is not None:
            plotting.save_figure(ax.figure, path)
        return ax


def frames_differ(a: SimulationResult, b: SimulationResult) -> list[str]:
    """Names of the frames (robots, targets, steps, risk) in which two runs differ, exactly
    (bit for bit), ignoring only the wall-clock column ``steps.solve_ms``."""
    out = []
    for name in FRAMES:
        fa, fb = getattr(a, name), getattr(b, name)
        if name == "steps":
            fa, fb = fa.drop(columns=WALL_CLOCK_COLUMNS), fb.drop(columns=WALL_CLOCK_COLUMNS)
        if not fa.equals(fb) or list(fa.columns) != list(fb.columns):
            out.append(name)
    return out
