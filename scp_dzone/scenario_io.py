"""Scenario serialisation: TOML writing and conversion of the authors' MATLAB ``config.json``.

Python reads TOML in the standard library but does not write it. The schema needs only
numbers, strings, (nested) lists, tables and arrays of tables, so a small writer here is
simpler than a further dependency; :func:`dumps_toml` output round-trips through
:func:`scp_dzone.scenario.parse_scenario` (a test checks it).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import ScenarioError

if TYPE_CHECKING:
    from .scenario import Scenario

__all__ = ["dumps_toml", "import_authors_config", "scenario_to_dict"]


def _clean(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, np.ndarray):
        return _clean(v.tolist())
    if isinstance(v, list | tuple):
        return [_clean(x) for x in v]
    if isinstance(v, np.floating | np.integer):
        return v.item()
    return v


def scenario_to_dict(s: Scenario) -> dict[str, Any]:
    """The scenario in the TOML schema of :func:`scp_dzone.scenario.parse_scenario`."""
    robots: dict[str, Any] = {"start": s.robots.start, "u_max": s.robots.u_max}
    if s.robots.comm_range is not None:
        robots["comm_range"] = s.robots.comm_range
    targets = []
    for tg in s.targets:
        t: dict[str, Any] = {"motion": tg.motion}
        if tg.motion == "constant-velocity":
            t.update(start=tg.start, velocity=tg.velocity)
        else:
            t.update(center=tg.center, radius=tg.radius, speed=tg.speed, phase=tg.phase)
        if tg.initial_mean is not None:
            t["initial_mean"] = tg.initial_mean
        targets.append(t)
    d: dict[str, Any] = {
        "name": s.name,
        "dt": s.dt,
        "steps": s.steps,
        "robots": robots,
        "estimator": {
            "process_noise": s.estimator.process_noise,
            "initial_cov": s.estimator.initial_cov,
        },
        "sensor": {
            "range_peak": s.sensor.range_peak,
            "range_decay": s.sensor.range_decay,
            "bearing_peak": s.sensor.bearing_peak,
            "bearing_decay": s.sensor.bearing_decay,
        },
        "weights": {"trace": s.weights.trace, "effort": s.weights.effort},
        "dynamics": {"Phi": s.dynamics.Phi, "Lambda": s.dynamics.Lambda},
        "simulation": {
            "seed": s.simulation.seed,
            "localization_noise": s.simulation.localization_noise,
            "actuation_noise": s.simulation.actuation_noise,
        },
        "targets": targets,
        "sensing_zones": [
            {"mean": z.mean, "cov": z.cov, "radius": z.radius, "eps": z.eps}
            for z in s.sensing_zones
        ],
        "comm_zones": [
            {"mean": z.mean, "cov": z.cov, "delta": z.delta, "eps": z.eps} for z in s.comm_zones
        ],
    }
    planner = dict(s.planner.settings)
    if s.planner.formulation is not None:
        planner = {"formulation": s.planner.formulation, **planner}
    if planner:
        d["planner"] = planner
    return _clean(d)


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f"cannot write non-finite number {v} to TOML")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a valid TOML basic string
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def dumps_toml(d: dict[str, Any]) -> str:
    """Write a dictionary of scalars, lists, tables and arrays of tables as TOML."""
    lines: list[str] = []
    scalars = {k: v for k, v in d.items() if not isinstance(v, dict) and not _is_aot(v)}
    for k, v in scalars.items():
        lines.append(f"{k} = {_value(v)}")
    for k, v in d.items():
        if isinstance(v, dict):
            lines += ["", f"[{k}]"] + [f"{kk} = {_value(vv)}" for kk, vv in v.items()]
    for k, v in d.items():
        if _is_aot(v):
            for item in v:
                lines += ["", f"[[{k}]]"] + [f"{kk} = {_value(vv)}" for kk, vv in item.items()]
    return "\n".join(lines) + "\n"


def _is_aot(v: Any) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


# ------------------------------------------------------------ authors' config.json

# Fixed in the authors' MATLAB code rather than in config.json (model setup and CTarget).
_AUTHORS_FIXED = {
    "dt": 0.75,
    "u_max": 0.3,
    "process_noise": 0.05,
    "steps": 60,
    "circle_center": [0.2, 1.1],
    "circle_radius": 0.3,
}


def _columns(cfg: dict, key: str, n: int, source: str) -> list[list[float]]:
    """Entities are the COLUMNS of the authors' 3 x n arrays (rows x, y, z)."""
    if key not in cfg:
        raise ScenarioError(key, None, "required in the authors' config", source)
    a = np.array(cfg[key], dtype=float)
    if a.ndim == 1:
        a = a.reshape(-1, 1)
    if a.shape != (3, n) and not (n == 0):
        raise ScenarioError(key, cfg[key], f"must be a 3 x {n} array (rows x, y, z)", source)
    return [a[:2, j].tolist() for j in range(n)]


def _per_entity(cfg: dict, key: str, n: int, source: str) -> list[float]:
    v = cfg.get(key)
    if v is None:
        raise ScenarioError(key, None, "required in the authors' config", source)
    vals = [float(v)] * n if not isinstance(v, list) else [float(x) for x in v]
    if len(vals) < n:
        raise ScenarioError(key, v, f"needs at least {n} entries", source)
    return vals[:n]


def _diag_blocks(cfg: dict, key: str, n: int, source: str) -> list[list[list[float]]]:
    v = np.array(cfg.get(key, []), dtype=float).ravel()
    if v.size != 3 * n:
        raise ScenarioError(key, cfg.get(key), f"must hold 3 variances per zone ({3 * n})", source)
    return [[[v[3 * i], 0.0], [0.0, v[3 * i + 1]]] for i in range(n)]


def import_authors_config(path: str | Path) -> dict[str, Any]:
    """Convert the authors' MATLAB ``config.json`` to this toolkit's scenario dictionary.

    Positions there are 3-D and stored as columns of 3 x n arrays; covariances are flattened
    diagonals, three per zone. The z coordinate is dropped (the problem is planar). As in
    the authors' main loop, target 3 moves on a circle (center (0.2, 1.1), radius 0.3,
    angular rate v/r per step with v the first target's x-velocity) and the others at
    constant velocity. ``typeII_d`` has no counterpart: the jamming radius is delta * c*.

    Returns
    -------
    dict
        Ready for :func:`~scp_dzone.scenario.parse_scenario` or :func:`dumps_toml`.
    """
    source = str(path)
    try:
        cfg = json.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise ScenarioError("path", source, f"cannot be read ({exc.strerror})") from None
    except json.JSONDecodeError as exc:
        raise ScenarioError("json", None, f"not valid JSON ({exc})", source) from None
    M, N = int(cfg.get("nRobot", 0)), int(cfg.get("nTarget", 0))
    L, K = int(cfg.get("nTypeI", 0)), int(cfg.get("nTypeII", 0))
    if M < 1 or N < 1:
        raise ScenarioError("nRobot/nTarget", [M, N], "must both be >= 1", source)
    fx = _AUTHORS_FIXED
    starts = _columns(cfg, "quadStartPos", M, source)
    t_starts = _columns(cfg, "targetStartPos", N, source)
    t_vels = _columns(cfg, "targetStartVel", N, source)
    weights = cfg.get("weights", [2.0, 0.01])
    d: dict[str, Any] = {
        "name": f"authors-exp{cfg.get('expID', 0)}",
        "dt": fx["dt"],
        "steps": fx["steps"],
        "robots": {"start": starts, "u_max": fx["u_max"]},
        "estimator": {"process_noise": fx["process_noise"], "initial_cov": 1.0},
        "weights": {"trace": float(weights[0]), "effort": float(weights[1])},
        "targets": [],
        "sensing_zones": [],
        "comm_zones": [],
    }
    if "max_dist" in cfg:
        d["robots"]["comm_range"] = float(cfg["max_dist"])
    v_circle = float(np.array(cfg["targetStartVel"], dtype=float).reshape(3, -1)[0, 0])
    for j in range(N):
        if j == 2:  # the authors' main.m: `if jTarget == 3, circleMotion()`
            speed = v_circle / fx["dt"]  # their angle advances v/r per step
            d["targets"].append(
                {
                    "motion": "circle",
                    "center": fx["circle_center"],
                    "radius": fx["circle_radius"],
                    "speed": speed,
                    "phase": math.remainder(math.pi * j, 2 * math.pi),
                }
            )
        else:
            d["targets"].append(
                {"motion": "constant-velocity", "start": t_starts[j], "velocity": t_vels[j]}
            )
    if L:
        means = _columns(cfg, "typeI_mu", L, source)
        covs = _diag_blocks(cfg, "typeI_cov", L, source)
        radii = _per_entity(cfg, "typeI_d", L, source)
        eps = _per_entity(cfg, "eps1", L, source)
        d["sensing_zones"] = [
            {"mean": means[i], "cov": covs[i], "radius": radii[i], "eps": eps[i]} for i in range(L)
        ]
    if K:
        means = _columns(cfg, "typeII_mu", K, source)
        covs = _diag_blocks(cfg, "typeII_cov", K, source)
        delta = _per_entity(cfg, "delta", K, source)
        eps = _per_entity(cfg, "eps2", K, source)
        d["comm_zones"] = [
            {"mean": means[i], "cov": covs[i], "delta": delta[i], "eps": eps[i]} for i in range(K)
        ]
    if not d["sensing_zones"]:
        del d["sensing_zones"]
    if not d["comm_zones"]:
        del d["comm_zones"]
    return d
