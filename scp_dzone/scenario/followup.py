"""Import the follow-up's YAML configs (Zhourobotics/resilient-target-tracking) as scenarios.

The format of their ``src/tracker/config/exp*.yaml``, read as their code reads it
(``model/config_loader.py``, ``problem.py``, ``forcepro_centralized.py``,
``danger_zones.py``, ``dynamics.py``, ``tracker_manger.py``):

* ``Problem``: M = len(robotID) robots from ``robotStartPos`` and N = len(targetID) targets
  from ``targetStartPos`` / ``targetStartVel`` (their second-order target dynamics driven
  with zero acceleration: constant velocity); first-order robots x_{t+1} = x_t + dt·u
  (Φ = I, Λ = dt·I); ``u_bounds`` = [−u_max, u_max] per axis; ``x_bounds`` → ``[robots]
  workspace``; ``min_dist`` → ``min_separation``; ``max_dist`` → ``comm_range``;
  ``weights`` = [control, trace, slack 1, slack 2] with the control cost squared
  (w0·Σ‖u‖²); ``range_sensor`` / ``bearing_sensor`` = [peak, decay]; ``N`` FORCES stages.
* ``Zones``: the first ``nTypeI`` / ``nTypeII`` entries of the zone lists (their loader
  indexes ``typeI_mu[i]`` for i < nTypeI); diagonal covariances [σx², σy²]
  (``np.diag(cov)``); ``typeI_delta`` the sensing radius, ``typeII_delta`` δ₂; ``eps1`` the
  sensing risk; ``eps2`` a confidence (their comm row uses erfinv(2·eps2 − 1), i.e.
  P(jammed) ≤ 1 − eps2).
* Failures (``tracker_manger.py``): their robots are attacked in simulation (a Bernoulli
  draw every step, recovery once out of the zone) and their planner replans around it: an
  attacked robot's measurements leave the filter, a jammed robot solves its own single-robot
  problem. That is the toolkit's failure-aware planning on realised danger: ``[planner]
  failure_aware = true`` with ``[simulation] danger = "realised"``, ``source = "per-step"``
  (a fresh draw every step, memoryless as their attack) and ``sensor_failure =
  "while-inside"`` (their recovery); the differences are notes.

Every mapping decision that is not one-to-one is returned as an
:class:`~scp_dzone.scenario.authors.ImportNote` (``scp-dzone import-config`` prints them one
per line), and a key their loader does not know is refused with a hint.
"""

from __future__ import annotations

from collections.abc import Mapping
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from scp_dzone.errors import ScenarioError
from scp_dzone.scenario import parse_scenario
from scp_dzone.scenario.authors import AuthorsImport, ConfigReader
from scp_dzone.scenario.model import Scenario
from scp_dzone.scenario.validation import Table, read_config_file

__all__ = [
    "INITIAL_COV",
    "PROCESS_NOISE",
    "FollowupImport",
    "convert_followup_config",
    "import_followup_config",
]

#: Their Q (problem.py: ``Q = 0.05 * np.eye(dim)``) and initial covariance (0.2 I).
PROCESS_NOISE = 0.05
INITIAL_COV = 0.2
#: Keys read for bookkeeping or ROS only (never part of the planning problem).
_TOP_DROPPED = ("help", "testID", "exp", "solver", "frame_id")
_PROBLEM_DROPPED = ("robotID_drone", "targetID_car", "solver_name", "resources")


class FollowupImport(AuthorsImport):
    """The imported scenario and the notes (the same pair as the MATLAB importer's)."""

    def to_toml(self, source: str = "exp.yaml") -> str:
        """The scenario's TOML, headed by the notes as comments."""
        head = [f"# Imported from {source} (resilient-target-tracking YAML) by scp-dzone."]
        head += [f"# note: {n}" for n in self.notes]
        return "\n".join(head) + "\n" + self.scenario.to_toml()


class _Reader(ConfigReader):
    """Reads their YAML tables through :class:`~scp_dzone.scenario.validation.Table` readers."""

    def array(self, t: Table, key: str, *, required: bool = True) -> np.ndarray | None:
        v = t.raw(key, required=required)
        if v is None:
            return None
        return self.finite_array(v, partial(t.fail, key), "must be a number or a list of numbers")

    def rows(self, t: Table, key: str, n: int, width: int = 2) -> np.ndarray:
        """The first n rows [x, y] of a list (their code indexes the first n)."""
        a = self.array(t, key)
        if n == 0:
            if a.size:
                self.note(t.field(key), f"{len(a)} rows for 0 zones; unused, as in their code")
            return np.zeros((0, width))
        if a.ndim != 2 or a.shape[1] != width or a.shape[0] < n:
            t.fail(key, a.tolist(), f"must be a list of at least {n} rows of {width} numbers")
        if a.shape[0] > n:
            self.note(
                t.field(key),
                f"{a.shape[0]} rows for {n}; the last {a.shape[0] - n} unused, as in their code",
            )
        return a[:n]

    def values(self, t: Table, key: str, n: int) -> np.ndarray:
        a = np.atleast_1d(self.array(t, key))
        if n and (a.ndim != 1 or a.size < n or np.any(a[:n] <= 0)):
            t.fail(key, a.tolist(), f"needs {n} positive numbers, one per zone")
        if a.size > n:
            self.note(t.field(key), f"{a.size} values for {n} zones; the last {a.size - n} unused")
        return a[:n]


def _count(t: Table, key: str) -> int:
    """len of an id list (their loader's nRobot / nTarget)."""
    ids = t.raw(key)
    if not isinstance(ids, list) or not ids:
        t.fail(key, ids, "must be a non-empty list of ids")
    return len(ids)


def _open01(t: Table, key: str) -> float:
    return t.number(key, rule="open01")


def convert_followup_config(cfg: Mapping[str, Any], *, source: str = "exp.yaml") -> FollowupImport:
    """Convert one of their YAML configs (the parsed mapping); see the module docstring.

    Raises
    ------
    ScenarioError
        On a key their loader does not know (with a hint), a missing key it reads, or an
        entry the toolkit cannot represent; the message names the key.
    """
    r = _Reader(source)
    top = Table(dict(cfg), "", source)
    steps = top.integer("steps", minimum=1)
    exp = top.raw("exp")
    for key in _TOP_DROPPED:
        if key != "exp":
            top.raw(key, required=key in ("testID", "frame_id"))  # help, solver: optional
    p = top.table("Problem")
    zt = top.table("Zones")
    top.done()

    M, N = (_count(p, key) for key in ("robotID", "targetID"))
    x0 = r.rows(p, "robotStartPos", M)
    v0 = r.array(p, "robotStartVel")
    z0 = r.rows(p, "targetStartPos", N)
    zv = r.rows(p, "targetStartVel", N)
    target_dyn = p.string("target_dyn_type")
    robot_dyn = p.string("robot_dyn_type")
    if robot_dyn != "first_order_dynamics":
        p.fail("robot_dyn_type", robot_dyn, "only 'first_order_dynamics' (x + dt·u) is supported")
    if target_dyn not in ("second_order_dynamics", "first_order_dynamics"):
        p.fail(
            "target_dyn_type",
            target_dyn,
            "must be 'second_order_dynamics' or 'first_order_dynamics'",
        )
    movement = p.string("target_movement", required=False)
    if movement not in (None, "linear"):
        p.fail("target_movement", movement, "only 'linear' motion is supported")
    tam = r.array(p, "task_assignment_matrix")
    stages = p.integer("N", minimum=2)
    dt = p.number("dt", rule="positive")
    dim = p.integer("dim", minimum=2)
    if dim != 2:
        p.fail("dim", dim, "must be 2 (planar robots)")
    ub = r.array(p, "u_bounds")
    if ub.shape != (2,) or not (ub[1] > 0 and ub[0] == -ub[1]):
        p.fail("u_bounds", ub.tolist(), "must be [-u_max, u_max] with u_max > 0")
    xb = r.array(p, "x_bounds")
    if xb.shape != (2, 2) or not np.all(xb[:, 0] < xb[:, 1]):
        p.fail("x_bounds", xb.tolist(), "must be [[xmin, xmax], [ymin, ymax]] with min < max")
    w = r.array(p, "weights")
    if w.shape != (4,) or np.any(w < 0):
        p.fail("weights", w.tolist(), "must be [control, trace, slack 1, slack 2], all >= 0")
    rs, bs = r.array(p, "range_sensor"), r.array(p, "bearing_sensor")
    for key, s in (("range_sensor", rs), ("bearing_sensor", bs)):
        if s.shape != (2,) or s[0] <= 0 or s[1] < 0:
            p.fail(key, s.tolist(), "must be [peak > 0, decay >= 0]")
    min_dist = p.number("min_dist", rule="positive")
    max_dist = p.number("max_dist", rule="positive")
    central = p.raw("use_cent_solver")
    for key in _PROBLEM_DROPPED:
        p.raw(key, required=key != "resources")
    p.done()

    L, K = zt.integer("nTypeI", minimum=0), zt.integer("nTypeII", minimum=0)
    mu1, mu2 = r.rows(zt, "typeI_mu", L), r.rows(zt, "typeII_mu", K)
    cov1, cov2 = r.rows(zt, "typeI_cov", L), r.rows(zt, "typeII_cov", K)
    radius, delta = r.values(zt, "typeI_delta", L), r.values(zt, "typeII_delta", K)
    for key, c in (("typeI_cov", cov1), ("typeII_cov", cov2)):
        if np.any(c <= 0):
            zt.fail(key, c.tolist(), "every variance must be > 0")
    eps1, eps2 = _open01(zt, "eps1"), _open01(zt, "eps2")
    zt.number("eps2_single", rule="open01")
    zt.raw("is_random", required=False)
    attack = {k: zt.number(k, rule="positive") for k in ("attack_recover_eps", "attack_dt")}
    zt.integer("attack_mcnt", minimum=0)
    zt.integer("attack_seed", minimum=0)
    zt.done()

    horizon = stages - 1
    planner: dict[str, Any] = {"effort": "squared"}
    if horizon > 1:
        planner = {
            "formulation": "multi-step",
            "horizon": horizon,
            "stage_cost": "terminal",
            **planner,
        }
    if central is False:  # their per-robot solvers: each robot plans its own step
        base = planner.pop("formulation", "paper-baseline")
        planner = {"formulation": "decentralised", "base": base, **planner}
    d = {
        "name": Path(source).stem,
        "dt": dt,
        "steps": steps,
        "robots": {
            "start": x0.tolist(),
            "u_max": float(ub[1]),
            "comm_range": max_dist,
            "min_separation": min_dist,
            "workspace": xb.tolist(),
        },
        "estimator": {"process_noise": PROCESS_NOISE, "initial_cov": INITIAL_COV},
        "sensor": {
            "range_peak": float(rs[0]),
            "range_decay": float(rs[1]),
            "bearing_peak": float(bs[0]),
            "bearing_decay": float(bs[1]),
        },
        "weights": {"trace": float(w[1]), "effort": float(w[0])},
        "targets": [
            {"motion": "constant-velocity", "start": z0[j].tolist(), "velocity": zv[j].tolist()}
            for j in range(N)
        ],
        "sensing_zones": [
            {
                "mean": mu1[k].tolist(),
                "cov": np.diag(cov1[k]).tolist(),
                "radius": float(radius[k]),
                "eps": eps1,
            }
            for k in range(L)
        ],
        "comm_zones": [
            {
                "mean": mu2[k].tolist(),
                "cov": np.diag(cov2[k]).tolist(),
                "delta": float(delta[k]),
                "eps": 1.0 - eps2,
            }
            for k in range(K)
        ],
        "simulation": {
            "danger": "realised",
            "source": "per-step",
            "sensor_failure": "while-inside",
        },
        # Their replanning around attacks (module docstring) is failure-aware planning, for
        # their central solver; their per-robot solvers plan every robot alone anyway.
        "planner": planner if central is False else {**planner, "failure_aware": True},
    }
    scenario = parse_scenario(d, source=source)
    _notes(
        r,
        scenario,
        exp=exp,
        stages=stages,
        tam=tam,
        w=w,
        eps2=eps2,
        K=K,
        v0=v0,
        central=central,
        target_dyn=target_dyn,
        attack=attack,
        max_dist=max_dist,
        xb=xb,
    )
    return FollowupImport(scenario=scenario, notes=tuple(r.notes))


def _notes(
    r: _Reader,
    sc: Scenario,
    *,
    exp: Any,
    stages: int,
    tam: np.ndarray,
    w: np.ndarray,
    eps2: float,
    K: int,
    v0: np.ndarray,
    central: Any,
    target_dyn: str,
    attack: dict[str, float],
    max_dist: float,
    xb: np.ndarray,
) -> None:
    """The mapping decisions that are not one-to-one, one line each."""
    if exp != "simulation":
        r.note("exp", f"{exp!r}: imported as a simulation (their ROS modes are not modelled)")
    if stages == 2:
        r.note(
            "Problem.N",
            "2 FORCES stages: stage 1 is the current position (xinitidx), the trace is at "
            "stage N only (objectiveN), so one control step: paper-baseline's one-step problem",
        )
    else:
        r.note(
            "Problem.N",
            f"{stages} FORCES stages (stage 1 fixed at xinit, trace at stage N only): [planner] "
            f"multi-step, horizon = {stages - 1}, stage_cost = 'terminal'",
        )
    r.note(
        "Problem.weights",
        f"[control, trace, slack 1, slack 2] = {w.tolist()}: weights.effort = {w[0]:g} on Σ‖u‖² "
        f"(their obj squares u: effort = 'squared'), weights.trace = {w[1]:g}",
    )
    r.note(
        "Problem.weights",
        f"their chance rows are soft (row + s ≥ −1e-4, s ∈ [−1e-4, 5·xmax], penalised by "
        f"{w[2]:g}·s² sensing, {w[3]:g}·s² comm); the toolkit keeps them hard (elastic slacks "
        "only where the current position violates a row)",
    )
    if np.any(tam != 1):
        r.note(
            "Problem.task_assignment_matrix",
            f"{tam.astype(int).tolist()} is not all ones: their robot i has no measurement of "
            "target j where it is 0; ignored, every robot measures every target here",
        )
    if K:
        r.note(
            "Zones.eps2",
            f"{eps2:g} is a confidence (their comm row uses erfinv(2·eps2 − 1)): comm eps = 1 − "
            f"eps2 = {1 - eps2:g}",
        )
    diag = float(np.hypot(*(xb[:, 1] - xb[:, 0])))
    if max_dist >= diag:
        r.note(
            "Problem.max_dist",
            f"{max_dist:g} → comm_range (c_max); their upper bound ‖x_i − x_j‖ ≤ max_dist is "
            f"void inside the workspace (diagonal {diag:.3g}) and dropped; the cap never binds, "
            "so c* = max_j ‖x_i − x_j‖ as in their comm row",
        )
    else:
        r.note(
            "Problem.max_dist",
            f"{max_dist:g} → comm_range (c_max); their upper bound ‖x_i − x_j‖ ≤ max_dist is "
            "dropped (the toolkit caps c* at c_max instead)",
        )
    r.note(
        "Problem.min_dist",
        f"{sc.robots.min_separation:g} → [robots] min_separation, hard in both (their row "
        "≈ ‖x_i − x_j‖² + 2e-4 ≥ min_dist², void for a pair with a jammed robot)",
    )
    r.note(
        "Problem.x_bounds",
        "→ [robots] workspace on the next positions (their position bounds at every stage)",
    )
    if target_dyn == "second_order_dynamics":
        r.note(
            "Problem.target_dyn_type",
            "second-order targets with zero acceleration (sim_next_target: u_tar = 0): "
            "constant-velocity motion",
        )
    if np.any(np.asarray(v0) != 0):
        r.note("Problem.robotStartVel", "dropped: their first-order robot dynamics ignores it")
    if central is False:
        r.note(
            "Problem.use_cent_solver",
            'False → formulation = "decentralised" (one Jacobi sweep, each robot solving '
            "the base alone); theirs plans each robot with its own filter and no teammate, "
            "here a robot folds in the teammates within comm range and the team keeps one "
            "filter",
        )
    r.note(
        "Zones",
        "their planner constrains a zone only once a robot was attacked in it (known flags "
        "start at 0); here every zone is known from the start",
    )
    r.note(
        "Zones.attack_*",
        "their attack, a Bernoulli draw each step with P = pdf(x; μ, "
        f"Σ)·dt/attack_dt (attack_dt = {attack['attack_dt']:g}) and recovery when the pdf < "
        f"attack_recover_eps = {attack['attack_recover_eps']:g}, has no radius and no source: "
        "imported as [simulation] danger = 'realised' with source = 'per-step' (a fresh draw "
        "of the true source every step, memoryless as theirs) and sensor_failure = "
        "'while-inside' (a sensor works again outside the true disk)",
    )
    if central is False:
        r.note(
            "failures",
            "their per-robot solvers (use_cent_solver = False) plan around attacks robot by "
            "robot: [planner] failure_aware is set for their central solver only",
        )
    else:
        r.note(
            "failures",
            "their replanning around attacks → [planner] failure_aware = true: a robot that "
            "lost its sensor adds no information to the planned trace (their EKF drops an "
            "attacked robot; their planned trace drops it only when it is attacked in both kinds "
            "of zone) and a jammed robot plans alone from its teammates' last broadcasts (their "
            "single-robot solver); their jammed robot keeps its own estimate, merged back by "
            "covariance intersection on recovery, where the toolkit keeps one team filter that "
            "the jammed robot's measurements do not reach",
        )
    r.note(
        "Zones.eps2_single",
        "dropped: the comm bound of their single-robot solver; a jammed robot planning alone "
        "keeps its own ε here",
    )
    r.note(
        "estimator",
        f"their Q = {PROCESS_NOISE:g}·I and initial covariance {INITIAL_COV:g}·I (problem.py); "
        "sensor min_range is the toolkit's standoff (their code adds 1e-4 to R⁻¹ instead)",
    )
    dropped = [k for k in (*_TOP_DROPPED, *_PROBLEM_DROPPED) if k != "exp"]
    r.note(
        "bookkeeping keys",
        "dropped (ids, ROS frame, solver names; help and solver are never read by their code): "
        + ", ".join(dropped),
    )


def import_followup_config(path: str | Path) -> FollowupImport:
    """Read and convert one of their ``exp*.yaml`` (see :func:`convert_followup_config`).

    Raises
    ------
    ScenarioError
        If the file cannot be read, is not YAML, or breaks their format.
    """
    import yaml

    source = str(path)
    text = read_config_file(path, "a YAML config")
    try:
        cfg = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ScenarioError("file", source, f"not valid YAML ({first})") from None
    if not isinstance(cfg, dict):
        raise ScenarioError("file", source, "must hold a YAML mapping")
    return convert_followup_config(cfg, source=source)
