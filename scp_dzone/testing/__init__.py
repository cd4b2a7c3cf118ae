"""Test support shared by the tests and the benchmarks (and usable by anyone).

:mod:`~scp_dzone.testing.checks` states the formulation contract as checks that any
formulation class can be run against (:func:`~scp_dzone.testing.checks.check_formulation`,
:func:`~scp_dzone.testing.checks.parametrize_with_checks`, modelled on scikit-learn's);
:mod:`~scp_dzone.testing.instances` builds random scenarios and feasible team states for
property tests and timing runs.

Needs the ``dev`` extra (``pip install 'scp_dzone[dev]'``): the instances draw with
hypothesis, and :func:`~scp_dzone.testing.checks.parametrize_with_checks` imports pytest
(only when called; the checks themselves need neither).
"""

from scp_dzone.testing.checks import (
    check_formulation,
    formulation_checks,
    parametrize_with_checks,
)

__all__ = ["check_formulation", "formulation_checks", "parametrize_with_checks"]
