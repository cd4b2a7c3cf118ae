"""The mathematics: sensing and the trace objective, the filter, the danger-zone risk.

Pure functions on arrays, no solver and no scenario: :mod:`~scp_dzone.maths.sensing` (the
range-bearing measurement model and Tr(P_{t+1}) with its gradients),
:mod:`~scp_dzone.maths.ekf` (the closed loop's filter), :mod:`~scp_dzone.maths.kernels`
(one kernel per danger-zone equation), :mod:`~scp_dzone.maths.disk` (the exact probability
of a Gaussian in a disk), :mod:`~scp_dzone.maths.risk` (the validated public risk
functions), :mod:`~scp_dzone.maths.sources` (true source laws other than the Gaussian, with
their exact disk probabilities) and :mod:`~scp_dzone.maths.checks` (their argument
checks). Imports only :mod:`scp_dzone.errors`.
"""
