"""The closed loop: the planner of one step, the simulator, realised danger.

:mod:`~scp_dzone.loop.planner` (:class:`~scp_dzone.loop.planner.Planner`, one control
step by SCP with a formulation), :mod:`~scp_dzone.loop.simulate` (plan, move, measure,
update) and :mod:`~scp_dzone.loop.danger` (the true sources drawn, sensors failed, robots
jammed). The top of the core: imports every subpackage below it.
"""
