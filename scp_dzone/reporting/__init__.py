"""Results and files of a run: the result object, run folders, run figures.

:mod:`~scp_dzone.reporting.result` (:class:`~scp_dzone.reporting.result.SimulationResult`,
tidy frames with summary metrics), :mod:`~scp_dzone.reporting.runs` (run folders and their
``run.toml``) and :mod:`~scp_dzone.reporting.plotting` (the figures of a run and the shared
look of every figure). Imports the mathematics and the scenario.
"""
