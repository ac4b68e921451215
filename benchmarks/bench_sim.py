"""uav-sim capacity: vehicles kept in real time with full telemetry on one core, and the speed-up for 12.

    python benchmarks/bench_sim.py            # writes runs/bench-*/sim.json (or --update)
    python benchmarks/bench_sim.py --tlog-ab  # only the tlog A/B: writes runs/bench-*/sim_tlog_ab.json (or --update)

Each run hosts N vehicles in one process (asyncio, one core) with every default telemetry stream going to a
UDP sink on loopback (through the fleet's ground-station endpoint), and runs its clock unthrottled for a fixed
span of vehicle time: the achieved speed-up is vehicle seconds per wall second. N vehicles keep real time when it
is at least 1. Targets: 100 vehicles in real time; 12 vehicles at 50 times real time.

The tlog A/B (``uav-sim --tlog-dir``: every packet of every vehicle to its file, at every physics tick): the same
fleet without and with tlogs, in alternating rounds in one process (so that both see the same machine load), and
the median of the paired ratios with / without, of this process's CPU time per vehicle second (and of wall
time). Prints figures; asserts nothing about time.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import socket
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import parse_args, write  # noqa: E402

from sim_bridge.mavlink import SimFleet  # noqa: E402
from sim_bridge.world import load_scenario  # noqa: E402


def _run_fleet(n: int, vehicle_s: float, tlog_dir: Path | None = None) -> tuple[float, float, int]:
    """(wall s, this process's CPU s, messages sent) for ``n`` vehicles over ``vehicle_s`` unthrottled."""
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))  # never read: the kernel drops what overflows, the sender pays every send
    # World steps from boot (nobody flies here to start the episode): their cost belongs in the figure.
    scenario = load_scenario(overrides={"uav.count": n, "vehicle.episode_start": "boot"})
    fleet = SimFleet(scenario, base_port=31000, port_stride=1, speedup=1e9, gcs=[sink.getsockname()],
                     tlog_dir=tlog_dir)

    async def run() -> tuple[float, float, int]:
        await fleet.start()
        start, cpu = time.perf_counter(), time.process_time()
        await fleet.run(vehicle_s)
        wall, cpu = time.perf_counter() - start, time.process_time() - cpu
        sent = fleet.counters()["sent"]
        await fleet.close()
        return wall, cpu, sent

    result = asyncio.run(run())
    sink.close()
    return result


def achieved_speedup(n: int, vehicle_s: float) -> tuple[float, int]:
    wall, _, sent = _run_fleet(n, vehicle_s)
    return vehicle_s / wall, sent


def tlog_ab(n: int, vehicle_s: float, rounds: int) -> dict[str, object]:
    """CPU time per vehicle second without and with tlogs, alternating (the order flips each round), and the
    paired ratios with / without. CPU time of this process (user + system: the writes and the sends), as the
    machine is shared: wall time swings with the other processes' load, a process's own CPU time far less."""
    cpu = {False: [], True: []}
    wall = {False: [], True: []}
    ratios, wall_ratios, tlog_bytes = [], [], 0
    for r in range(rounds):
        with tempfile.TemporaryDirectory() as folder:
            for tlog in ((False, True) if r % 2 == 0 else (True, False)):
                w, c, _ = _run_fleet(n, vehicle_s, Path(folder) / "tlogs" if tlog else None)
                cpu[tlog].append(c / vehicle_s)
                wall[tlog].append(w / vehicle_s)
            tlog_bytes = sum(f.stat().st_size for f in (Path(folder) / "tlogs").iterdir())
        ratios.append(cpu[True][-1] / cpu[False][-1])
        wall_ratios.append(wall[True][-1] / wall[False][-1])
        print(f"  round {r + 1}: CPU ms per vehicle-second {1e3 * cpu[False][-1]:.2f} without tlogs, "
              f"{1e3 * cpu[True][-1]:.2f} with: ratio {ratios[-1]:.3f} (wall {wall_ratios[-1]:.3f})")
    return {f"tlog_ab_n{n}_vehicle_s": vehicle_s, f"tlog_ab_n{n}_rounds": rounds,
            f"tlog_ab_n{n}_cpu_ms_per_vehicle_s_without": 1e3 * statistics.median(cpu[False]),
            f"tlog_ab_n{n}_cpu_ms_per_vehicle_s_with": 1e3 * statistics.median(cpu[True]),
            f"tlog_ab_n{n}_median_paired_cpu_ratio": statistics.median(ratios),
            f"tlog_ab_n{n}_median_paired_wall_ratio": statistics.median(wall_ratios),
            f"tlog_ab_n{n}_cpu_ratios": ratios, f"tlog_ab_n{n}_bytes_per_vehicle_s": tlog_bytes / (n * vehicle_s)}


def tlog_write_us(packets: int = 200_000) -> float:
    """The cost of one tlog write (a 40-byte packet, about a telemetry message's size), best of 5."""
    import timeit

    from sim_bridge.mavlink.tlog import Tlog

    with tempfile.TemporaryDirectory() as folder:
        tlog = Tlog(Path(folder) / "x.tlog")
        packet = bytes(40)
        best = min(timeit.repeat(lambda: tlog.write(packet), number=packets, repeat=5))
        tlog.close()
    return 1e6 * best / packets


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tlog-ab", action="store_true",
                   help="only the tlog A/B: the same fleet without and with tlogs (sim_tlog_ab.json)")
    args = parse_args(p)
    if args.tlog_ab:
        figures: dict[str, object] = {"load_average_1min_before": os.getloadavg()[0]}  # the machine may be shared
        for n, span, rounds in ((12, 120.0, 11), (50, 30.0, 9)):
            print(f"tlog A/B, {n} vehicles, full telemetry:")
            figures.update(tlog_ab(n, span, rounds))
        # The same from the parts: one write's cost x packets per vehicle-second / CPU per vehicle-second.
        write_us = tlog_write_us()
        packets = figures["tlog_ab_n12_bytes_per_vehicle_s"] / 37.0  # about 37 bytes a packet with its stamp
        per_vehicle_us = 1e3 * figures["tlog_ab_n12_cpu_ms_per_vehicle_s_without"] / 12
        figures["tlog_write_us"] = write_us
        figures["tlog_packets_per_vehicle_s"] = packets
        figures["tlog_estimated_ratio_from_parts_n12"] = 1 + write_us * packets / per_vehicle_us
        figures["load_average_1min_after"] = os.getloadavg()[0]
        for key, value in figures.items():
            if not key.endswith("_cpu_ratios"):
                print(f"{key}: {value}")
        print(f"wrote {write('sim_tlog_ab', figures)}")
        return
    figures = {}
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
