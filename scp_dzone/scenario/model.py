"""The scenario model: frozen dataclasses for robots, targets, danger zones and settings.

:func:`~scp_dzone.scenario.load.load_scenario` builds these from TOML and validates them; this
module holds the types, their value equality (ndarray fields compare by value) and the way
back to TOML. The TOML written by :meth:`Scenario.to_toml` is derived from the dataclass
fields, so a field added to a dataclass is written without further code; the schema's key
names are the field names. Three spellings differ from a plain field dump: a target writes only
the fields of its motion (:data:`MOTION_FIELDS`; a circle's ``start`` follows from its
``phase``), a zone's per-robot ``eps`` is written as one number when all robots share it, and
a zone's default ``distribution = "gaussian"`` is not written.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, is_dataclass, replace
from functools import cached_property
from types import MappingProxyType
from typing import Any

import numpy as np
import tomli_w

from scp_dzone.errors import ScenarioError
from scp_dzone.maths.sensing import SensorModel
from scp_dzone.maths.sources import Gaussian, Mixture, StudentT

__all__ = [
    "DANGER_MODES",
    "FAILURE_AWARE",
    "FAILURE_MODES",
    "MOTION_FIELDS",
    "SOURCE_MODES",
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
    "failure_aware_rule",
    "frozen_array",
    "toml_value",
]

#: Fields each target motion reads, besides ``motion`` and ``initial_mean``.
MOTION_FIELDS: Mapping[str, tuple[str, ...]] = MappingProxyType(
    {"constant-velocity": ("start", "velocity"), "circle": ("center", "radius", "speed", "phase")}
)


def frozen_array(a: Any) -> np.ndarray:
    """A read-only float copy of ``a``."""
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.shape(a) == np.shape(b) and bool(np.array_equal(a, b))
    if isinstance(a, tuple | list) and isinstance(b, tuple | list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, Mapping) and isinstance(b, Mapping):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    return type(a) is type(b) and a == b if is_dataclass(a) else a == b


class _ValueEquality:
    """Field-by-field equality with ndarrays compared by value (a frozen dataclass holding
    arrays cannot use the generated ``__eq__``, which would compare them elementwise)."""

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return all(_same(getattr(self, f.name), getattr(other, f.name)) for f in fields(self))

    def __hash__(self) -> int:
        # Consistent with __eq__: equal objects have equal scalar fields.
        scalars = (getattr(self, f.name) for f in fields(self))
        return hash((type(self).__name__, *(v for v in scalars if isinstance(v, str | int))))


#: ``[simulation] danger``: nothing drawn; drawn and recorded only; drawn and acted on.
DANGER_MODES = ("none", "observe", "realised")
#: ``[simulation] source``: one draw per run, or a fresh draw every step.
SOURCE_MODES = ("per-run", "per-step")
#: ``[simulation] sensor_failure``: a failed sensor stays failed, or works again outside.
FAILURE_MODES = ("permanent", "while-inside")
#: The ``[planner]`` key (and planner keyword) that plans around the failures of realised
#: danger (:mod:`scp_dzone.loop.aware`); false by default.
FAILURE_AWARE = "failure_aware"


def failure_aware_rule(danger: str) -> str:
    """The rule a ``failure_aware = true`` breaks under ``[simulation] danger`` = ``danger``."""
    return (
        f'needs [simulation] danger = "realised" (with danger = "{danger}" no sensor is lost '
        "and no robot jammed, so there is nothing to plan around)"
    )


@dataclass(frozen=True, kw_only=True, eq=False)
class Robots(_ValueEquality):
    """The team: start positions ``start`` (M, 2), per-axis bound ``u_max`` on ‖u‖∞, and
    the communication range ``comm_range`` (c_max of eq. max_dist, the authors' cap).

    ``min_separation`` d asks ‖x_i − x_j‖ ≥ d for every pair of robots and ``workspace``
    [[xmin, xmax], [ymin, ymax]] bounds every planned position (:mod:`scp_dzone.problem.guards`);
    None: no such constraint."""

    start: np.ndarray
    u_max: float = 0.3
    comm_range: float | None = None
    min_separation: float | None = None
    workspace: np.ndarray | None = None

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


@dataclass(frozen=True, kw_only=True, eq=False)
class Dynamics(_ValueEquality):
    """Per-robot linear dynamics x_{t+1} = Phi x_t + Lambda u_t (eq. opt_dynamics)."""

    Phi: np.ndarray
    Lambda: np.ndarray


@dataclass(frozen=True, kw_only=True)
class Simulation:
    """Closed-loop simulation settings.

    ``localization_noise`` is the standard deviation of the error in the robot positions
    the planner is given; ``actuation_noise`` the standard deviation of the additive error in
    each executed displacement. Both default to 0 (off); they are how the sim-to-real
    infeasibility of the paper's hardware runs arises.

    ``danger`` (``"none"``, ``"observe"``, ``"realised"``) draws the true sources from their
    own stream seeded by ``source_seed`` (once per run or every step: ``source``) and records
    which robots they hit, with ``"realised"`` also failing sensors (``sensor_failure``:
    ``"permanent"`` or ``"while-inside"``) and dropping jammed robots' measurements
    (:mod:`scp_dzone.loop.danger`).
    """

    seed: int = 0
    localization_noise: float = 0.0
    actuation_noise: float = 0.0
    danger: str = "none"
    source: str = "per-run"
    sensor_failure: str = "permanent"
    source_seed: int = 0


@dataclass(frozen=True, kw_only=True, eq=False)
class Target(_ValueEquality):
    """A target with a known-to-the-simulator motion model (the planner only sees the EKF).

    ``constant-velocity``: z(t) = start + velocity t. ``circle``: counter-clockwise at linear
    ``speed`` on the circle (``center``, ``radius``), angle ``phase`` at t = 0; ``start`` is
    then the point at ``phase``.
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


def _true_source(zone: SensingZone | CommZone) -> Gaussian | StudentT | Mixture:
    """The distribution the true source is drawn from and the exact risk is computed under
    (:mod:`scp_dzone.maths.sources`); the planner sees only ``mean`` and ``cov``.

    ``"gaussian"``: N(mean, cov); ``"student-t"``: the t with ``dof`` of covariance ``cov``;
    ``"mixture"``: Σ_k ``weights[k]`` N(``means[k]``, ``covs[k]``), whose moments ``mean``
    and ``cov`` are (to 1e-9).
    """
    if zone.distribution == "student-t":
        return StudentT(zone.mean, zone.cov, zone.dof)
    if zone.distribution == "mixture":
        return Mixture(zone.weights, zone.means, zone.covs)
    return Gaussian(zone.mean, zone.cov)


@dataclass(frozen=True, kw_only=True, eq=False)
class SensingZone(_ValueEquality):
    """Sensing danger zone: source x_S with mean ``mean`` and covariance ``cov`` (the
    planner's N(mean, cov)), clearance ``radius`` (r_l), risk ``eps`` (ε₁ of eq.
    prob_dist_small, one value per robot).

    ``eps`` may be given as a number or M numbers; inside a :class:`Scenario` it is always a
    read-only float array of shape (M,): entry i bounds robot i's risk.

    ``distribution`` (one of :data:`~scp_dzone.maths.sources.DISTRIBUTIONS`) is the true
    source's law, with ``dof`` for ``"student-t"`` and ``weights``, ``means`` (K, 2), ``covs``
    (K, 2, 2) for ``"mixture"`` (None otherwise); :attr:`source` is the distribution object.
    """

    mean: np.ndarray
    cov: np.ndarray
    radius: float
    eps: np.ndarray
    distribution: str = "gaussian"
    dof: float | None = None
    weights: np.ndarray | None = None
    means: np.ndarray | None = None
    covs: np.ndarray | None = None

    source = cached_property(_true_source)


@dataclass(frozen=True, kw_only=True, eq=False)
class CommZone(_ValueEquality):
    """Communication danger zone: jammer x_C with mean ``mean`` and covariance ``cov``,
    distance ratio ``delta`` (δ₂ of eq. comm_constraint_chance), risk ``eps`` (ε₂, one value
    per robot); the true jammer's law as in :class:`SensingZone`."""

    mean: np.ndarray
    cov: np.ndarray
    delta: float
    eps: np.ndarray
    distribution: str = "gaussian"
    dof: float | None = None
    weights: np.ndarray | None = None
    means: np.ndarray | None = None
    covs: np.ndarray | None = None

    source = cached_property(_true_source)


def _plain(v: Any, where: str) -> Any:
    """A TOML scalar or array as immutable Python values (tuples for arrays)."""
    if isinstance(v, np.ndarray):
        v = v.tolist()
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, list | tuple):
        return tuple(_plain(x, where) for x in v)
    if isinstance(v, bool | int | float | str):
        return v
    raise ScenarioError(
        where, v, "must be a number, string, boolean or array of them (a planner setting)"
    )


@dataclass(frozen=True, kw_only=True, eq=False)
class PlannerDefaults(_ValueEquality):
    """The scenario's ``[planner]`` table: default formulation name and settings.

    ``settings`` maps engine or formulation setting names to TOML scalars or arrays (arrays
    are stored as tuples); it is read-only. Names are checked when a planner is built, not
    here, since the valid names depend on the formulation.
    """

    formulation: str | None = None
    settings: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))

    def __post_init__(self) -> None:
        if self.formulation is not None and (
            not isinstance(self.formulation, str) or not self.formulation
        ):
            raise ScenarioError("planner.formulation", self.formulation, "must be a name")
        if "formulation" in self.settings:
            raise ScenarioError(
                "planner.settings", "formulation", "is a key of [planner], not a setting"
            )
        plain = {str(k): _plain(v, f"planner.{k}") for k, v in self.settings.items()}
        object.__setattr__(self, "settings", MappingProxyType(plain))

    def __reduce__(self):
        # A mappingproxy cannot be pickled; scenarios travel to process pools and Dask workers.
        return (_planner_defaults, (self.formulation, dict(self.settings)))


def _planner_defaults(formulation: str | None, settings: dict[str, Any]) -> PlannerDefaults:
    return PlannerDefaults(formulation=formulation, settings=settings)


def _zone_eps(zone: SensingZone | CommZone, where: str, M: int) -> SensingZone | CommZone:
    eps = np.array(zone.eps, dtype=float)
    if eps.ndim == 0:
        eps = np.full(M, float(eps))
    if eps.shape != (M,):
        raise ScenarioError(
            f"{where}.eps", eps.tolist(), f"must be a number or a list of M = {M} numbers"
        )
    if not np.all((eps > 0) & (eps < 1)):
        raise ScenarioError(f"{where}.eps", eps.tolist(), "must lie in the open interval (0, 1)")
    return replace(zone, eps=frozen_array(eps))


@dataclass(frozen=True, kw_only=True, eq=False)
class Scenario(_ValueEquality):
    """A validated, immutable scenario. Build it with
    :func:`~scp_dzone.scenario.load.load_scenario`.

    Equality compares every field by value (arrays included).
    """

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
            eye = np.eye(2)
            dyn = Dynamics(Phi=frozen_array(eye), Lambda=frozen_array(self.dt * eye))
            object.__setattr__(self, "dynamics", dyn)
        for key in ("targets", "sensing_zones", "comm_zones"):
            object.__setattr__(self, key, tuple(getattr(self, key)))
        # ε per robot (eq. prob_dist_small holds for each robot with its own ε).
        for key in ("sensing_zones", "comm_zones"):
            zones = getattr(self, key)
            norm = tuple(_zone_eps(z, f"{key}[{i}]", self.M) for i, z in enumerate(zones))
            object.__setattr__(self, key, norm)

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
        """A copy with top-level fields replaced (zones' ε re-checked, nothing else)."""
        return replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """The scenario as a TOML-ready dictionary in the schema of
        :func:`~scp_dzone.scenario.load.parse_scenario` (built from the dataclass fields)."""
        return _table(self)

    def to_toml(self) -> str:
        """The scenario as TOML text; loading it gives an equal scenario."""
        return tomli_w.dumps(self.to_dict())


# --------------------------------------------------------------------------- writing


def toml_value(v: Any) -> Any:
    """``v`` as TOML-ready Python values: arrays and tuples become lists, numpy scalars
    Python numbers, mappings dicts."""
    if isinstance(v, np.ndarray):
        return toml_value(v.tolist())
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, Mapping):
        return {str(k): toml_value(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [toml_value(x) for x in v]
    return v


def _table(obj: Any) -> dict[str, Any]:
    """One dataclass as a TOML table: every field, None left out (the schema's "absent")."""
    names = [f.name for f in fields(obj)]
    if isinstance(obj, Target):
        names = ["motion", *MOTION_FIELDS[obj.motion], "initial_mean"]
    if isinstance(obj, PlannerDefaults):
        head = {} if obj.formulation is None else {"formulation": obj.formulation}
        return {**head, **toml_value(obj.settings)}
    out: dict[str, Any] = {}
    for name in names:
        v = getattr(obj, name)
        if v is None or (isinstance(v, tuple) and not v):
            continue
        if name == "distribution" and v == "gaussian":
            continue  # the default truth: written as before
        if name == "eps" and np.ndim(v) == 1 and np.all(v == v[0]):
            v = v[0]  # one ε for every robot: written as a number, as users write it
        if is_dataclass(v):
            v = _table(v)
            if not v:
                continue  # an empty optional table, e.g. [planner] without entries
        elif isinstance(v, tuple) and v and is_dataclass(v[0]):
            v = [_table(x) for x in v]
        out[name] = toml_value(v)
    return out
