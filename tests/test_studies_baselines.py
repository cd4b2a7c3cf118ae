"""The paper's claims that need the baselines ``risk-neutral`` and ``deterministic``.

They run for real once both formulations are registered; until then every test here is an
expected failure (strict: a pass without them would be a bug in this file).
"""

from __future__ import annotations

import pytest
from scp_dzone.studies.compare import FORMULATIONS
from scp_dzone.studies.paper import SENSING
from scp_dzone.studies.runner import Backend, run_study

from scp_dzone import formulation_names

MISSING = [n for n in ("risk-neutral", "deterministic") if n not in formulation_names()]
pytestmark = pytest.mark.xfail(
    bool(MISSING), reason=f"formulations not registered yet: {', '.join(MISSING)}", strict=True
)
RISK_AWARE = ("paper-baseline", "exact-integral", "multi-step-H3", "information")


@pytest.fixture(scope="module")
def formulations(tmp_path_factory):
    variants = ("risk-neutral", "deterministic", *RISK_AWARE)
    # The folder of test_studies_claims.py: the risk-aware cells are reused from there.
    out = tmp_path_factory.getbasetemp() / "formulations-quick"
    return run_study(FORMULATIONS, quick=True, out=out,
                     overrides={"variant": variants}, backend=Backend(jobs=1))  # fmt: skip


def test_risk_neutral_tracks_at_least_as_well_as_every_risk_aware_variant(formulations):
    assert formulations.ok, formulations.tables.get("failed cells")
    df = formulations.results
    tr = df.pivot_table(index=["scenario", "seed"], columns="variant", values="mean_trace")
    # Without danger constraints each step minimises the same objective over a superset;
    # 1e-6 relative covers the SCP stopping tolerances in force.
    for v in RISK_AWARE:
        assert (tr["risk-neutral"] <= tr[v] * (1 + 1e-6)).all(), tr[["risk-neutral", v]]


def test_risk_neutral_exceeds_eps_somewhere_in_the_sensing_settings(tmp_path):
    run = run_study(SENSING, quick=True, out=tmp_path, overrides={"formulation": ("risk-neutral",)},
                    backend=Backend(jobs=1))  # fmt: skip
    assert run.ok, run.tables.get("failed cells")
    assert (run.results["steps_over"] > 0).any()
    assert (run.results["max_p_sensing"] > run.results["eps_sensing"]).any()


def test_deterministic_runs_every_scenario(formulations):
    df = formulations.results
    det = df[df["variant"] == "deterministic"]
    assert len(det) == 3 and (det["error"] == "").all(), det["error"].tolist()
