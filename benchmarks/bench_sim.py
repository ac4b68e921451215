"""uav-sim capacity: vehicles kept in real time with full telemetry on one core, and the speed-up for 12.

    python benchmarks/bench_sim.py            # writes benchmarks/results/sim.json

Each run hosts N vehicles in one process (asyncio, one core) with every default telemetry stream going to a
UDP sink on loopback, and runs its clock unthrottled for a fixed span of vehicle time: the achieved speed-up is
vehicle seconds per wall second. N vehicles keep real time when it is at least 1. Targets: 100 vehicles in real
time; 12 vehicles at 50 times real time. Prints figures; asserts nothing about time.
"""

from __future__ import annotations

import asyncio
import socket
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import write  # noqa: E402

from sim_bridge.mavlink import SimFleet  # noqa: E402
from sim_bridge.world import load_scenario  # noqa: E402


def achieved_speedup(n: int, vehicle_s: float) -> tuple[float, int]:
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))  # never read: the kernel drops what overflows, the sender pays every send
    # World steps from boot (nobody flies here to start the episode): their cost belongs in the figure.
    scenario = load_scenario(overrides={"uav.count": n, "vehicle.episode_start": "boot"})
    fleet = SimFleet(scenario, base_port=31000, port_stride=1, speedup=1e9, gcs=[sink.getsockname()])

    async def run() -> tuple[float, int]:
        await fleet.start()
        start = time.perf_counter()
        await fleet.run(vehicle_s)
        wall = time.perf_counter() - start
        sent = fleet.counters()["sent"]
        await fleet.close()
        return wall, sent

    wall, sent = asyncio.run(run())
    sink.close()
    return fleet.vehicle_s / wall, sent


def main() -> None:
    figures: dict[str, object] = {}
    for n, span in ((12, 60.0), (50, 20.0), (100, 10.0), (200, 5.0)):
        speedup, sent = achieved_speedup(n, span)
        figures[f"n{n}_speedup"] = speedup
        figures[f"n{n}_messages_per_vehicle_s"] = sent / (n * span)
        print(f"{n:4d} vehicles, full telemetry ({sent / (n * span):.0f} messages per vehicle-second): "
              f"{speedup:7.2f} x real time")
    # Capacity in real time: the work grows about linearly with the fleet, so N x speed-up at the largest fleet
    # measured that still keeps up is the estimate (and the measured runs bracket it).
    best = max((n for n in (12, 50, 100, 200) if figures[f"n{n}_speedup"] >= 1.0), default=None)
    figures["realtime_vehicles_measured"] = best
    largest = 200 if figures["n200_speedup"] >= 1 else 100
    figures["realtime_vehicles_estimate"] = int(largest * figures[f"n{largest}_speedup"])
    figures["ratio_12_vehicles_to_target_50x"] = figures["n12_speedup"] / 50.0
    figures["ratio_realtime_vehicles_to_target_100"] = figures["realtime_vehicles_estimate"] / 100.0
    for key in ("realtime_vehicles_measured", "realtime_vehicles_estimate", "ratio_12_vehicles_to_target_50x",
                "ratio_realtime_vehicles_to_target_100"):
        print(f"{key}: {figures[key]}")
    print(f"wrote {write('sim', figures)}")


if __name__ == "__main__":
    main()
