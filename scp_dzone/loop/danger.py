"""Realised danger: the true sources drawn, sensors failed and robots jammed in the loop.

The planner knows each zone's source only as N(μ, Σ); in ``[simulation] danger = "observe"``
or ``"realised"`` the simulator also draws where the source truly is, from the zone's true
distribution (``zone.source``: Gaussian by default, or a Student-t or a Gaussian mixture of
the same moments), and records what it does to each robot (Sec. Simulations of the paper
defines both events):

- sensing zone l: robot i is *inside* when ‖x_S − x_i‖ ≤ r_l (the disk of eq.
  integral_prob_typeI), and its sensor then fails;
- comm zone k: robot i is *jammed* when ‖x_C − x_i‖ < δ₂·c_i, with c_i its distance to its
  farthest teammate **within** comm range (0 with none, so nothing to jam). The constraint
  (eq. max_dist) caps c*_i = min(max_j ‖x_i − x_j‖, c_max) instead; c_i ≤ c*_i always, so
  the realised jamming disk lies inside the one the planner bounds.

The sources come from a random stream of their own, seeded by ``source_seed`` only, so
varying it varies only the draw (the measurement and noise streams stay as they were).
``source = "per-run"`` draws once at step 0; ``"per-step"`` draws afresh at every step.
Every draw is made up front by :func:`source_path` (a pure function of the scenario and the
seed), which is what lets a Monte Carlo check vectorise over seeds without simulating.

:class:`DangerTracker` carries the sensor state along a run: a failed sensor stays failed
(``sensor_failure = "permanent"``) or recovers when the robot leaves the disk
(``"while-inside"``). A measurement is *delivered* to the filter when the sensor works
and the robot is not jammed at that step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scp_dzone.maths.kernels import neighbour_radius

__all__ = [
    "DangerStep",
    "DangerTracker",
    "first_event_step",
    "source_path",
    "zone_events",
    "zone_names",
]


def zone_names(scenario) -> list[str]:
    """``sensing_<l>`` then ``comm_<k>``: the zone order of every array of this module."""
    return [f"sensing_{i}" for i in range(len(scenario.sensing_zones))] + [
        f"comm_{k}" for k in range(len(scenario.comm_zones))
    ]


def source_path(scenario, source_seed: int, steps: int, *, source: str = "per-run") -> np.ndarray:
    """The true source of every zone at every step 0…steps, shape (steps + 1, Z, 2).

    Zones in :func:`zone_names` order, each drawn from its ``zone.source``
    (:mod:`scp_dzone.maths.sources`). ``"per-run"``: one draw, repeated at every step;
    ``"per-step"``: steps + 1 independent draws, step by step. The generator is
    ``default_rng(SeedSequence(source_seed))`` and nothing else uses it. It first gives the
    standard normals w ~ N(0, I) of every zone in one call; a Gaussian zone is x = μ + L w
    (L the eigen square root of Σ), and only then, zone by zone, does a Student-t zone draw
    its χ² mixing variables and a mixture zone its components
    (:meth:`~scp_dzone.maths.sources.Gaussian.from_normal`), so Gaussian zones draw as they
    did before other distributions existed.
    """
    zones = (*scenario.sensing_zones, *scenario.comm_zones)
    rng = np.random.default_rng(np.random.SeedSequence(source_seed))
    n = 1 if source == "per-run" else steps + 1
    w = rng.standard_normal((n, len(zones), 2))
    out = np.empty((n, len(zones), 2))
    for z, zone in enumerate(zones):
        out[:, z] = zone.source.from_normal(w[:, z], rng)
    return np.repeat(out, steps + 1, axis=0) if source == "per-run" else out


def zone_events(scenario, x: np.ndarray, sources: np.ndarray) -> np.ndarray:
    """Which robot each zone's true source hits: shape (..., M, Z), boolean.

    Parameters
    ----------
    scenario : Scenario
    x : ndarray, shape (..., M, 2)
        Robot positions.
    sources : ndarray, shape (..., Z, 2)
        True sources in :func:`zone_names` order; the leading shapes broadcast.

    Sensing zones: ‖x_S − x_i‖ ≤ r; comm zones: ‖x_C − x_i‖ < δ₂·c_i (module docstring).
    """
    x = np.asarray(x, dtype=float)
    sources = np.asarray(sources, dtype=float)
    dist = np.linalg.norm(sources[..., None, :, :] - x[..., :, None, :], axis=-1)  # (..., M, Z)
    L = len(scenario.sensing_zones)
    hit = np.empty(np.broadcast_shapes(dist.shape), dtype=bool)
    radius = np.array([z.radius for z in scenario.sensing_zones], dtype=float)
    hit[..., :L] = dist[..., :L] <= radius
    if scenario.comm_zones:
        c = neighbour_radius(x, scenario.robots.comm_range)[..., None]  # (..., M, 1)
        delta = np.array([z.delta for z in scenario.comm_zones], dtype=float)
        hit[..., L:] = dist[..., L:] < delta * c
    return hit


def first_event_step(hit: np.ndarray) -> np.ndarray:
    """First step at which any robot is hit in any zone, from ``hit`` (..., T + 1, M, Z);
    −1 where there is none. Returns shape (...)."""
    any_hit = np.asarray(hit).any(axis=(-1, -2))  # (..., T + 1)
    first = any_hit.argmax(axis=-1)
    return np.where(any_hit.any(axis=-1), first, -1)


@dataclass(frozen=True, kw_only=True)
class DangerStep:
    """What the true sources did at one step.

    Attributes
    ----------
    inside : ndarray, shape (M, Z), bool
        Sensing zones: within the true disk; comm zones: jammed.
    sensor_ok : ndarray, shape (M,), bool
        The robot's sensor works at this step.
    delivered : ndarray, shape (M,), bool
        Its measurements reach the filter at this step.
    """

    inside: np.ndarray
    sensor_ok: np.ndarray
    delivered: np.ndarray


class DangerTracker:
    """The sensor state along one run, from the drawn sources (module docstring).

    Parameters
    ----------
    scenario : Scenario
        Its ``simulation`` table gives ``danger``, ``source``, ``sensor_failure`` and
        ``source_seed``; ``danger`` must not be ``"none"``.
    steps : int
        Control steps of the run (the draws cover steps 0…steps).
    """

    def __init__(self, scenario, steps: int):
        sim = scenario.simulation
        self.scenario = scenario
        self.realised = sim.danger == "realised"
        self.permanent = sim.sensor_failure == "permanent"
        self.sources = source_path(scenario, sim.source_seed, steps, source=sim.source)
        self.n_sensing = len(scenario.sensing_zones)
        self._failed = np.zeros(scenario.M, dtype=bool)

    def step(self, k: int, x: np.ndarray) -> DangerStep:
        """The events at step k for robots at ``x`` (M, 2); call once per step, in order.

        In ``"observe"`` mode nothing has a consequence: every sensor works and every
        measurement is delivered.
        """
        inside = zone_events(self.scenario, x, self.sources[k])
        if not self.realised:
            ok = np.ones(self.scenario.M, dtype=bool)
            return DangerStep(inside=inside, sensor_ok=ok, delivered=ok.copy())
        in_disk = inside[:, : self.n_sensing].any(axis=1)
        self._failed = (self._failed | in_disk) if self.permanent else in_disk
        sensor_ok = ~self._failed
        jammed = inside[:, self.n_sensing :].any(axis=1)
        return DangerStep(inside=inside, sensor_ok=sensor_ok, delivered=sensor_ok & ~jammed)
