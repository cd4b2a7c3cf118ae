"""The contract checks (:mod:`scp_dzone.testing.checks`) over every registered formulation,
and the checks themselves: a formulation that breaks its promise fails them, one written
outside the toolkit passes them, and what they need of pytest.

Every expectation is the class's own (``risk_aware``, ``Settings``, ``promise()``); the only
exception is written down as an expected failure with its reason, derived from the class
(a peer :class:`~scp_dzone.loop.planner.Planner` has no ``promise()``).
"""

from __future__ import annotations

import dataclasses
import importlib.util
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from scipy.special import ndtri

import scp_dzone as sd
from scp_dzone.errors import MissingExtraError
from scp_dzone.formulations.paper_baseline import PaperBaseline
from scp_dzone.formulations.risk_neutral import RiskNeutral
from scp_dzone.maths import risk
from scp_dzone.problem.registry import formulation_class, formulation_names
from scp_dzone.problem.restriction import row_layout, row_margins
from scp_dzone.problem.risk_model import Promise, RiskModel
from scp_dzone.reporting import result
from scp_dzone.testing import check_formulation, formulation_checks, parametrize_with_checks
from scp_dzone.testing.checks import RISK_TOL, check_risk, risk_instances
from tests import tolerances

CLASSES = [formulation_class(name) for name in formulation_names()]


@parametrize_with_checks(CLASSES)
def test_every_registered_formulation_meets_the_contract(formulation, check):
    try:
        check(formulation)
    except MissingExtraError as exc:  # reference-nlp without casadi
        pytest.skip(str(exc))


# ------------------------------------------------------------- broken formulations
class _NoMargin(RiskModel):
    """k(ε) = 0: the nominal zone, whatever ε and Σ."""

    name = "no-margin"

    def quantile(self, eps):
        return np.zeros_like(np.asarray(eps, dtype=float))


class _LaplaceTail(RiskModel):
    """k(ε) = −ln(2ε)/√2, the tail of a unit-variance Laplace source: below Φ⁻¹(1 − ε) for
    ε above about 0.045, so not a bound for a Gaussian source there."""

    name = "laplace-tail"

    def quantile(self, eps):
        return -np.log(2.0 * np.asarray(eps, dtype=float)) / np.sqrt(2.0)


class _ClaimsWithoutMargin(PaperBaseline):
    """Claims risk-awareness with k(ε) = 0."""

    name = "broken-no-margin"
    risk_model = _NoMargin()


class _LaplaceForGaussian(PaperBaseline):
    """A Laplace quantile on Gaussian sources."""

    name = "broken-laplace"
    risk_model = _LaplaceTail()


class _HidesItsZone(PaperBaseline):
    """Enforces no rows of the comm zones but promises the full set (a dishonest promise)."""

    name = "broken-hides-zone"

    def __init__(self, scenario, settings):
        super().__init__(scenario, settings)
        self.layout = row_layout(dataclasses.replace(scenario, comm_zones=()))

    def promise(self):
        return Promise(rows=row_layout(self.scenario))


class _DropsAZone(_HidesItsZone):
    """The same rows, honestly promised: the comm zones are missing from the promise."""

    name = "broken-drops-zone"

    def promise(self):
        return Promise(rows=self.layout) if self.layout.n else None


class _ClaimsWithoutPromise(RiskNeutral):
    """risk_aware = True on a formulation that enforces no danger rows."""

    name = "broken-no-promise"
    risk_aware = True


def test_the_laplace_tail_is_narrower_than_the_gaussian_quantile_above_a_few_percent():
    eps = np.array([0.05, 0.1, 0.2, 0.3])
    assert np.all(_LaplaceTail().quantile(eps) < ndtri(1 - eps))


@pytest.mark.parametrize(
    ("cls", "match"),
    [
        pytest.param(cls, match, id=cls.name)
        for cls, match in [
            (_ClaimsWithoutMargin, "exact risk above the promised ε"),
            (_LaplaceForGaussian, "exact risk above the promised ε"),
            (_HidesItsZone, "exact risk above the promised ε in comm_0"),
            (_DropsAZone, "the promise has no rows of comm_0"),
            (_ClaimsWithoutPromise, r"risk_aware = True but promise\(\) returns None"),
        ]
    ],
)
def test_a_broken_promise_fails_the_risk_check_and_only_it(cls, match):
    """Each is a sound formulation in every other respect: exactly the risk check fails,
    naming the check and what failed."""
    with pytest.raises(AssertionError, match=match):
        check_risk(cls)
    with pytest.raises(AssertionError) as err:
        check_formulation(cls)
    msg = str(err.value)
    assert msg.startswith("1 check(s) failed") and f"{cls.name}: check 'risk-below-eps'" in msg


def test_the_risk_instances_make_the_rows_bind():
    """Each robot starts on its own rows' boundary (the least margin of its rows is zero to
    the bisection's accuracy) with every row holding, and the unconstrained step of
    risk-neutral from the fixed instances crosses the formulation's rows; where the rows are
    the Gaussian quantile's (tight for these sources) it exceeds the promised ε too: the
    check can fail."""
    for cls in (PaperBaseline, formulation_class("cantelli")):
        for inst in risk_instances(cls):
            sc, promise = inst.planner.scenario, inst.planner.formulation.promise()
            rows = promise.rows
            margins = row_margins(rows, inst.x)
            assert np.all(margins >= 0)
            least = np.full(sc.M, np.inf)
            np.minimum.at(least, rows.robot, margins)
            np.testing.assert_array_less(least, 1e-12 * (np.max(np.abs(inst.x)) + 1.0))
            if inst.label not in ("one", "team"):
                continue  # random fields: a robot may be pulled away from its zone
            neutral = sd.Planner(sc, formulation="risk-neutral").plan(inst.x, inst.z_hat, inst.P)
            assert np.min(row_margins(rows, neutral.x_next)) < 0, (cls.name, inst.label)
            if np.allclose(rows.quantile, ndtri(1 - rows.eps), rtol=1e-14):
                excess = [
                    risk.sensing_probability(neutral.x_next, z.mean, z.cov, z.radius)
                    - promise.eps_of("sensing", k, sc.M)
                    for k, z in enumerate(sc.sensing_zones)
                ]
                assert np.max(excess) > 0, (cls.name, inst.label)


# ------------------------------------------------------------ an outside formulation
OUTSIDE = '''\
"""paper-baseline with a margin valid for a Gaussian and for a Laplace source."""
import numpy as np
from scipy.special import ndtri

from scp_dzone.formulations.paper_baseline import PaperBaseline
from scp_dzone.problem.risk_model import RiskModel


class LaplaceOrGaussian(RiskModel):
    name = "laplace-or-gaussian"

    def quantile(self, eps):
        eps = np.asarray(eps, dtype=float)
        laplace = -np.log(2.0 * np.minimum(eps, 0.5)) / np.sqrt(2.0)  # P = exp(-sqrt2 k)/2
        return np.maximum(laplace, ndtri(1.0 - eps))


class LaplaceBaseline(PaperBaseline):
    name = "laplace-baseline"
    risk_model = LaplaceOrGaussian()
'''


def test_an_outside_formulation_passes_the_checks(tmp_path):
    path = tmp_path / "laplace_baseline.py"
    path.write_text(OUTSIDE)
    assert len(OUTSIDE.splitlines()) <= 20
    spec = importlib.util.spec_from_file_location("laplace_baseline", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    cls = module.LaplaceBaseline
    eps = np.linspace(0.001, 0.999, 999)
    k = cls.risk_model.quantile(eps)
    assert np.all(k >= ndtri(1 - eps))  # a valid bound for a Gaussian source
    low = eps < 0.5
    assert np.all(np.exp(-np.sqrt(2) * k[low]) / 2 <= eps[low] * (1 + 1e-12))  # and Laplace
    assert cls.name not in formulation_names()  # not registered: a class is enough
    check_formulation(cls)


# ------------------------------------------------------------------ the machinery
def test_checks_follow_the_class_attributes():
    names = [name for name, _ in formulation_checks(RiskNeutral)]
    assert names == ["settings", "dpp-built-once", "plan-shapes", "evaluate-linearize"]
    aware = [name for name, _ in formulation_checks(PaperBaseline)]
    assert aware == [*names, "risk-below-eps"]


def test_parametrize_with_checks_ids_and_expected_failures():
    mark = parametrize_with_checks(
        [RiskNeutral, PaperBaseline],
        expected_failed_checks=lambda cls: {"settings": "why"} if cls is RiskNeutral else {},
    )
    argnames, params = mark.args
    assert argnames == ("formulation", "check")
    ids = [p.id for p in params]
    assert ids[0] == "risk-neutral-settings" and ids[-1] == "paper-baseline-risk-below-eps"
    assert len(ids) == 9
    xfails = [p.id for p in params if any(m.name == "xfail" for m in p.marks)]
    assert xfails == ["risk-neutral-settings"]
    assert params[0].marks[0].kwargs == {"reason": "why", "strict": True}
    with pytest.raises(ValueError, match="no such checks"):
        parametrize_with_checks([RiskNeutral], expected_failed_checks=lambda cls: {"risk": "x"})


def test_the_checks_run_without_pytest():
    """pytest is imported only by parametrize_with_checks."""
    code = textwrap.dedent(
        """
        import sys
        sys.modules["pytest"] = None  # any import of pytest now fails
        from scp_dzone.formulations.risk_neutral import RiskNeutral
        from scp_dzone.testing import check_formulation, parametrize_with_checks
        check_formulation(RiskNeutral)
        try:
            parametrize_with_checks([RiskNeutral])
        except ImportError:
            print("lazy")
        """
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "lazy"


def test_the_risk_tolerance_is_the_engines():
    """The feasibility tolerance on probit rows (tests/tolerances.py) plus the accuracy
    margin of the exact disk probability that the results use."""
    assert RISK_TOL == tolerances.RISK_TOL + result.RISK_TOL
