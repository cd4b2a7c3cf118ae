"""Range-bearing sensing: the measurement model and the tracking objective built on it.

:mod:`~scp_dzone.maths.sensing.measurement` is the one measurement model (simulated
measurements, the filter, the planner's predicted information);
:mod:`~scp_dzone.maths.sensing.trace` the predicted information and Tr(P_{t+1}) with its
analytic gradients. Both are re-exported here.
"""

from scp_dzone.maths.sensing.measurement import (
    MIN_RANGE,
    NADIR_RANGE,
    SensorModel,
    as_points,
    measurement_jacobians,
    measurement_noise,
    noise_information,
    range_bearing,
    wrap_angle,
)
from scp_dzone.maths.sensing.trace import (
    PairTerms,
    information_gradient,
    information_matrices,
    measurement_information,
    pair_terms,
    posterior_covariance,
    posterior_terms,
    posterior_trace,
    posterior_trace_and_grad,
    posterior_trace_hessian,
    predict_covariance,
    weighted_information_gradient,
    weighted_trace_hessian,
)

__all__ = [
    "MIN_RANGE",
    "NADIR_RANGE",
    "PairTerms",
    "SensorModel",
    "as_points",
    "information_gradient",
    "information_matrices",
    "measurement_information",
    "measurement_jacobians",
    "measurement_noise",
    "noise_information",
    "pair_terms",
    "posterior_covariance",
    "posterior_terms",
    "posterior_trace",
    "posterior_trace_and_grad",
    "posterior_trace_hessian",
    "predict_covariance",
    "range_bearing",
    "weighted_information_gradient",
    "weighted_trace_hessian",
    "wrap_angle",
]
