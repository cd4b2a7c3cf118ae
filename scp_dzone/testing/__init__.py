"""Instance generators shared by the tests and the benchmarks (and usable by anyone).

:mod:`~scp_dzone.testing.instances` builds random scenarios and feasible team states
for property tests and timing runs.
"""
