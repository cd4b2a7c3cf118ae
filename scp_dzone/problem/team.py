"""A group of robots that plans while its other teammates are outside the problem.

A group S (``members``, M_S robots) solves the base formulation's step on a *local* scenario
of its own robots; every other teammate k is outside, known only through what S last
received from it (:class:`Outside`). Three pieces make the local step the team's step
(``docs/maths/decentralised.md``):

1. **The local scenario** (:func:`local_scenario`): the members' robots with every zone's
   per-robot ε sliced to S. Its shape depends only on M_S (and on whether outside teammates
   exist), so a convex model built for one group serves every group of that size at every
   step (:func:`shape_key`): zone means, radii and ε enter the model as parameters of the
   linearisation, not as structure.
2. **The trace** (:func:`local_state`): the information of every outside teammate with a
   sensor, at its last broadcast planned position x̂_k, is folded into the prior,
   P⁻' = ((P⁻)⁻¹ + Σ_{k∉S} I_k(x̂_k))⁻¹. The update of eq. cov_inv_update is additive over
   robots, so the group's Tr(P_{t+1}) is the team's trace with the outside robots at x̂_k.
3. **The comm constraint** stays conservative although c*_i = min(max_j ‖x_i − x_j‖, c_max)
   (eq. max_dist) depends on teammates outside S. Whatever an outside teammate k does within
   its box, ‖x_i' − x_k'‖ ≤ ‖x_i − x̃_k‖ + r + r·(1 + s_k) (:func:`comm_bound`), with x̃_k its
   last known position, s_k the steps since then, r the largest one-step displacement
   (:func:`displacement_bound`); an unknown teammate gives c_max. With c̄ the largest of these
   bounds over the members (capped at c_max), the jamming disk of radius δ·c*_i lies inside
   the disk of radius δ·max(c*_{i,S}, c̄), and the probability over nested disks is the
   larger one's. So the comm zone's own rows over the members (c*_{i,S}) and a *sensing-type
   copy* of the comm zone with radius δ·c̄ (same source, same ε) together bound the true
   team's jamming risk by ε. A lone robot (M_S = 1) has only the copy.

A zone far from the group can be left out (``prune``, :func:`far_zone`): when the base's row
(a tangent half-space with margin factor k(ε) of its risk model) holds at every point within
one step of every member, whatever the direction, every position the group can reach keeps
P ≤ ε in it, with or without the row. The shape then depends on how many zones are near;
models are cached by :func:`shape_key` all the same.

``min_separation`` is kept between members by the base's rows; a pair split across groups is
guarded only when both sides keep to the line that splits it (:func:`half_plane_zone`, passed
as ``extra`` zones: the ``decentralised`` formulation does), since the local scenario cannot
see an outside teammate's next position.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from scp_dzone.errors import SettingsError
from scp_dzone.maths.sensing.trace import posterior_covariance
from scp_dzone.problem.risk_model import RiskModel
from scp_dzone.problem.step import StepState
from scp_dzone.scenario import CommZone, Robots, Scenario, SensingZone

__all__ = [
    "HALF_PLANE_L",
    "Outside",
    "comm_bound",
    "displacement_bound",
    "far_zone",
    "fold_prior",
    "half_plane_zone",
    "local_scenario",
    "local_state",
    "shape_key",
    "sliced_zone",
]


@dataclass(frozen=True, kw_only=True)
class Outside:
    """What a group knows of one teammate outside it.

    Parameters
    ----------
    index : int
        The teammate's index in the team.
    position : ndarray (2,) or None
        x̃_k, its last known position (None: unknown; its comm bound is then c_max).
    planned : ndarray (2,) or None
        x̂_k, its last broadcast planned position at t + 1, where its information is folded
        into the prior (None: nothing folded).
    staleness : int
        s_k ≥ 0, the steps since ``position`` was broadcast (0: it is the position now).
    sensing : bool
        Whether it has a working sensor (False: it adds no information).
    """

    index: int
    position: np.ndarray | None = None
    planned: np.ndarray | None = None
    staleness: int = 0
    sensing: bool = True

    def __post_init__(self) -> None:
        for name in ("position", "planned"):
            v = getattr(self, name)
            if v is not None:
                v = np.asarray(v, dtype=float).reshape(2)
                object.__setattr__(self, name, v)
        if isinstance(self.staleness, bool) or int(self.staleness) != self.staleness:
            raise SettingsError("staleness", self.staleness, "must be an integer >= 0")
        if self.staleness < 0:
            raise SettingsError("staleness", self.staleness, "must be an integer >= 0")


def displacement_bound(scenario: Scenario) -> float | None:
    """r = max ‖x_{t+1} − x_t‖ over the box ‖u‖∞ ≤ u_max: √2·u_max·‖Λ‖₂ for Φ = I.

    None when Φ ≠ I (the displacement then depends on the position; callers use c_max,
    which bounds c* always)."""
    dyn = scenario.dynamics
    if not np.array_equal(dyn.Phi, np.eye(2)):
        return None
    # ‖Λ‖₂ = √λ_max(ΛᵀΛ), written out for the 2×2 case (called once per group and step).
    G = dyn.Lambda.T @ dyn.Lambda
    half_trace, det = 0.5 * (G[0, 0] + G[1, 1]), G[0, 0] * G[1, 1] - G[0, 1] * G[1, 0]
    lam = half_trace + math.sqrt(max(half_trace * half_trace - det, 0.0))
    return math.sqrt(2.0) * scenario.robots.u_max * math.sqrt(lam)


def far_zone(
    mean: np.ndarray,
    cov: np.ndarray,
    radius: float,
    eps: np.ndarray,
    x: np.ndarray,
    reach: float,
    risk_model: RiskModel,
) -> bool:
    """Whether the zone's row holds at every point within ``reach`` of every position ``x``.

    For y with ‖y − x_i‖ ≤ reach and a = (μ − y)/‖μ − y‖ the row's margin is
    aᵀ(μ − y) − ρ − k(ε_i)·√(aᵀΣa) ≥ ‖μ − x_i‖ − reach − ρ − k(ε_i)·σ, with σ = √λ_max(Σ)
    for k ≥ 0 (√λ_min for k < 0); the zone is far when that bound is ≥ 0 for every i.

    Parameters
    ----------
    mean, cov, radius
        The zone's μ (2,), Σ (2, 2) and radius ρ.
    eps : ndarray (M_S,)
        ε per position.
    x : ndarray (M_S, 2)
    reach : float
        r ≥ 0, how far a position can move.
    risk_model : RiskModel
        k(ε) of the rows that would be left out.
    """
    k = np.asarray(risk_model.quantile(np.asarray(eps, dtype=float)), dtype=float)
    lam = np.linalg.eigvalsh(np.asarray(cov, dtype=float))
    sigma = np.where(k >= 0, math.sqrt(lam[-1]), math.sqrt(max(lam[0], 0.0)))
    d = np.linalg.norm(np.asarray(mean) - np.asarray(x, dtype=float), axis=-1)
    return bool(np.all(d - reach - radius - k * sigma >= 0.0))


def comm_bound(scenario: Scenario, x: np.ndarray, outside: Sequence[Outside]) -> float:
    """c̄ ≥ min(max_{k∉S} ‖x_i' − x_k'‖, c_max) for every member i and every move of every
    outside teammate within its box (module docstring, 3).

    Parameters
    ----------
    x : ndarray (M_S, 2)
        The members' positions now.
    outside : sequence of Outside

    Returns
    -------
    float
        c̄ = min(c_max, max_{i∈S, k∉S} ‖x_i − x̃_k‖ + r + r·(1 + s_k)); c_max for an unknown
        teammate or Φ ≠ I.
    """
    c_max = scenario.robots.comm_range
    c_max = math.inf if c_max is None else float(c_max)
    r = displacement_bound(scenario)
    worst = 0.0
    for k in outside:
        if k.position is None or r is None:
            worst = math.inf
            break
        d = np.linalg.norm(np.asarray(x, dtype=float) - k.position, axis=-1).max()
        worst = max(worst, float(d) + r + r * (1 + k.staleness))
    bound = min(worst, c_max)
    if not math.isfinite(bound):
        raise SettingsError(
            "comm_range", c_max, "must be finite for a group with an unknown outside teammate"
        )
    return bound


#: The distance L of a half-plane zone's centre (:func:`half_plane_zone`): large enough that
#: the disk's boundary is the line to R²/(2L) (2.5e-8 m at R = 0.7 m, below the engine's
#: feasibility tolerance), small enough that the row's right-hand side aᵀμ − ρ, a difference
#: of two numbers of size L, keeps 1e-9 m.
HALF_PLANE_L = 1e7


def half_plane_zone(normal: np.ndarray, point: np.ndarray, reach: float, m: int) -> SensingZone:
    """A sensing zone whose outside, within ``reach`` of ``point``, lies in the half-plane
    nᵀ(x − point) ≥ 0 (n = ``normal``, a unit vector).

    The zone is the disk of radius ρ = L + R²/(2L) about μ = point − L·n, with R = ``reach``
    and L = :data:`HALF_PLANE_L`, of zero covariance weight (Σ = 1e-12·I, ε = ½: γ = 0). For
    ‖x − point‖ ≤ R, ‖x − μ‖² = L² + 2L·nᵀ(x − point) + ‖x − point‖², so ‖x − μ‖ ≥ ρ
    implies nᵀ(x − point) ≥ 0. The base's restriction of the zone (a tangent half-space at
    the iterate) implies ‖x − μ‖ ≥ ρ. A planner keeps ``min_separation`` d between robots i
    and k that cannot see each other's next position this way: robot i keeps
    aᵀ(x_i − m) ≥ d/2 and robot k keeps −aᵀ(x_k − m) ≥ d/2, with m the midpoint and
    a = (x_i − x_k)/‖x_i − x_k‖ of the positions now (``point`` = m + (d/2)·a for robot i),
    so aᵀ(x_i − x_k) ≥ d and ‖x_i − x_k‖ ≥ d.

    Parameters
    ----------
    normal : ndarray (2,)
    point : ndarray (2,)
    reach : float
        R: how far from ``point`` the positions of interest lie.
    m : int
        M_S, the group's size (the length of ε).
    """
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n)
    L = HALF_PLANE_L
    return SensingZone(
        mean=np.asarray(point, dtype=float) - L * n,
        cov=1e-12 * np.eye(2),
        radius=L + reach * reach / (2.0 * L),
        eps=np.full(m, 0.5),
    )


def _far_mask(zones, radii, idx, x, reach, risk_model) -> np.ndarray:
    """:func:`far_zone` for every zone at once (Z,)."""
    mu = np.stack([z.mean for z in zones])
    S = np.stack([z.cov for z in zones])
    eps = np.stack([np.asarray(z.eps)[idx] for z in zones])  # (Z, M_S)
    k = np.asarray(risk_model.quantile(eps), dtype=float).reshape(eps.shape)
    half, det = 0.5 * (S[:, 0, 0] + S[:, 1, 1]), S[:, 0, 0] * S[:, 1, 1] - S[:, 0, 1] ** 2
    root = np.sqrt(np.maximum(half * half - det, 0.0))
    lo, hi = np.sqrt(np.maximum(half - root, 0.0)), np.sqrt(half + root)
    sigma = np.where(k >= 0, hi[:, None], lo[:, None])
    d = np.linalg.norm(mu[:, None, :] - x[None], axis=-1)  # (Z, M_S)
    return np.all(d - reach - radii[:, None] - k * sigma >= 0.0, axis=1)


def _checked_members(scenario: Scenario, members: Sequence[int]) -> np.ndarray:
    idx = np.asarray(members, dtype=int).reshape(-1)
    if idx.size == 0 or len(set(idx.tolist())) != idx.size:
        raise SettingsError(
            "members", list(members), "must be distinct robot indices, at least one"
        )
    if idx.min() < 0 or idx.max() >= scenario.M:
        raise SettingsError("members", idx.tolist(), f"must lie in 0 … {scenario.M - 1}")
    return idx


def sliced_zone(zone: SensingZone | CommZone, idx: np.ndarray) -> SensingZone | CommZone:
    """The zone with its per-robot ε sliced to the robots ``idx`` of a group."""
    return dataclasses.replace(zone, eps=np.asarray(zone.eps)[idx])


def _sensing_copy(zone: CommZone, radius: float, idx: np.ndarray) -> SensingZone:
    """The comm zone as a sensing zone of radius ``radius``: same source and ε."""
    return SensingZone(
        mean=zone.mean,
        cov=zone.cov,
        radius=float(radius),
        eps=np.asarray(zone.eps)[idx],
        distribution=zone.distribution,
        dof=zone.dof,
        weights=zone.weights,
        means=zone.means,
        covs=zone.covs,
    )


def local_scenario(
    scenario: Scenario,
    members: Sequence[int],
    outside: Sequence[Outside],
    *,
    x: np.ndarray,
    sensing: bool = True,
    prune: RiskModel | None = None,
    prune_steps: int = 1,
    extra: Sequence[SensingZone] = (),
) -> Scenario:
    """The scenario a group S plans on (module docstring, 1 and 3).

    Parameters
    ----------
    scenario : Scenario
        The team's.
    members : sequence of int
        The robots of S, in the order of the local scenario's robots.
    outside : sequence of Outside
        Every teammate not in S (empty: S is the whole team, and the scenario is only
        reordered).
    x : ndarray (M_S, 2) or (M, 2)
        The members' positions now (or the team's, from which the members' are taken); the
        local robots start there.
    sensing : bool
        Whether the group's objective weighs the trace (False: the effort only, w1 = 0; for
        a group without a working sensor).
    prune : RiskModel, optional
        Leave out every sensing zone (and sensing copy) that is far from every member for
        rows with this risk model's k(ε) (:func:`far_zone`, reach r of
        :func:`displacement_bound`; nothing is left out when Φ ≠ I). Only for a base whose
        ε per zone does not depend on the other zones (no budget split).
    prune_steps : int
        The reach is ``prune_steps``·r: the stages of a horizon formulation's plan (the
        executed first stage needs 1).
    extra : sequence of SensingZone
        More sensing zones for the group, with ε of shape (M_S,), after the copies (e.g.
        the half-planes of :func:`half_plane_zone`).

    Returns
    -------
    Scenario
        Robots of S; every sensing zone with ε sliced to S; then, when teammates are
        outside, one sensing copy per comm zone with radius δ·c̄ (:func:`comm_bound`); and,
        for M_S ≥ 2, the comm zones with ε sliced. The same shape for every group of the
        same size (:func:`shape_key`).
    """
    idx = _checked_members(scenario, members)
    x = np.asarray(x, dtype=float)
    x_s = x[idx] if x.shape[0] == scenario.M and x.shape[0] != idx.size else x
    if x_s.shape != (idx.size, 2):
        raise SettingsError("x", f"array of shape {x.shape}", f"must have shape ({idx.size}, 2)")
    rb = scenario.robots
    robots = Robots(
        start=x_s.copy(),
        u_max=rb.u_max,
        comm_range=rb.comm_range,
        min_separation=rb.min_separation,
        workspace=rb.workspace,
    )
    sens = list(scenario.sensing_zones)
    radii = [z.radius for z in sens]
    if outside and scenario.comm_zones:
        c_bar = comm_bound(scenario, x_s, outside)
        sens += list(scenario.comm_zones)
        radii += [z.delta * c_bar for z in scenario.comm_zones]
    reach = None if prune is None else displacement_bound(scenario)
    if reach is not None:
        reach *= prune_steps
    keep = np.ones(len(sens), dtype=bool)
    if reach is not None and sens:
        keep = ~_far_mask(sens, np.array(radii), idx, x_s, reach, prune)
    n_own = len(scenario.sensing_zones)
    zones = [
        sliced_zone(z, idx) if k < n_own else _sensing_copy(z, radii[k], idx)
        for k, z in enumerate(sens)
        if keep[k]
    ]
    for z in extra:
        if reach is None or not far_zone(z.mean, z.cov, z.radius, z.eps, x_s, reach, prune):
            zones.append(z)
    comm = [sliced_zone(z, idx) for z in scenario.comm_zones] if idx.size > 1 else []
    weights = scenario.weights if sensing else dataclasses.replace(scenario.weights, trace=0.0)
    return scenario.replace(
        robots=robots, sensing_zones=tuple(zones), comm_zones=tuple(comm), weights=weights
    )


def shape_key(local: Scenario) -> tuple:
    """What fixes a local scenario's convex model: its shape and whether it weighs the trace
    (every other value of a group's scenario is the team's or enters as a parameter)."""
    return (*local.shape, local.weights.trace == 0.0)


def fold_prior(
    scenario: Scenario, z_hat: np.ndarray, P_prior: np.ndarray, outside: Sequence[Outside]
) -> np.ndarray:
    """P⁻' = ((P⁻)⁻¹ + Σ_k I_k(x̂_k))⁻¹ over the outside teammates with a sensor and a
    broadcast plan (eq. cov_inv_update, additive over robots): (N, 2, 2)."""
    pts = [k.planned for k in outside if k.sensing and k.planned is not None]
    if not pts:
        return np.asarray(P_prior, dtype=float)
    return posterior_covariance(np.stack(pts), z_hat, P_prior, scenario.sensor)


def local_state(
    scenario: Scenario, state: StepState, members: Sequence[int], outside: Sequence[Outside]
) -> StepState:
    """The group's step state: the members' positions, the team's estimates, and the prior
    with the outside teammates' information folded in (:func:`fold_prior`).

    The group's Tr(P_{t+1}) at its positions x_S' is then the team's at (x_S', x̂): exact for
    the first stage; a later stage of a horizon formulation carries the outside information of
    the first stage only."""
    idx = _checked_members(scenario, members)
    P_prior = fold_prior(scenario, state.z_hat, state.P_prior, outside)
    return StepState(x=state.x[idx], z_hat=state.z_hat, P=state.P, P_prior=P_prior)
