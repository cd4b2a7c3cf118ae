"""The tracking problem for the engine: the step's data, the danger rows, the contract.

:mod:`~scp_dzone.problem.step` (the state of a step, the dynamics and the true objective),
:mod:`~scp_dzone.problem.restriction` (the danger constraints as rows, restricted at an
iterate), :mod:`~scp_dzone.problem.guards` (separation and workspace),
:mod:`~scp_dzone.problem.formulation` (the formulation contract),
:mod:`~scp_dzone.problem.certify` (the certify-or-fall-back wrapper) and
:mod:`~scp_dzone.problem.registry` (formulations by name). Imports the mathematics, the
scenario and the engine.
"""
