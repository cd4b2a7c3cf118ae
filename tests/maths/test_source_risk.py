"""The Gaussian quantile is not a bound when the truth is not Gaussian; Cantelli's is.

A robot on the boundary g = 0 of eq. type_I_determin (the tangent half-space bound at
equality, with Φ⁻¹(1 − ε), along the direction to the mean) has exact risk below ε under the
Gaussian, but above ε under a Student-t (ν = 3) and under a scale mixture of two Gaussians,
both of the same mean and covariance: their tails are heavier. On the boundary of the same
margin with Cantelli's k = √((1 − ε)/ε) in place of Φ⁻¹(1 − ε), the half-plane
{aᵀ(x_S − μ) ≤ −k√(aᵀΣa)} has probability at most 1/(1 + k²) = ε for EVERY law with this
mean and covariance (the one-sided Chebyshev inequality), and the disk lies inside it, so the
exact risk is at most ε under all three.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from scp_dzone.maths import risk
from scp_dzone.maths.sources import Gaussian, Mixture, StudentT

pytestmark = pytest.mark.filterwarnings("error")

EPS = 0.01
MU = np.array([1.0, 2.0])
SIGMA = np.array([[0.06, 0.02], [0.02, 0.03]])
RADIUS = 1.0
U = np.array([math.cos(0.4), math.sin(0.4)])  # from the mean towards the robot

LAWS = {
    "gaussian": Gaussian(MU, SIGMA),
    "student-t": StudentT(MU, SIGMA, 3.0),
    # 0.9·N(μ, Σ/2) + 0.1·N(μ, 5.5Σ): mean μ, covariance 0.45Σ + 0.55Σ = Σ
    "mixture": Mixture([0.9, 0.1], [MU, MU], [0.5 * SIGMA, 5.5 * SIGMA]),
}


def on_boundary(quantile: float) -> np.ndarray:
    """The robot x = μ + d·u with aᵀ(μ − x) − r − quantile·√(aᵀΣa) = 0, a = (μ − x)/‖μ − x‖."""
    sigma_a = math.sqrt(U @ SIGMA @ U)
    return MU + (RADIUS + quantile * sigma_a) * U


def test_the_laws_share_the_planners_moments():
    for law in LAWS.values():
        assert np.allclose(law.mean, MU, rtol=0, atol=1e-15)
        assert np.allclose(law.cov, SIGMA, rtol=0, atol=1e-15)


def test_gaussian_boundary_is_exceeded_by_heavier_tails():
    # placed by the paper's margin itself: g = 0 along the ray from the mean
    d = brentq(
        lambda d: risk.sensing_margin(MU + d * U, MU, SIGMA, RADIUS, EPS), RADIUS, RADIUS + 5
    )
    x = MU + d * U
    assert np.allclose(x, on_boundary(risk.risk_quantile(EPS)), rtol=0, atol=1e-12)
    assert abs(risk.sensing_margin(x, MU, SIGMA, RADIUS, EPS)) <= 1e-12
    p = {
        name: risk.sensing_probability(x, MU, SIGMA, RADIUS, source=law)
        for name, law in LAWS.items()
    }
    assert p["gaussian"] <= EPS  # the tangent bound holds for the Gaussian ...
    assert p["student-t"] > EPS  # ... and fails for the same moments with heavier tails
    assert p["mixture"] > EPS


def test_cantelli_boundary_holds_under_every_law():
    k = math.sqrt((1 - EPS) / EPS)
    x = on_boundary(k)
    # the same margin with k in place of Φ⁻¹(1 − ε) is 0 there
    sigma_a = math.sqrt(U @ SIGMA @ U)
    a = (MU - x) / np.linalg.norm(MU - x)
    assert abs(a @ (MU - x) - RADIUS - k * sigma_a) <= 1e-12
    for name, law in LAWS.items():
        assert risk.sensing_probability(x, MU, SIGMA, RADIUS, source=law) <= EPS, name
