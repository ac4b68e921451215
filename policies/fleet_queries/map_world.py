"""The world numbers the live map draws with: ``python -m policies.fleet_queries.map_world [SCENARIO.yaml]`` prints
them as JSON.

A process of its own, so that the launcher's map (``uav_ctrl.fleet.mapfeed``) never imports the simulator: the
scenario's checks and the antenna's footprint stay defined once, in ``sim_bridge.world``.
"""

from __future__ import annotations

import json
import sys

from sim_bridge.world import RadioModel, ScenarioError, load_scenario


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    path, note = (argv[0] if argv else None), None
    try:
        scenario = load_scenario(path)
    except ScenarioError as exc:
        scenario, note = load_scenario(), f"{exc}: the default world is shown"
    a = scenario.antenna
    print(json.dumps({
        "size_x_m": scenario.area.size_x_m, "size_y_m": scenario.area.size_y_m, "pattern": a.pattern,
        "cone_half_angle_deg": a.cone_half_angle_deg,
        "footprint_ratio": RadioModel.from_scenario(scenario).footprint_ratio,
        "broadcast_range_m": scenario.agent.broadcast_range_m, "dt_s": scenario.episode.dt_s,
        "static_count": scenario.users.static_count, "mobile_count": scenario.users.mobile_count,
        "capacity_j": scenario.battery.capacity_j, "note": note}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
