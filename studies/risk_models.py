"""Study ``risk-models``: which risk models keep their promise under which truth, at what cost.

Each cell is one closed-loop run of a risk model (:data:`FORMULATIONS`, variant texts: the paper's
Gaussian quantile, the exact integral, Cantelli's distribution-free bound, the Bonferroni joint
promise with an equal or an iterative split, and ``risk-neutral``) on a sensing, a comm or the mixed
built-in with every zone's ε set to the cell's ``eps``, while the zones' TRUE sources follow the
cell's ``truth`` (:data:`TRUTHS`): the Gaussian the planner assumes, a Student-t with ν = 3 or a
two-component Gaussian mixture, both of the same mean and covariance, so the planner sees exactly
the same problem. The sources are drawn afresh at every step (``danger = "observe"``, ``source =
"per-step"``), so each robot-step is an independent trial of the exact risk under the truth.

Per cell (:func:`risk_models_row`) over the executed steps: the largest exact risk over the ε the
formulation enforces (``max_p_over_eps``; > 1 breaks its promise; for a joint per-robot promise the
union risk over ε_i) and over the scenario's ε, the largest union risk of a robot over its zones,
the robot-steps inside a true zone, mean trace and fallbacks. :func:`reduce_risk_models` pools the
draws per scenario × truth × ε × formulation: whether the promise was kept on every step, the
failure frequency per robot-step with its Clopper–Pearson 95 % interval, and the trace against the
paper's formulation's in the same cell.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np
import pandas as pd

from scp_dzone import Scenario, load_scenario, parse_scenario, simulate
from scp_dzone.errors import SettingsError, UnknownNameError
from scp_dzone.reporting.result import RISK_TOL

from .metrics import clopper_pearson, scenario_hash, with_zone_uncertainty
from .study import Axes, Cell, Study, check_integers
from .variants import parse_variant

__all__ = [
    "FORMULATIONS",
    "STUDY",
    "TRUTHS",
    "reduce_risk_models",
    "risk_models_row",
    "with_truth",
]

#: The risk models compared, as variant texts (:mod:`~scp_dzone.studies.variants`), in
#: table order; ``--set formulation=…`` takes any registered formulation with settings.
FORMULATIONS = (
    "paper-baseline",
    "exact-integral",
    "cantelli",
    "bonferroni",
    "bonferroni:allocation=iterative",
    "risk-neutral",
)
#: The true source distributions, each of the zone's mean and covariance.
TRUTHS = ("gaussian", "student-t", "mixture")
#: Degrees of freedom of the heavy-tailed truth.
DOF = 3.0
#: The mixture's components sit at μ ± d·v along the principal axis v, d² = this share of
#: the largest eigenvalue; each component's covariance Σ − d²vvᵀ keeps the moments.
MIXTURE_SPREAD = 0.8


def _axes(quick: bool) -> Axes:
    return {
        "scenario": ("paper-sensing-1", "paper-comm-1", "paper-mixed"),
        "formulation": FORMULATIONS,
        "truth": TRUTHS,
        "eps": (0.05,) if quick else (0.01, 0.05, 0.3),
        "steps": (10,) if quick else (30,),
        "seed": (0,),
        "source_seed": (0,) if quick else tuple(range(10)),
    }


def _check(cell: Cell) -> None:
    load_scenario(cell["scenario"])
    parse_variant(cell["formulation"])
    if cell["truth"] not in TRUTHS:
        raise UnknownNameError("truth", cell["truth"], list(TRUTHS))
    if not 0 < cell["eps"] < 1:
        raise SettingsError("--set eps", cell["eps"], "must lie in the open interval (0, 1)")
    check_integers(cell, {"steps": 1, "seed": 0, "source_seed": 0})


def _truth_of(zone: dict, truth: str) -> dict:
    """A zone table with its true source distribution (same mean and covariance)."""
    if truth == "student-t":
        return {**zone, "distribution": "student-t", "dof": DOF}
    if truth == "mixture":
        mu, cov = np.asarray(zone["mean"], float), np.asarray(zone["cov"], float)
        lam, vec = np.linalg.eigh(cov)
        d = np.sqrt(MIXTURE_SPREAD * lam[-1]) * vec[:, -1]
        part = (cov - np.outer(d, d)).tolist()
        means = [(mu + d).tolist(), (mu - d).tolist()]
        mixture = {"weights": [0.5, 0.5], "means": means, "covs": [part, part]}
        return {**zone, "distribution": "mixture", **mixture}
    return zone


def with_truth(scenario: Scenario, truth: str) -> Scenario:
    """The scenario with every zone's true source ``truth`` (validated by the schema)."""
    d = scenario.to_dict()
    for key in ("sensing_zones", "comm_zones"):
        if key in d:
            d[key] = [_truth_of(z, truth) for z in d[key]]
    return parse_scenario(d, name=scenario.name)


def risk_models_row(run) -> dict:
    """The metrics of one run (module docstring).

    A joint promise (``eps_any`` set, e.g. ``bonferroni``) is judged by the union risk of
    each robot against its ε_i, as the formulation states it; its per-zone shares are the
    means, not the promise. A per-zone promise is judged zone by zone.
    """
    risk = run.risk[run.risk["step"] > 0]
    rob = run.robots[run.robots["step"] > 0]
    inside = [c for c in rob.columns if c.startswith("inside_")]
    joint = bool(risk["eps_any"].notna().all()) if len(risk) else False
    if joint:
        per = risk.drop_duplicates(["step", "robot"])
        p, eps = per["p_any"], per["eps_any"]
    else:
        p, eps = risk["probability"], risk["eps"]
    ratio, over = p / eps, p > eps + RISK_TOL
    return {
        "scenario_hash": scenario_hash(run.scenario),
        "promise": "joint" if joint else "per zone",
        "max_p_over_eps": float(ratio.max()),
        "max_p_over_eps_scenario": float((risk["probability"] / risk["eps_scenario"]).max()),
        "broken_steps": int(over.sum()),
        "max_p_any": float(risk["p_any"].max()),
        "robot_steps": len(rob),
        "hits": int(rob[inside].any(axis=1).sum()) if inside else 0,
        "mean_trace": run.mean_trace,
        "fallbacks": int(sum(run.fallbacks.values())),
    }


def run_risk_models_cell(cell: Cell) -> pd.DataFrame:
    """One run of a variant under a truth, sources drawn afresh every step."""
    sc = with_zone_uncertainty(load_scenario(cell["scenario"]), eps=cell["eps"])
    sim = replace(sc.simulation, danger="observe", source="per-step")
    sc = with_truth(sc.replace(simulation=sim), cell["truth"])
    variant = parse_variant(cell["formulation"])
    run = simulate(
        sc,
        variant.formulation,
        steps=cell["steps"],
        seed=cell["seed"],
        source_seed=cell["source_seed"],
        **variant.settings,
    )
    return pd.DataFrame([risk_models_row(run)])


#: Columns of the ``risk-models`` table, in order.
TABLE_COLUMNS = (
    "scenario",
    "truth",
    "eps",
    "formulation",
    "promise",
    "kept",
    "max_p_over_eps",
    "max_p_over_eps_scenario",
    "max_p_any",
    "frequency",
    "ci_low",
    "ci_high",
    "mean_trace",
    "trace_vs_paper",
    "fallbacks",
)


def reduce_risk_models(frames: Sequence[pd.DataFrame]) -> dict[str, pd.DataFrame]:
    """One row per scenario × truth × ε × formulation (draws pooled), and the verdicts.

    ``risk-models``: ``kept`` (no executed step over the enforced ε, to the engine's
    tolerance), the largest exact risk over the enforced and over the scenario's ε, the
    largest union risk, the failure ``frequency`` per robot-step with ``ci_low``/``ci_high``,
    ``mean_trace`` and ``trace_vs_paper`` (over ``paper-baseline``'s in the same scenario,
    truth and ε). ``promise-kept``: per formulation and truth, in how many of its cells the
    promise held.
    """
    df = pd.concat(frames, ignore_index=True)
    keys = ["scenario", "truth", "eps", "formulation"]
    t = (
        df.groupby(keys, sort=False)
        .agg(
            promise=("promise", "first"),
            max_p_over_eps=("max_p_over_eps", "max"),
            max_p_over_eps_scenario=("max_p_over_eps_scenario", "max"),
            broken=("broken_steps", "sum"),
            max_p_any=("max_p_any", "max"),
            robot_steps=("robot_steps", "sum"),
            hits=("hits", "sum"),
            mean_trace=("mean_trace", "mean"),
            fallbacks=("fallbacks", "sum"),
        )
        .reset_index()
    )
    t["kept"] = t["broken"] == 0
    t["frequency"] = t["hits"] / t["robot_steps"]
    t["ci_low"], t["ci_high"] = clopper_pearson(t["hits"], t["robot_steps"])
    paper = t[t["formulation"] == "paper-baseline"].set_index(keys[:3])["mean_trace"]
    t["trace_vs_paper"] = (
        t["mean_trace"] / paper.reindex(pd.MultiIndex.from_frame(t[keys[:3]])).to_numpy()
    )
    # The compared models in their order, then other variants in the grid's order.
    order = {v: i for i, v in enumerate(dict.fromkeys([*FORMULATIONS, *t["formulation"]]))}
    t = t.assign(rank=t["formulation"].map(order)).sort_values([*keys[:3], "rank"])
    table = t[list(TABLE_COLUMNS)].reset_index(drop=True)
    kept = (
        table.groupby(["formulation", "truth"], sort=False)["kept"]
        .agg(lambda k: f"{int(k.sum())}/{len(k)}")
        .unstack("truth")
        .reindex(index=list(dict.fromkeys(table["formulation"])))
        .reset_index()
    )
    return {"risk-models": table, "promise-kept": kept}


STUDY = Study(
    name="risk-models",
    description="risk models under Gaussian, heavy-tailed and bimodal truths: promise and cost",
    axes=_axes,
    run_cell=run_risk_models_cell,
    reduce=reduce_risk_models,
    choices={"truth": TRUTHS},
    check=_check,
)
