"""Results and files of a run: the result object, run folders, run figures.

:mod:`~scp_dzone.results.result` (:class:`~scp_dzone.results.result.SimulationResult`,
tidy frames with summary metrics), :mod:`~scp_dzone.results.runs` (run folders and their
``run.toml``) and :mod:`~scp_dzone.results.plotting` (the figures of a run and the shared
look of every figure). Imports the mathematics and the scenario.
"""
