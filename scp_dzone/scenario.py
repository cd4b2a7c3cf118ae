"""Scenario model: robots, targets, danger zones and settings, loaded from TOML.

A scenario is frozen and validated once, at load time, so that everything downstream can
trust its shapes and ranges. The TOML schema is the user-facing contract and is documented
in the README; :func:`load_scenario` accepts a path or the name of a built-in scenario
(``scp_dzone/scenarios/*.toml``). Every violation raises :class:`~scp_dzone.errors.ScenarioError`
with the dotted field name, the value found and the rule.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from .errors import ScenarioError, UnknownNameError
from .sensing import SensorModel
from .validation import Table

__all__ = [
    "CommZone",
    "Dynamics",
    "Estimator",
    "PlannerDefaults",
    "Robots",
    "Scenario",
    "SensingZone",
    "Simulation",
    "Target",
    "Weights",
    "builtin_scenarios",
    "load_scenario",
    "parse_scenario",
]

MOTIONS = ("constant-velocity", "circle")

#: Default sensing standoff of a scenario ([sensor] min_range): distances enter the sensor
#: model as sqrt(d² + m²) (scp_dzone.sensing). The bearing information ∝ 1/d² is otherwise
#: unbounded, the planner parks each robot on its target's estimate, and there the EKF's
#: linearisation fails: measured on paper-comm-1, 60 steps, the mean estimate error is
#: 1.12 m with m = 1e-3 against 0.16 m with m = 0.3 (the filter reports a trace of 3e-6).
#: 0.3 plays the role of the authors' trackers flying above the ground targets.
SCENARIO_MIN_RANGE = 0.3


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, kw_only=True)
class Robots:
    """The team: start positions ``start`` (M, 2), per-axis bound ``u_max`` on |u|_inf, and
    the communication range ``comm_range`` (c_max of eq. max_dist, the authors' cap)."""

    start: np.ndarray
    u_max: float = 0.3
    comm_range: float | None = None

    @property
    def M(self) -> int:
        return self.start.shape[0]


@dataclass(frozen=True, kw_only=True)
class Estimator:
    """Random-walk target model of the EKF: Q = q I per target, P0 = p I per target."""

    process_noise: float = 0.05
    initial_cov: float = 1.0


@dataclass(frozen=True, kw_only=True)
class Weights:
    """Objective weights of eq. opt_approx_objective: ``trace`` is w1, ``effort`` is w2."""

    trace: float = 2.0
    effort: float = 0.01


@dataclass(frozen=True, kw_only=True)
class Dynamics:
    """Per-robot linear dynamics x_{t+1} = Phi x_t + Lambda u_t (eq. opt_dynamics)."""

    Phi: np.ndarray
    Lambda: np.ndarray


@dataclass(frozen=True, kw_only=True)
class PlannerDefaults:
    """The optional ``[planner]`` table: a default formulation and its settings.

    ``settings`` are engine or formulation settings by name (validated when a planner is
    built, not at load). A plain dict, so that a scenario pickles (process pools, Dask).
    """

    formulation: str | None = None
    settings: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, kw_only=True)
class Simulation:
    """Closed-loop simulation settings.

    ``localization_noise`` is the standard deviation of the error in the robot positions
    the planner is given; ``actuation_noise`` the standard deviation of the additive error in
    each executed displacement. Both default to 0 (off); they are how the sim-to-real
    infeasibility of the paper's hardware runs arises.
    """

    seed: int = 0
    localization_noise: float = 0.0
    actuation_noise: float = 0.0


@dataclass(frozen=True, kw_only=True)
class Target:
    """A target with a known-to-the-simulator motion model (the planner only sees the EKF).

    ``constant-velocity``: z(t) = start + velocity t. ``circle``: counter-clockwise at linear
    ``speed`` on the circle (``center``, ``radius``), angle ``phase`` at t = 0.
    """

    motion: str
    start: np.ndarray
    velocity: np.ndarray | None = None
    center: np.ndarray | None = None
    radius: float | None = None
    speed: float | None = None
    phase: float = 0.0
    initial_mean: np.ndarray | None = None

    def position(self, t: float) -> np.ndarray:
        """True position at time ``t`` (seconds, t = step * dt)."""
        if self.motion == "constant-velocity":
            return self.start + self.velocity * t
        angle = self.phase + self.speed / self.radius * t
        return self.center + self.radius * np.array([math.cos(angle), math.sin(angle)])

    @property
    def z0_hat(self) -> np.ndarray:
        """Estimate at t = 0 (``initial_mean``, defaulting to the true start)."""
        return self.start if self.initial_mean is None else self.initial_mean


@dataclass(frozen=True, kw_only=True)
class SensingZone:
    """Sensing danger zone: source x_S ~ N(mean, cov), clearance ``radius`` (r_l), risk ``eps``
    (eps_1 of eq. prob_dist_small)."""

    mean: np.ndarray
    cov: np.ndarray
    radius: float
    eps: float


@dataclass(frozen=True, kw_only=True)
class CommZone:
    """Communication danger zone: jammer x_C ~ N(mean, cov), distance ratio ``delta``
    (delta_2 of eq. comm_constraint_chance), risk ``eps`` (eps_2)."""

    mean: np.ndarray
    cov: np.ndarray
    delta: float
    eps: float


@dataclass(frozen=True, kw_only=True)
class Scenario:
    """A validated, immutable scenario. Build it with :func:`load_scenario`."""

    name: str
    dt: float
    steps: int
    robots: Robots
    estimator: Estimator
    sensor: SensorModel
    weights: Weights
    targets: tuple[Target, ...]
    sensing_zones: tuple[SensingZone, ...] = ()
    comm_zones: tuple[CommZone, ...] = ()
    dynamics: Dynamics = field(default=None)  # type: ignore[assignment]
    simulation: Simulation = field(default_factory=Simulation)
    planner: PlannerDefaults = field(default_factory=PlannerDefaults)

    def __post_init__(self) -> None:
        if self.dynamics is None:
            object.__setattr__(
                self,
                "dynamics",
                Dynamics(Phi=_frozen(np.eye(2)), Lambda=_frozen(self.dt * np.eye(2))),
            )

    @property
    def M(self) -> int:
        """Number of robots."""
        return self.robots.M

    @property
    def N(self) -> int:
        """Number of targets."""
        return len(self.targets)

    @property
    def shape(self) -> tuple[int, int, int, int]:
        """(M, N, number of sensing zones, number of comm zones): the problem shape."""
        return (self.M, self.N, len(self.sensing_zones), len(self.comm_zones))

    def target_positions(self, step: int) -> np.ndarray:
        """True target positions (N, 2) at simulation step ``step``."""
        return np.stack([tg.position(step * self.dt) for tg in self.targets])

    def replace(self, **changes: Any) -> Scenario:
        """A copy with top-level fields replaced (the copy is not re-validated)."""
        return replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """The scenario as a TOML-ready dictionary (the schema of :func:`parse_scenario`)."""
        from .scenario_io import scenario_to_dict

        return scenario_to_dict(self)

    def to_toml(self) -> str:
        """The scenario as TOML text; ``parse_scenario`` of it gives an equal scenario."""
        from .scenario_io import dumps_toml

        return dumps_toml(self.to_dict())


# --------------------------------------------------------------------------- parsing


def _zone_common(t: Table) -> tuple[np.ndarray, np.ndarray, float]:
    mean = t.vector("mean", 2)
    cov = t.covariance("cov")
    eps = t.number("eps", rule="open01")
    return mean, cov, eps


def _parse_target(t: Table) -> Target:
    motion = t.choice("motion", MOTIONS)
    initial_mean = t.vector("initial_mean", 2, required=False)
    if motion == "constant-velocity":
        start = t.vector("start", 2)
        velocity = t.vector("velocity", 2)
        t.done()
        return Target(motion=motion, start=start, velocity=velocity, initial_mean=initial_mean)
    center = t.vector("center", 2)
    radius = t.number("radius", rule="positive")
    speed = t.number("speed", rule="finite")
    has_phase = "phase" in t.data
    phase = t.number("phase", default=0.0, rule="finite")
    start = t.vector("start", 2, required=False)
    on_circle = center + radius * np.array([math.cos(phase), math.sin(phase)])
    if start is not None:
        # `start` may stand in for `phase`; when both are given they must agree.
        dist = float(np.linalg.norm(start - center))
        if abs(dist - radius) > 1e-6 * max(1.0, radius):
            t.fail(
                "start",
                start.tolist(),
                f"must lie on the circle (distance {dist:.6g} from center, radius {radius:.6g})",
            )
        derived = math.atan2(start[1] - center[1], start[0] - center[0])
        if has_phase and abs(math.remainder(derived - phase, 2 * math.pi)) > 1e-6:
            t.fail("phase", phase, "disagrees with start; give one of them")
        phase = derived
        on_circle = _frozen(start)
    t.done()
    return Target(
        motion=motion,
        start=_frozen(on_circle),
        center=center,
        radius=radius,
        speed=speed,
        phase=phase,
        initial_mean=initial_mean,
    )


def parse_scenario(
    data: dict[str, Any], *, name: str | None = None, source: str | None = None
) -> Scenario:
    """Validate a scenario dictionary (the parsed TOML) and build the :class:`Scenario`.

    Parameters
    ----------
    data : dict
        The TOML document as a dictionary.
    name : str, optional
        Name used when ``data`` has none (the file stem).
    source : str, optional
        File or built-in name, prefixed to error messages.

    Raises
    ------
    ScenarioError
        On the first violation: unknown key, missing table, wrong shape, bad value.
    """
    top = Table(data, "", source)
    scen_name = top.string("name", default=name or "scenario")
    dt = top.number("dt", rule="positive")
    steps = top.integer("steps", minimum=1)

    rt = top.table("robots")
    start = rt.matrix("start", cols=2)
    u_max = rt.number("u_max", default=0.3, rule="positive")
    comm_range = rt.number("comm_range", required=False, rule="positive")
    rt.done()

    et = top.table("estimator", required=False)
    estimator = Estimator(
        process_noise=et.number("process_noise", default=0.05, rule="positive"),
        initial_cov=et.number("initial_cov", default=1.0, rule="positive"),
    )
    et.done()

    st = top.table("sensor", required=False)
    sensor = SensorModel(
        range_peak=st.number("range_peak", default=15.0, rule="positive"),
        range_decay=st.number("range_decay", default=0.2, rule="nonnegative"),
        bearing_peak=st.number("bearing_peak", default=15.0, rule="positive"),
        bearing_decay=st.number("bearing_decay", default=0.2, rule="nonnegative"),
        min_range=st.number("min_range", default=SCENARIO_MIN_RANGE, rule="positive"),
    )
    st.done()

    wt = top.table("weights", required=False)
    weights = Weights(
        trace=wt.number("trace", default=2.0, rule="nonnegative"),
        effort=wt.number("effort", default=0.01, rule="nonnegative"),
    )
    wt.done()

    targets = tuple(_parse_target(t) for t in top.array_of_tables("targets", minimum=1))

    sensing = []
    for t in top.array_of_tables("sensing_zones", minimum=0):
        mean, cov, eps = _zone_common(t)
        sensing.append(
            SensingZone(mean=mean, cov=cov, radius=t.number("radius", rule="positive"), eps=eps)
        )
        t.done()
    comm = []
    for t in top.array_of_tables("comm_zones", minimum=0):
        mean, cov, eps = _zone_common(t)
        comm.append(CommZone(mean=mean, cov=cov, delta=t.number("delta", rule="positive"), eps=eps))
        t.done()
    if comm and comm_range is None:
        rt.fail("comm_range", None, "required when comm_zones exist (c_max of eq. max_dist)")

    dyn_t = top.table("dynamics", required=False)
    Phi = dyn_t.matrix("Phi", rows=2, cols=2, required=False)
    Lambda = dyn_t.matrix("Lambda", rows=2, cols=2, required=False)
    dyn_t.done()
    dynamics = Dynamics(
        Phi=Phi if Phi is not None else _frozen(np.eye(2)),
        Lambda=Lambda if Lambda is not None else _frozen(dt * np.eye(2)),
    )

    sim_t = top.table("simulation", required=False)
    simulation = Simulation(
        seed=sim_t.integer("seed", default=0, minimum=0),
        localization_noise=sim_t.number("localization_noise", default=0.0, rule="nonnegative"),
        actuation_noise=sim_t.number("actuation_noise", default=0.0, rule="nonnegative"),
    )
    sim_t.done()
    planner_t = top.table("planner", required=False)
    formulation = planner_t.data.pop("formulation", None)
    if formulation is not None and not isinstance(formulation, str):
        planner_t.fail("formulation", formulation, "must be a string")
    planner = PlannerDefaults(formulation=formulation, settings=dict(planner_t.data))
    top.done()

    return Scenario(
        name=scen_name,
        dt=dt,
        steps=steps,
        robots=Robots(start=start, u_max=u_max, comm_range=comm_range),
        estimator=estimator,
        sensor=sensor,
        weights=weights,
        targets=targets,
        sensing_zones=tuple(sensing),
        comm_zones=tuple(comm),
        dynamics=dynamics,
        simulation=simulation,
        planner=planner,
    )


# --------------------------------------------------------------------------- loading


def builtin_scenarios() -> list[str]:
    """Names of the built-in scenarios, sorted."""
    folder = resources.files("scp_dzone.scenarios")
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def _read_toml(text: str, source: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError("toml", None, f"not valid TOML ({exc})", source) from None


def load_scenario(source: str | Path | Scenario) -> Scenario:
    """Load and validate a scenario.

    Parameters
    ----------
    source : str, Path or Scenario
        A path to a ``.toml`` file, or the name of a built-in scenario (see
        :func:`builtin_scenarios`); a :class:`Scenario` is returned unchanged.

    Returns
    -------
    Scenario
        Frozen and validated.

    Raises
    ------
    ScenarioError
        If the file breaks the schema or cannot be read.
    UnknownNameError
        If ``source`` is neither an existing file nor a built-in name.
    """
    if isinstance(source, Scenario):
        return source
    path = Path(source)
    if path.suffix == ".toml" or path.exists():
        if not path.is_file():
            raise ScenarioError("path", str(source), "no such scenario file")
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise ScenarioError("path", str(source), f"cannot be read ({exc.strerror})") from None
        return parse_scenario(_read_toml(text, str(path)), name=path.stem, source=str(path))
    name = str(source)
    if name not in builtin_scenarios():
        raise UnknownNameError("scenario", name, builtin_scenarios())
    text = resources.files("scp_dzone.scenarios").joinpath(f"{name}.toml").read_text("utf-8")
    return parse_scenario(_read_toml(text, name), name=name, source=name)
