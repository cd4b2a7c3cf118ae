"""The convex engine: trust-region sequential convex programming, independent of the problem.

:mod:`~scp_dzone.engine.settings` (:class:`~scp_dzone.engine.settings.SCPSettings`),
:mod:`~scp_dzone.engine.iterate` (what a formulation and the engine exchange),
:mod:`~scp_dzone.engine.model` (the DPP convex model and its strict twin),
:mod:`~scp_dzone.engine.blocks` (the shared building blocks of a model),
:mod:`~scp_dzone.engine.convex` and :mod:`~scp_dzone.engine.fastsolve` (one convex solve),
:mod:`~scp_dzone.engine.decrement` (the Newton test) and :mod:`~scp_dzone.engine.scp`
(the loop). Imports only :mod:`scp_dzone.errors`; it knows nothing of zones or robots.
"""
