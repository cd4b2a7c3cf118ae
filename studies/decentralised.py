"""Study ``decentralised``: the team planned centrally against every robot planning alone.

Each cell is one closed-loop run of a variant (``paper-baseline``, the centralised plan, or
``decentralised`` with a scheme and a number of sweeps) on a scenario: a built-in, or a
random team ``team-M`` of M robots and M targets at one density (:func:`team_scenario`: per
three robots 36 m² of field, three targets, two sensing zones and one comm zone). Per cell
(:func:`decentralised_row`): the mean trace, the executed robot-steps whose exact risk
exceeds ε in some zone (``violations``, with the results' tolerance), the steps a robot's own
problem started infeasible (``elastic_steps``), the median ms per step for the team (steps
from the second on: the first builds the models) and per robot (the team's divided by M),
and the run's wall time.

:func:`reduce_decentralised` gives three tables: per scenario and variant the trace gap to
the centralised run of the same scenario and seed; per variant the growth exponents b of
ms ∝ M^b over the random teams, for the team and per robot (least squares in log–log), with
the per-robot ratio of M = 48 to M = 6; and the goals table (the targets the study was
built to check).

The centralised plan of a team larger than ``central_max`` robots (default 24) is not run:
at M = 48 its convex model has 48·47·16 comm rows and cvxpy's canonicalisation asks for some
40 GiB. ``decentralised`` with ``workers = 2`` runs its Jacobi rounds on a pool of two worker
processes (variant ``…:workers=2``) when the cells run in one process (``--jobs 1``); in a
worker of the study's pool it runs them in that worker.

Axes: ``scenario``, ``variant`` (a variant text, :mod:`~scp_dzone.studies.variants`),
``steps``, ``seed`` (noise, and the draw of a random team), ``central_max``. The full grid is
the 9 built-ins and the teams of 3, 6, 12, 24 and 48 robots × 7 variants (and the pool at
every team size), 60 steps; the quick one ``paper-mixed`` and ``team-6`` × 3 variants, 4
steps.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np
import pandas as pd

from scp_dzone import Scenario, load_scenario, parse_scenario, simulate
from scp_dzone.errors import SettingsError
from scp_dzone.loop.planner import escape_control
from scp_dzone.reporting.result import RISK_TOL

from .performance import growth_exponent
from .study import Axes, Cell, Study, check_integers, product_cells
from .variants import parse_variant

__all__ = [
    "BUILTIN_SCENARIOS",
    "CENTRALISED",
    "STUDY",
    "TEAM_SIZES",
    "VARIANTS",
    "decentralised_row",
    "reduce_decentralised",
    "team_scenario",
]

#: The built-ins the trace gap is taken on.
BUILTIN_SCENARIOS = (
    "paper-sensing-1",
    "paper-sensing-2",
    "paper-sensing-3",
    "paper-comm-1",
    "paper-comm-2",
    "paper-comm-3",
    "paper-mixed",
    "followup-exp1",
    "followup-exp3",
)
#: Random teams of M = N robots and targets.
TEAM_SIZES = (3, 6, 12, 24, 48)
#: The centralised plan every gap is taken against.
CENTRALISED = "paper-baseline"
#: Jacobi and Gauss–Seidel with 1–3 sweeps.
VARIANTS = tuple(
    f"decentralised:scheme={scheme}:sweeps={k}"
    for scheme in ("jacobi", "gauss-seidel")
    for k in (1, 2, 3)
)
#: The Jacobi round on two worker processes.
POOL = "decentralised:scheme=jacobi:sweeps=1:workers=2"
TEAM = "team-"


def team_scenario(M: int, N: int | None = None, seed: int = 0, steps: int = 60) -> Scenario:
    """M robots and N (default M) targets at one density: per three robots 36 m² of field,
    three targets, two sensing zones and one comm zone.

    The field is a square of side 6·√(M/3) m; zone means are drawn 2.5 m apart where the
    field allows; targets start uniformly and move at 0.05 m/s in random directions; every
    robot starts outside every zone's deterministic margin (the paper's rows) and at least
    0.3 m from the others. Same ``seed``, same team.
    """
    rng = np.random.default_rng([M, seed])
    N = M if N is None else N
    half = 3.0 * np.sqrt(M / 3.0)
    n_s, n_c = max(1, round(2 * M / 3)), round(M / 3) if M > 1 else 0
    means: list[np.ndarray] = []
    while len(means) < n_s + n_c:
        m = rng.uniform(-half + 0.8, half - 0.8, 2)
        # far apart where the field allows (a 2 % chance of any point ends the search)
        if all(np.linalg.norm(m - p) >= 2.5 for p in means) or rng.random() < 0.02:
            means.append(m)
    sensing = [
        {
            "mean": means[k].tolist(),
            "cov": [[0.04, 0.01], [0.01, 0.05]] if k % 2 else [[0.05, 0.0], [0.0, 0.05]],
            "radius": float(rng.uniform(0.5, 0.8)),
            "eps": 0.2,
        }
        for k in range(n_s)
    ]
    comm = [
        {"mean": m.tolist(), "cov": [[0.01, 0.0], [0.0, 0.01]], "delta": 0.6, "eps": 0.3}
        for m in means[n_s:]
    ]
    angles = rng.uniform(0, 2 * np.pi, N)
    targets = [
        {
            "start": rng.uniform(-half + 0.5, half - 0.5, 2).tolist(),
            "motion": "constant-velocity",
            "velocity": (0.05 * np.array([np.cos(a), np.sin(a)])).tolist(),
        }
        for a in angles
    ]
    data = {
        "name": f"{TEAM}{M}",
        "dt": 0.75,
        "steps": steps,
        "robots": {"start": np.zeros((M, 2)).tolist(), "u_max": 0.3, "comm_range": 1.2},
        "targets": targets,
        "sensing_zones": sensing,
        "comm_zones": comm,
    }
    sc = parse_scenario(data)
    x = rng.uniform(-half, half, (M, 2))
    for _ in range(1000):
        gap = np.linalg.norm(x[:, None] - x[None], axis=-1) + 1e3 * np.eye(M)
        bad = escape_control(sc, x)[1] | (gap.min(axis=1) < 0.3)
        if not bad.any():
            break
        x[bad] = rng.uniform(-half, half, (int(bad.sum()), 2))
    data["robots"]["start"] = x.tolist()
    return parse_scenario(data)


def _team_size(name: str) -> int | None:
    if not name.startswith(TEAM):
        return None
    tail = name[len(TEAM) :]
    if not tail.isdigit() or int(tail) < 1:
        raise SettingsError("--set scenario", name, "a random team is team-M with M >= 1")
    return int(tail)


def scenario_of(cell: Cell) -> Scenario:
    """The cell's scenario: a built-in (or file), or the random team ``team-M``."""
    M = _team_size(cell["scenario"])
    if M is None:
        return load_scenario(cell["scenario"])
    return team_scenario(M, seed=cell["seed"], steps=cell["steps"])


def _axes(quick: bool) -> Axes:
    if quick:
        return {
            "scenario": ("paper-mixed", f"{TEAM}6"),
            "variant": (CENTRALISED, VARIANTS[0], VARIANTS[4]),
            "steps": (4,),
            "seed": (0,),
            "central_max": (24,),
        }
    return {
        "scenario": (*BUILTIN_SCENARIOS, *(f"{TEAM}{M}" for M in TEAM_SIZES)),
        "variant": (CENTRALISED, *VARIANTS, POOL),
        "steps": (60,),
        "seed": (0,),
        "central_max": (24,),
    }


def _expand(axes: Axes) -> list[Cell]:
    """The product, less the centralised runs of teams above ``central_max`` and the pool on
    the built-ins (their teams of three are too small to share)."""
    out = []
    for cell in product_cells(axes):
        M = _team_size(cell["scenario"])
        if cell["variant"] == CENTRALISED and M is not None and M > cell["central_max"]:
            continue
        if cell["variant"] == POOL and M is None:
            continue
        out.append(cell)
    return out


def _check(cell: Cell) -> None:
    if _team_size(cell["scenario"]) is None:
        load_scenario(cell["scenario"])
    parse_variant(cell["variant"], field_name="--set variant")
    check_integers(cell, {"steps": 2, "seed": 0, "central_max": 1})


def decentralised_row(run, wall_s: float) -> dict:
    """The metrics of one run (module docstring)."""
    sc = run.scenario
    risk = run.risk[run.risk["step"] > 0]
    over = risk[risk["probability"] > risk["eps"] + RISK_TOL]
    st = run.steps[run.steps["step"] > 1]  # step 1 builds the models
    team_ms = float(st["solve_ms"].median())
    return {
        "M": sc.M,
        "N": sc.N,
        "mean_trace": run.mean_trace,
        "violations": len(over[["step", "robot"]].drop_duplicates()),
        "elastic_steps": int((run.steps["status"] == "elastic").sum()),
        "fallbacks": int(sum(run.fallbacks.values())),
        "team_ms": team_ms,
        "robot_ms": team_ms / sc.M,
        "run_s": wall_s,
    }


def run_decentralised_cell(cell: Cell) -> pd.DataFrame:
    """One closed loop of the cell's variant on its scenario."""
    variant = parse_variant(cell["variant"], field_name="--set variant")
    sc = scenario_of(cell)
    t0 = time.perf_counter()
    run = simulate(
        sc, variant.formulation, steps=cell["steps"], seed=cell["seed"], **variant.settings
    )
    return pd.DataFrame([decentralised_row(run, time.perf_counter() - t0)])


def _gaps(df: pd.DataFrame) -> pd.DataFrame:
    keys = ["scenario", "seed", "steps"]
    central = df[df["variant"] == CENTRALISED][[*keys, "mean_trace"]]
    central = central.rename(columns={"mean_trace": "central_trace"})
    out = df.merge(central, on=keys, how="left")
    out["trace_gap"] = out["mean_trace"] / out["central_trace"] - 1.0
    return out


def reduce_decentralised(frames: Sequence[pd.DataFrame]) -> dict[str, pd.DataFrame]:
    """Per scenario and variant, the growth in M per variant, and the goals' figures."""
    df = _gaps(pd.concat(frames, ignore_index=True))
    order = {v: i for i, v in enumerate((CENTRALISED, *VARIANTS, POOL))}
    for v in pd.unique(df["variant"]):
        order.setdefault(v, len(order))
    cols = [
        "scenario",
        "variant",
        "M",
        "N",
        "mean_trace",
        "trace_gap",
        "violations",
        "elastic_steps",
        "fallbacks",
        "team_ms",
        "robot_ms",
        "run_s",
    ]
    main = (
        df.assign(rank=df["variant"].map(order))
        .sort_values(["M", "scenario", "rank"])[cols]
        .reset_index(drop=True)
    )
    teams = df[df["scenario"].str.startswith(TEAM)]
    growth = []
    for v, g in teams.groupby("variant", sort=False):
        g = g.groupby("M")[["team_ms", "robot_ms"]].median()
        size = g.index.to_numpy()
        ratio = g.loc[48, "robot_ms"] / g.loc[6, "robot_ms"] if {6, 48} <= set(size) else np.nan
        growth.append(
            {
                "variant": v,
                "sizes": len(size),
                "exponent_team_ms": growth_exponent(size, g["team_ms"]),
                "exponent_robot_ms": growth_exponent(size, g["robot_ms"]),
                "robot_ms_48_over_6": ratio,
            }
        )
    growth_t = pd.DataFrame(
        growth,
        columns=["variant", "sizes", "exponent_team_ms", "exponent_robot_ms", "robot_ms_48_over_6"],
    )
    if len(growth_t):
        growth_t = (
            growth_t.assign(rank=growth_t["variant"].map(order))
            .sort_values("rank")
            .drop(columns="rank")
            .reset_index(drop=True)
        )
    return {"decentralised": main, "growth in M": growth_t, "goals": _goals(df, growth_t)}


def _goals(df: pd.DataFrame, growth: pd.DataFrame) -> pd.DataFrame:
    builtin = df[~df["scenario"].str.startswith(TEAM) & (df["variant"] != CENTRALISED)]
    mean_gap = builtin.groupby("variant")["trace_gap"].mean()
    best = mean_gap.idxmin() if len(mean_gap) and mean_gap.notna().any() else None
    rows = [
        {
            "measure": "mean trace gap, best decentralised setting vs centralised, built-ins",
            "value": np.nan if best is None else float(mean_gap[best]),
            "goal": "<= 0.05",
            "note": "" if best is None else best,
        },
        {
            "measure": "exact-risk violations (robot-steps), decentralised, every cell",
            "value": float(df.loc[df["variant"] != CENTRALISED, "violations"].sum()),
            "goal": "0",
            "note": f"{int((df['variant'] != CENTRALISED).sum())} runs",
        },
    ]
    if len(growth):
        g = growth.set_index("variant")["robot_ms_48_over_6"].drop(CENTRALISED, errors="ignore")
        if g.notna().any():
            rows.append(
                {
                    "measure": "per-robot ms per step, M = N = 48 over 6, decentralised",
                    "value": float(g.max()),
                    "goal": "<= 8",
                    "note": f"largest over the variants ({g.idxmax()})",
                }
            )
    t48 = df[df["scenario"] == f"{TEAM}48"].set_index("variant")
    if len(t48):
        pool = t48["team_ms"].get(POOL, np.nan)
        central = t48["team_ms"].get(CENTRALISED, np.nan)
        rows.append(
            {
                "measure": "team ms per step, M = N = 48, decentralised (2 workers) / centralised",
                "value": float(pool / central) if np.isfinite(central) else np.nan,
                "goal": "<= 0.5",
                "note": f"decentralised (2 workers) {pool:.0f} ms; centralised "
                + (
                    "not run (above central_max)"
                    if not np.isfinite(central)
                    else f"{central:.0f} ms"
                ),
            }
        )
        runs = t48.drop(index=CENTRALISED, errors="ignore")
        rows.append(
            {
                "measure": "team closed loop M = N = 48: wall time of the run, s",
                "value": float(runs["run_s"].min()),
                "goal": "runs on 2 cores",
                "note": f"{int(t48['steps'].iloc[0])} steps, fastest: {runs['run_s'].idxmin()}",
            }
        )
    return pd.DataFrame(rows, columns=["measure", "value", "goal", "note"])


STUDY = Study(
    name="decentralised",
    description="centralised against decentralised planning: trace gap, exact risk, ms in M",
    axes=_axes,
    run_cell=run_decentralised_cell,
    reduce=reduce_decentralised,
    expand=_expand,
    check=_check,
    aliases={"formulation": "variant"},
    wall_clock=("team_ms", "robot_ms", "run_s"),
)
