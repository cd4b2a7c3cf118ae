"""A zone's true source law in the scenario schema: parsing, moments, errors, round trip."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

import scp_dzone as sd
from scp_dzone.errors import ScenarioError
from scp_dzone.maths.sources import Gaussian, Mixture, StudentT
from tests.conftest import make_scenario

COV = [[0.05, 0.01], [0.01, 0.03]]
WEIGHTS = [0.25, 0.75]
MEANS = [[-0.4, 0.2], [0.8, 1.0]]
COVS = [[[0.02, 0.0], [0.0, 0.04]], [[0.03, -0.01], [-0.01, 0.02]]]


def zone(**law):
    base = {"mean": [0.5, 0.5], "cov": COV, "radius": 0.7, "eps": 0.1}
    return {**base, **law}


def mixture_zone(**extra):
    z = {"radius": 0.7, "eps": 0.1, "distribution": "mixture"}
    return {**z, "weights": WEIGHTS, "means": MEANS, "covs": COVS, **extra}


def moments():
    """The mixture's mean and covariance, from E[x] and E[x xᵀ] of the components."""
    w, m, C = np.array(WEIGHTS), np.array(MEANS), np.array(COVS)
    mean = w @ m
    second = np.einsum("k,kij->ij", w, C + m[:, :, None] * m[:, None, :])
    return mean, second - np.outer(mean, mean)


def one_zone_table(z):
    """A sensing zone's table without its radius (a comm zone's, once given a delta)."""
    return {k: v for k, v in z.items() if k != "radius"}


def one_zone(z, kind="sensing_zones"):
    """A scenario with the one zone ``z`` (a sensing zone's table) of the given kind."""
    if kind == "comm_zones":
        robots = {"start": [[-2.0, 0.0]], "comm_range": 2.0}
        return make_scenario(robots=robots, comm_zones=[{**one_zone_table(z), "delta": 0.5}])
    return make_scenario(sensing_zones=[z])


def test_default_is_the_gaussian_of_mean_and_cov():
    z = one_zone(zone()).sensing_zones[0]
    assert z.distribution == "gaussian" and z.dof is None and z.weights is None
    assert z.source == Gaussian(z.mean, z.cov)


@pytest.mark.parametrize("kind", ["sensing_zones", "comm_zones"])
def test_student_t_zone(kind):
    z = getattr(one_zone(zone(distribution="student-t", dof=4), kind), kind)[0]
    assert z.source == StudentT(z.mean, z.cov, 4.0) and z.source.name == "student-t"
    assert np.array_equal(z.source.cov, np.array(COV))


@pytest.mark.parametrize("kind", ["sensing_zones", "comm_zones"])
def test_mixture_zone_without_mean_and_cov_gets_its_moments(kind):
    z = getattr(one_zone(mixture_zone(), kind), kind)[0]
    mean, cov = moments()
    assert np.allclose(z.mean, mean, rtol=0, atol=1e-15)
    assert np.allclose(z.cov, cov, rtol=0, atol=1e-15)
    assert z.source == Mixture(WEIGHTS, MEANS, COVS)


def test_mixture_zone_with_its_moments_given_is_accepted():
    mean, cov = moments()
    z = one_zone(mixture_zone(mean=(mean + 5e-10).tolist(), cov=cov.tolist())).sensing_zones[0]
    assert np.array_equal(z.mean, mean + 5e-10)  # as given: within 1e-9 of the moments


@pytest.mark.parametrize("field", ["mean", "cov"])
def test_mixture_moments_given_and_different_are_an_error_naming_the_field(field):
    mean, cov = moments()
    given = {"mean": (mean + np.array([0.0, 2e-9])).tolist(), "cov": (cov + 2e-9).tolist()}
    with pytest.raises(ScenarioError, match=rf"^sensing_zones\[0\]\.{field} = .*to 1e-9") as exc:
        one_zone(mixture_zone(**{field: given[field]}))
    assert "\n" not in str(exc.value)


BAD = [
    ({"distribution": "cauchy"}, "distribution", "must be one of"),
    ({"distribution": "student-t"}, "dof", "required"),
    ({"distribution": "student-t", "dof": 2}, "dof", "> 2"),
    ({"distribution": "student-t", "dof": 1.5}, "dof", "> 2"),
    ({"distribution": "student-t", "dof": "many"}, "dof", "number"),
    ({"dof": 5}, "dof", "only for"),
    ({"distribution": "student-t", "dof": 5, "weights": [1.0]}, "weights", "only for"),
    ({"means": [[0.0, 0.0]]}, "means", "only for"),
    ({"covs": [COV]}, "covs", "only for"),
]
BAD_MIXTURE = [
    ({"weights": [0.5, 0.6]}, "weights", "sum to 1"),
    ({"weights": [1.25, -0.25]}, "weights", "> 0"),
    ({"weights": [0.0, 1.0]}, "weights", "> 0"),
    ({"weights": [1.0]}, "weights", "K = 2"),
    ({"means": [0.0, 1.0]}, "means", "rows"),
    ({"means": [[0.0, 1.0, 2.0], [0.0, 0.0, 0.0]]}, "means", "rows"),
    ({"covs": COVS[:1]}, "covs", "K = 2"),
    ({"covs": [COVS[0], [[1.0, 2.0], [2.0, 1.0]]]}, r"covs\[1\]", "positive definite"),
    ({"covs": [COVS[0], [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]]}, r"covs\[1\]", "shape"),
    ({"weights": None}, "weights", "required"),
]


@pytest.mark.parametrize(("law", "field", "rule"), BAD)
def test_bad_laws_are_one_line_errors_naming_the_field(law, field, rule):
    with pytest.raises(ScenarioError, match=rf"^sensing_zones\[0\]\.{field} .*{rule}") as exc:
        one_zone(zone(**law))
    assert "\n" not in str(exc.value)


@pytest.mark.parametrize(("change", "field", "rule"), BAD_MIXTURE)
def test_bad_mixtures_are_one_line_errors_naming_the_field(change, field, rule):
    z = {k: v for k, v in mixture_zone(**change).items() if v is not None}
    with pytest.raises(ScenarioError, match=rf"^sensing_zones\[0\]\.{field} .*{rule}") as exc:
        one_zone(z)
    assert "\n" not in str(exc.value)


def test_laws_round_trip_and_the_default_writes_nothing_new():
    sc = make_scenario(
        robots={"start": [[-2.0, 0.0], [2.0, 0.0]], "comm_range": 2.0},
        sensing_zones=[zone(), zone(distribution="student-t", dof=3.5), mixture_zone()],
        comm_zones=[{**one_zone_table(mixture_zone()), "delta": 0.4}],
    )
    text = sc.to_toml()
    again = sd.parse_scenario(tomllib.loads(text))
    assert again == sc and again.to_toml() == text
    assert [z.source for z in again.sensing_zones] == [z.source for z in sc.sensing_zones]
    gaussian = sc.to_dict()["sensing_zones"][0]
    assert set(gaussian) == {"mean", "cov", "radius", "eps"}  # as before laws existed
    for name in sd.builtin_scenarios():
        assert "distribution" not in sd.load_scenario(name).to_toml()
