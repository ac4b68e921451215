"""What ``uav-fleet`` asks of the world, run as processes (``python -m policies.fleet_queries.NAME``) because the
launcher imports neither the simulator nor torch: :mod:`.world_check` (the world a fleet flies, resolved and
checked against its policy), :mod:`.map_world` (the numbers the live map draws with) and :mod:`.same_world` (the
random and grid baselines in the very world a fleet flew).
"""
