"""Scenario files: the TOML schema, its validation, and loading by path or built-in name.

A scenario is frozen and validated once, at load time, so that everything downstream can
trust its shapes and ranges. The TOML schema is the user-facing contract and is documented
in the README; :func:`load_scenario` accepts a path or the name of a built-in scenario
(``scp_dzone/scenario/builtin/*.toml``). Every violation raises
:class:`~scp_dzone.errors.ScenarioError`
with the dotted field name, the value found and the rule. The types themselves live in
:mod:`scp_dzone.scenario.model`; the package :mod:`scp_dzone.scenario` re-exports both.
"""

from __future__ import annotations

import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from scp_dzone.errors import MISSING, ScenarioError, SettingsError, UnknownNameError
from scp_dzone.maths.sensing import SensorModel
from scp_dzone.maths.sources import DISTRIBUTIONS, MOMENT_TOL, Mixture, moments_agree
from scp_dzone.scenario.model import (
    DANGER_MODES,
    FAILURE_AWARE,
    FAILURE_MODES,
    MOTION_FIELDS,
    SOURCE_MODES,
    CommZone,
    Dynamics,
    Estimator,
    PlannerDefaults,
    Robots,
    Scenario,
    SensingZone,
    Simulation,
    Target,
    Weights,
    failure_aware_rule,
    frozen_array,
)
from scp_dzone.scenario.validation import Table

__all__ = ["SCENARIO_MIN_RANGE", "builtin_scenarios", "load_scenario", "parse_scenario"]

MOTIONS = tuple(MOTION_FIELDS)

#: The keys of a zone's ``distribution = "mixture"``.
_MIXTURE_KEYS = ("weights", "means", "covs")

#: Default sensing standoff of a scenario ([sensor] min_range): distances enter the sensor
#: model as sqrt(d² + m²) (scp_dzone.maths.sensing). The bearing information ∝ 1/d² is otherwise
#: unbounded, the planner parks each robot on its target's estimate, and there the EKF's
#: linearisation fails: measured on paper-comm-1, 60 steps, the mean estimate error is
#: 1.12 m with m = 1e-3 against 0.16 m with m = 0.3 (the filter reports a trace of 3e-6).
#: 0.3 plays the role of the authors' trackers flying above the ground targets.
SCENARIO_MIN_RANGE = 0.3


# --------------------------------------------------------------------------- parsing


def _zone_common(t: Table, M: int) -> dict[str, Any]:
    """The fields every zone has: its true source (:func:`_zone_source`), mean, cov, eps."""
    source = _zone_source(t)
    eps = t.per_robot("eps", M, rule="open01")
    return {**source, "eps": eps}


def _zone_source(t: Table) -> dict[str, Any]:
    """``mean``, ``cov`` and the true source's ``distribution`` with its parameters.

    A mixture's ``mean`` and ``cov`` may be left out (they are its moments); given, they
    must equal the moments to 1e-9. Parameters of another distribution are errors.
    """
    distribution = _choice(t, "distribution", DISTRIBUTIONS)
    out: dict[str, Any] = {"distribution": distribution}
    needs = {"student-t": ("dof",), "mixture": _MIXTURE_KEYS}.get(distribution, ())
    for key in needs:
        if key not in t.data:
            t.fail(key, MISSING, f'required for distribution = "{distribution}"')
    if distribution == "student-t":
        out["dof"] = t.number("dof", rule="finite")
        if not out["dof"] > 2:
            t.fail("dof", out["dof"], "must be > 2 (the Student-t's covariance exists only then)")
    elif (dof := t.raw("dof", required=False)) is not None:
        t.fail("dof", dof, 'only for distribution = "student-t"')
    if distribution != "mixture":
        for key in _MIXTURE_KEYS:
            v = t.raw(key, required=False)
            if v is not None:
                t.fail(key, v, 'only for distribution = "mixture"')
        return {"mean": t.vector("mean", 2), "cov": t.covariance("cov"), **out}
    mix = _mixture(t)
    out.update(weights=mix.weights, means=mix.means, covs=mix.covs)
    for key, moment, reader in (
        ("mean", mix.mean, lambda sub: sub.vector("mean", 2)),
        ("cov", mix.cov, lambda sub: sub.covariance("cov")),
    ):
        given = t.raw(key, required=False)
        if given is None:
            out[key] = frozen_array(moment)
            continue
        value = reader(Table({key: given}, t.path, t.source))
        if not moments_agree(value, moment):
            rule = f"must equal the mixture's {key} {moment.tolist()} (to 1e-9), or be left out"
            t.fail(key, value.tolist(), rule)
        out[key] = value
    return out


def _mixture(t: Table) -> Mixture:
    """The mixture of ``weights``, ``means`` (K rows) and ``covs`` (K matrices), checked."""
    v = t.data.get("means")
    if v is not None and not (
        isinstance(v, list) and v and all(isinstance(row, list) and len(row) == 2 for row in v)
    ):
        t.fail("means", v, "must be a list of K >= 1 [x, y] rows, one per component")
    means = t.matrix("means", cols=2)
    K = len(means)
    v = t.data.get("weights")
    if v is not None and not (isinstance(v, list) and len(v) == K):
        t.fail("weights", v, f"must be a list of K = {K} numbers, one per row of means")
    weights = t.vector("weights", K)
    if not np.all(weights > 0):
        t.fail("weights", weights.tolist(), "must be > 0 each")
    if abs(float(weights.sum()) - 1.0) > MOMENT_TOL:
        t.fail(
            "weights", weights.tolist(), f"must sum to 1 (to 1e-9), not {float(weights.sum())!r}"
        )
    v = t.raw("covs", required=True)
    if not (isinstance(v, list) and len(v) == K):
        t.fail("covs", v, f"must be a list of K = {K} 2 x 2 matrices, one per row of means")
    sub = Table({f"covs[{k}]": c for k, c in enumerate(v)}, t.path, t.source)
    covs = frozen_array([sub.covariance(f"covs[{k}]") for k in range(K)])
    try:
        return Mixture(weights, means, covs)
    except SettingsError as exc:  # e.g. a component beyond the condition number limit
        t.fail(exc.field, exc.value, exc.rule)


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
        phase = phase if has_phase else derived
    t.done()
    # The start always follows from the phase, so that a written scenario (which keeps the
    # phase only) loads back to the same start.
    on_circle = center + radius * np.array([math.cos(phase), math.sin(phase)])
    return Target(
        motion=motion,
        start=frozen_array(on_circle),
        center=center,
        radius=radius,
        speed=speed,
        phase=phase,
        initial_mean=initial_mean,
    )


def _choice(t: Table, key: str, options: tuple[str, ...]) -> str:
    """An optional choice; the first option is the default."""
    return t.choice(key, options) if key in t.data else options[0]


def _parse_planner(t: Table, danger: str) -> PlannerDefaults:
    formulation = t.string("formulation", required=False)
    aware = t.raw(FAILURE_AWARE, required=False)
    if aware is not None:
        if not isinstance(aware, bool):
            t.fail(FAILURE_AWARE, aware, "must be true or false")
        if aware and danger != "realised":
            t.fail(FAILURE_AWARE, aware, failure_aware_rule(danger))
    settings = {key: t.setting(key) for key in list(t.data)}
    if aware is not None:
        settings[FAILURE_AWARE] = aware
    t.done()
    return PlannerDefaults(formulation=formulation, settings=settings)


def parse_scenario(
    data: dict[str, Any], *, name: str | None = None, source: str | None = None
) -> Scenario:
    """Validate a scenario dictionary (the parsed TOML) and build the
    :class:`~scp_dzone.scenario.model.Scenario`.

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
    min_separation = rt.number("min_separation", required=False, rule="positive")
    workspace = rt.matrix("workspace", rows=2, cols=2, required=False)
    if workspace is not None and not np.all(workspace[:, 0] < workspace[:, 1]):
        rt.fail(
            "workspace", workspace.tolist(), "must be [[xmin, xmax], [ymin, ymax]] with min < max"
        )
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

    M = start.shape[0]
    sensing = []
    for t in top.array_of_tables("sensing_zones", minimum=0):
        common = _zone_common(t, M)
        sensing.append(SensingZone(**common, radius=t.number("radius", rule="positive")))
        t.done()
    comm = []
    for t in top.array_of_tables("comm_zones", minimum=0):
        common = _zone_common(t, M)
        comm.append(CommZone(**common, delta=t.number("delta", rule="positive")))
        t.done()
    if comm and comm_range is None:
        rt.fail("comm_range", None, "required when comm_zones exist (c_max of eq. max_dist)")

    dyn_t = top.table("dynamics", required=False)
    Phi = dyn_t.matrix("Phi", rows=2, cols=2, required=False)
    Lambda = dyn_t.matrix("Lambda", rows=2, cols=2, required=False)
    dyn_t.done()
    dynamics = Dynamics(
        Phi=Phi if Phi is not None else frozen_array(np.eye(2)),
        Lambda=Lambda if Lambda is not None else frozen_array(dt * np.eye(2)),
    )

    sim_t = top.table("simulation", required=False)
    simulation = Simulation(
        seed=sim_t.integer("seed", default=0, minimum=0),
        localization_noise=sim_t.number("localization_noise", default=0.0, rule="nonnegative"),
        actuation_noise=sim_t.number("actuation_noise", default=0.0, rule="nonnegative"),
        danger=_choice(sim_t, "danger", DANGER_MODES),
        source=_choice(sim_t, "source", SOURCE_MODES),
        sensor_failure=_choice(sim_t, "sensor_failure", FAILURE_MODES),
        source_seed=sim_t.integer("source_seed", default=0, minimum=0),
    )
    sim_t.done()
    planner = _parse_planner(top.table("planner", required=False), simulation.danger)
    top.done()

    return Scenario(
        name=scen_name,
        dt=dt,
        steps=steps,
        robots=Robots(
            start=start,
            u_max=u_max,
            comm_range=comm_range,
            min_separation=min_separation,
            workspace=workspace,
        ),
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
    folder = resources.files("scp_dzone.scenario.builtin")
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def _read_toml(text: str, field: str, source: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(field, source, f"not valid TOML ({exc})") from None


def load_scenario(source: str | Path | Scenario) -> Scenario:
    """Load and validate a scenario.

    Parameters
    ----------
    source : str, Path or Scenario
        A path to a ``.toml`` file, or the name of a built-in scenario (see
        :func:`builtin_scenarios`); a :class:`~scp_dzone.scenario.model.Scenario` is returned
        unchanged.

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
        if path.is_dir():
            raise ScenarioError("path", str(source), "is a directory, not a scenario file")
        if not path.is_file():
            raise ScenarioError("path", str(source), "no such scenario file")
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise ScenarioError("path", str(source), f"cannot be read ({exc.strerror})") from None
        return parse_scenario(_read_toml(text, "file", str(path)), name=path.stem, source=str(path))
    name = str(source)
    if name not in builtin_scenarios():
        raise UnknownNameError("scenario", name, builtin_scenarios())
    text = resources.files("scp_dzone.scenario.builtin").joinpath(f"{name}.toml").read_text("utf-8")
    return parse_scenario(_read_toml(text, "scenario", name), name=name, source=name)
