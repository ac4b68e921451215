"""Judging policies frozen and greedy on seeded worlds: :mod:`.engine` (the one Monte-Carlo loop),
:mod:`.registry` (every policy by name), :mod:`.judging` (a policy's spec in a scenario, the 95 % interval),
:mod:`.evaluate` (``uav-eval``), :mod:`.grid` (``uav-eval grid``: policies x fleet sizes, resumable by cell) and
:mod:`.figures` (the letter's Fig. 3 and 4).
"""
