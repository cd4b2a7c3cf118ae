"""Import the authors' MATLAB ``config.json`` (Zhourobotics/DZone_Tracking) as a scenario.

Every value lands where their code puts it, checked against ``main.m``, ``initialize.m``,
``problem/chance_setup.m``, ``mpc/chance/mpc_nonlinIneq_chance.m``,
``mpc/chance/mpc_objective_chance.m``, ``module/CTarget.m`` and ``module/Controller_new.m``
(the controller their simulation mode runs):

* positions are the columns of 3 × n arrays (rows x, y, z); zone means may also be a flat
  list of 3n numbers, which their column-major ``reshape(mu, [3, n])`` reads the same way;
* zone covariances are diagonals, three variances per zone (``diag(typeI_cov)``, block l);
* ``eps1`` is per robot (``eps1(iRobot)`` in every sensing row), ``eps2`` one number,
  ``typeI_d`` / ``delta`` per zone, ``weights`` = (w_trace, w_input), ``max_dist`` = c_max;
* fixed in their code: dt = 0.75, ‖u‖∞ ≤ 0.3, Q = 0.05 I, P0 = I, estimates starting at
  (0, 0), 60 iterations in simulation, target 3 on a circle (center (0.2, 1.1), radius 0.3,
  ``targetStartVel(1, 1)`` metres per step, angle π(id − 1) at step 0).

What the import changes or drops is returned as :class:`ImportNote` lines, and a key their
code would not read, or a config their code would fail on, is refused with one line.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from scp_dzone.errors import ScenarioError
from scp_dzone.scenario import SCENARIO_MIN_RANGE, parse_scenario
from scp_dzone.scenario.model import Scenario
from scp_dzone.scenario.validation import Table, read_config_file

__all__ = [
    "AUTHORS_KEYS",
    "AuthorsImport",
    "ConfigReader",
    "ImportNote",
    "convert_authors_config",
    "import_authors_config",
]

#: Every key of their config.json (``help`` and ``plotTargetEst`` are never read by their code).
AUTHORS_KEYS = (
    "help",
    "expID",
    "exp",
    "nRobot",
    "nTarget",
    "nTypeI",
    "nTypeII",
    "typeI_mu",
    "typeI_cov",
    "typeII_mu",
    "typeII_cov",
    "typeI_d",
    "typeII_d",
    "delta",
    "eps1",
    "eps2",
    "targetStartPos",
    "targetStartVel",
    "quadStartPos",
    "quadStartVel",
    "plotTargetEst",
    "weights",
    "max_dist",
)

# Constants of their code (chance_setup.m, mpc_generator_chance.m, main.m, CTarget.m).
DT = 0.75
U_MAX = 0.3
PROCESS_NOISE = 0.05
INITIAL_COV = 1.0
SIM_ITERATIONS = 60
HARDWARE_ITERATIONS = 300
CIRCLE_CENTER = (0.2, 1.1)
CIRCLE_RADIUS = 0.3
CIRCLE_TARGET = 2  # 0-based: `if jTarget == 3, circleMotion()` in main.m
TARGET_Z = 1.2  # Controller_new.ekf sets every target estimate's z to 1.2


@dataclass(frozen=True, kw_only=True)
class ImportNote:
    """One thing the import changed or dropped: ``key`` (config key or topic) and ``text``."""

    key: str
    text: str

    def __str__(self) -> str:
        return f"{self.key}: {self.text}"


@dataclass(frozen=True, kw_only=True)
class AuthorsImport:
    """The imported :class:`~scp_dzone.scenario.model.Scenario` and the notes on what changed."""

    scenario: Scenario
    notes: tuple[ImportNote, ...]

    def to_toml(self, source: str = "config.json") -> str:
        """The scenario's TOML, headed by the notes as comments."""
        head = [f"# Imported from {source} (the authors' MATLAB format) by scp-dzone."]
        head += [f"# note: {n}" for n in self.notes]
        return "\n".join(head) + "\n" + self.scenario.to_toml()


class ConfigReader:
    """What an importer of another project's config keeps while it reads: the notes it
    prints (:class:`ImportNote`) and one-line errors naming the file (shared by the JSON and
    the YAML importer)."""

    def __init__(self, source: str):
        self.source = source
        self.notes: list[ImportNote] = []

    def note(self, key: str, text: str) -> None:
        self.notes.append(ImportNote(key=key, text=text))

    def fail(self, key: str, value: Any, rule: str) -> None:
        raise ScenarioError(key, value, rule, self.source)

    @staticmethod
    def finite_array(value: Any, fail: Callable[[Any, str], None], shape_rule: str) -> np.ndarray:
        """``value`` as a float array; ``fail(value, rule)`` when it is not numbers
        (``shape_rule``) or a number is not finite."""
        try:
            a = np.array(value, dtype=float)
        except (TypeError, ValueError):
            fail(value, shape_rule)
        if not np.all(np.isfinite(a)):
            fail(value, "every number must be finite")
        return a


class _Reader(ConfigReader):
    """Reads their keys through a :class:`Table` (one-line errors, "did you mean" hints)."""

    def __init__(self, cfg: Mapping[str, Any], source: str):
        super().__init__(source)
        self.t = Table(dict(cfg), "", source)

    def numbers(self, key: str) -> np.ndarray:
        """A number or (nested) list of numbers, as MATLAB's jsondecode gives an array."""
        rule = "must be a number or a (3 x n) array of numbers"
        return self.finite_array(self.t.raw(key), partial(self.fail, key), rule)

    def columns(self, key: str, n: int, *, exact: bool) -> np.ndarray:
        """Entities as columns (3, n) of a 3 × k array; ``exact``: k = n, and a flat list of
        3n numbers is read as their ``reshape(v, [3, n])`` does."""
        a = self.numbers(key)
        if exact and a.ndim == 1 and a.size == 3 * n:
            a = a.reshape(n, 3).T  # MATLAB's column-major reshape
        if a.ndim == 1 and a.size == 3:
            a = a.reshape(3, 1)
        want = f"a 3 x {n} array (rows x, y, z; one column per entity)"
        if a.ndim != 2 or a.shape[0] != 3 or a.shape[1] < n or (exact and a.shape[1] != n):
            self.fail(key, a.tolist(), f"must be {want}")
        self._unused(key, a.shape[1], n, "columns")
        return a[:, :n]

    def values(self, key: str, n: int, *, per: str, rule: str = "positive") -> np.ndarray:
        """At least n numbers (MATLAB indexes ``v(i)`` for i ≤ n; a number is one entry)."""
        a = np.atleast_1d(self.numbers(key))
        if a.ndim != 1 or a.size < n:
            self.fail(key, a.tolist(), f"needs one value per {per} ({n}), as their code indexes it")
        bad = {"positive": a[:n] <= 0, "open01": (a[:n] <= 0) | (a[:n] >= 1)}[rule]
        if bad.any():
            i = int(np.argmax(bad))
            self.fail(
                f"{key}[{i}]",
                float(a[i]),
                "must be > 0" if rule == "positive" else "must lie in the open interval (0, 1)",
            )
        self._unused(key, a.size, n, "values")
        return a[:n]

    def _unused(self, key: str, have: int, n: int, what: str) -> None:
        if have > n:
            self.note(key, f"{have} {what} for {n}; the last {have - n} unused, as in their code")


def _z_note(r: _Reader, z: dict[str, np.ndarray]) -> None:
    """Their danger rows and planning objective use 3-D distances (mpc_nonlinIneq_chance.m,
    mpc_objectiveN_chance.m); the toolkit is planar."""
    levels = sorted({float(v) for a in z.values() for v in a})
    if len(levels) == 1:
        r.note(
            "z",
            f"z coordinates and z variances dropped: every entity is at z = {levels[0]:g}"
            " (target estimates as their EKF sets them), so their 3-D distances equal the "
            "planar ones",
        )
        return
    where = "; ".join(f"{k} {np.array2string(v, precision=3)}" for k, v in z.items())
    r.note(
        "z",
        f"WARNING z differs between entities ({where}): their distances are 3-D, the "
        "import drops z, so distances and risks differ from theirs",
    )


def _difference_notes(
    r: _Reader, *, exp: float, eps2: float | None, v_circle: float, N: int
) -> None:
    """The known differences between their code and the toolkit, each checked in their code."""
    if exp != 0:
        r.note(
            "exp",
            f"exp = {exp:g} is their hardware mode (Controller_exp, "
            f"{HARDWARE_ITERATIONS} iterations, robot starts from motion capture, real "
            f"targets); imported as their simulation mode: steps = {SIM_ITERATIONS}, robots "
            "start at quadStartPos, simulated targets",
        )
    r.note(
        "weights",
        "their effort is w2·Σ‖u_i‖² (mpc_objective_chance.m), not the paper's "
        'w2·Σ‖u_i‖; wrote [planner] effort = "squared" to reproduce their objective',
    )
    r.note(
        "initial_mean",
        "their target estimates start at (0, 0) (Controller_new: "
        "target_est_ = zeros); wrote initial_mean = [0, 0] for every target",
    )
    if N > CIRCLE_TARGET:
        r.note(
            "targetStartPos",
            f"target {CIRCLE_TARGET + 1} moves on their fixed circle "
            f"(CTarget.circleMotion: center {CIRCLE_CENTER}, radius {CIRCLE_RADIUS}, "
            f"{v_circle:g} m per step from targetStartVel(1, 1)); its own "
            "targetStartPos and targetStartVel are not used",
        )
    if eps2 is not None:
        if eps2 == 0.5:
            effect = "at eps2 = 0.5 both are 0, so the imported comm zone matches theirs"
        elif eps2 < 0.5:
            effect = (
                "not conservative for eps2 < 1/2; the toolkit keeps the paper's sign, so the "
                "imported comm zone is more cautious than theirs"
            )
        else:
            effect = (
                "theirs then bounds the risk by 1 - eps2; the toolkit keeps the paper's "
                "sign, so the imported comm zone allows the risk eps2"
            )
        r.note(
            "eps2",
            "their comm bound uses erfinv(2·eps2 − 1) (mpc_nonlinIneq_chance.m), the "
            f"negative of the paper's erfinv(1 − 2·eps2): {effect}",
        )
    r.note(
        "noise",
        "their measurement noise is drawn with std = 1/R⁻¹ (Controller_new.ekf: "
        "normrnd(0, 1/R_real_range)) while their filter assumes the variance 1/R⁻¹; the "
        "toolkit draws with std 1/√R⁻¹, the noise its filter assumes",
    )
    r.note(
        "sensor",
        "their sensor model has no standoff (d → 0 is singular there); the import "
        f"keeps the toolkit's [sensor] min_range = {SCENARIO_MIN_RANGE:g}",
    )
    r.note(
        "typeII_d",
        "dropped: their code loads it but never reads it (the jamming radius is delta·c*)",
    )


def convert_authors_config(cfg: Mapping[str, Any], *, source: str = "config.json") -> AuthorsImport:
    """Convert their config (the decoded JSON) to a scenario; see the module docstring.

    Raises
    ------
    ScenarioError
        On a key their code does not know (with a hint), a missing key their code reads, or
        an entry their code would fail on; the message names the key.
    """
    r = _Reader(cfg, source)
    t = r.t
    M = t.integer("nRobot", minimum=1)
    N = t.integer("nTarget", minimum=1)
    L = t.integer("nTypeI", minimum=0)
    K = t.integer("nTypeII", minimum=0)
    exp_id, exp, _ = t.raw("expID"), t.raw("exp"), t.raw("help", required=False)
    if isinstance(exp, bool) or not isinstance(exp, int | float):
        r.fail("exp", exp, "must be 0 (simulation) or 1 (hardware)")
    quad = r.columns("quadStartPos", M, exact=False)
    quad_vel = r.columns("quadStartVel", M, exact=False)
    tpos = r.columns("targetStartPos", N, exact=False)
    tvel = r.columns("targetStartVel", N, exact=False)
    mu1 = r.columns("typeI_mu", L, exact=True)
    cov1 = r.values("typeI_cov", 3 * L, per="zone axis (3 per zone)")
    mu2 = r.columns("typeII_mu", K, exact=True)
    cov2 = r.values("typeII_cov", 3 * K, per="zone axis (3 per zone)")
    radius = r.values("typeI_d", L, per="sensing zone")
    t.raw("typeII_d")
    delta = r.values("delta", K, per="comm zone")
    # Their rows index eps1(iRobot) and use eps2 only when such zones exist.
    eps1 = r.values("eps1", M if L else 0, per="robot (their eps1(iRobot))", rule="open01")
    eps2 = np.atleast_1d(r.numbers("eps2"))
    if K and (eps2.size != 1 or not 0 < eps2[0] < 1):
        r.fail("eps2", eps2.tolist(), "must be one number in the open interval (0, 1)")
    eps2 = float(eps2[0]) if K else math.nan
    weights = np.atleast_1d(r.numbers("weights"))
    if weights.shape != (2,) or np.any(weights < 0):
        r.fail("weights", weights.tolist(), "must be [w_trace, w_input], both >= 0")
    max_dist = t.number("max_dist", rule="positive")  # chance_setup.m reads it unconditionally
    plot = t.raw("plotTargetEst", required=False)
    t.done()

    targets: list[dict[str, Any]] = []
    for j in range(N):
        if j == CIRCLE_TARGET:
            v = float(tvel[0, 0])  # CTarget: v_ = target_start_vel(1, 1), metres per step
            targets.append(
                {
                    "motion": "circle",
                    "center": list(CIRCLE_CENTER),
                    "radius": CIRCLE_RADIUS,
                    "speed": v / DT,
                    "phase": math.remainder(math.pi * j, 2 * math.pi),
                    "initial_mean": [0.0, 0.0],
                }
            )
        else:
            targets.append(
                {
                    "motion": "constant-velocity",
                    "start": tpos[:2, j].tolist(),
                    "velocity": tvel[:2, j].tolist(),
                    "initial_mean": [0.0, 0.0],
                }
            )

    def cov(v: np.ndarray, k: int) -> list[list[float]]:
        return [[float(v[3 * k]), 0.0], [0.0, float(v[3 * k + 1])]]

    d: dict[str, Any] = {
        "name": f"authors-exp{exp_id}",
        "dt": DT,
        "steps": SIM_ITERATIONS,
        "robots": {"start": quad[:2].T.tolist(), "u_max": U_MAX, "comm_range": max_dist},
        "estimator": {"process_noise": PROCESS_NOISE, "initial_cov": INITIAL_COV},
        "sensor": {"min_range": SCENARIO_MIN_RANGE},
        "weights": {"trace": float(weights[0]), "effort": float(weights[1])},
        "targets": targets,
        "sensing_zones": [
            {
                "mean": mu1[:2, k].tolist(),
                "cov": cov(cov1, k),
                "radius": float(radius[k]),
                "eps": eps1.tolist(),
            }
            for k in range(L)
        ],
        "comm_zones": [
            {
                "mean": mu2[:2, k].tolist(),
                "cov": cov(cov2, k),
                "delta": float(delta[k]),
                "eps": eps2,
            }
            for k in range(K)
        ],
        "planner": {"effort": "squared"},
    }
    scenario = parse_scenario(d, source=source)

    z = {"robots": quad[2], "target estimates": np.array([TARGET_Z])}
    z.update({"sensing zones": mu1[2]} if L else {})
    z.update({"comm zones": mu2[2]} if K else {})
    _z_note(r, z)
    _difference_notes(r, exp=exp, eps2=eps2 if K else None, v_circle=float(tvel[0, 0]), N=N)
    if np.any(quad_vel != 0):
        r.note("quadStartVel", "dropped: their first-order dynamics ignores robot velocities")
    if plot is not None:
        r.note("plotTargetEst", "dropped: never read by their code")
    return AuthorsImport(scenario=scenario, notes=tuple(r.notes))


def import_authors_config(path: str | Path) -> AuthorsImport:
    """Read and convert their ``config.json`` (see :func:`convert_authors_config`).

    Raises
    ------
    ScenarioError
        If the file cannot be read, is not JSON, or breaks their format (the message names
        the file or the key).
    """
    source = str(path)
    text = read_config_file(path, "a config.json")
    try:
        cfg = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ScenarioError("file", source, f"not valid JSON ({exc})") from None
    if not isinstance(cfg, dict):
        raise ScenarioError("file", source, "must hold a JSON object")
    return convert_authors_config(cfg, source=source)
