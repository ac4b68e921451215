"""uav-sim capacity: vehicles in one process with full telemetry, unthrottled and in real time, against a baseline.

    python benchmarks/bench_sim.py                          # this tree against /work/base-0e55c1f, 3 rounds
    python benchmarks/bench_sim.py --baseline DIR --rounds 5 --sizes 12,50,250 --realtime 1000 --realtime-s 30
    python benchmarks/bench_sim.py --baseline none          # this tree alone
    python benchmarks/bench_sim.py --tlog-ab                # only the tlog A/B (sim_tlog_ab.json)

Each run is a fresh process (``PYTHONPATH`` this tree or the baseline checkout's, the order flipping each round, so
that both see the same machine load) hosting N vehicles on one asyncio loop, every default telemetry stream going
to a UDP sink on loopback through the fleet's ground-station endpoint.

- Unthrottled (``--sizes``): the clock runs as fast as it can for a span of vehicle time; the figures are vehicle
  seconds per wall second (the achieved speed-up: N vehicles keep real time when it is at least 1) and per CPU
  second of the process (what the machine's other load does not move much). Paired ratios new / baseline per
  round, and their median.
- Real time (``--realtime N``): N vehicles at speed-up 1 for ``--realtime-s`` vehicle seconds, as fleets of at most
  255 in the one process and loop (a MAVLink system id is 8 bits: 255 vehicles is one fleet's ceiling). Kept real
  time when the wall time of the span is within one physics tick of it; the ticks that ran late (overruns) are
  counted.

The tlog A/B (``uav-sim --tlog-dir``): the same fleet without and with tlogs, in alternating rounds in one process,
and the median of the paired ratios with / without of this process's CPU time per vehicle second (and of wall
time). Prints figures and writes JSON; asserts nothing about time.
"""

from __future__ import annotations

import argparse
import asyncio
import inspect
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _baseline import BASELINE_TREE  # noqa: E402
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


REPO = Path(__file__).resolve().parents[1]
DEFAULT_BASELINE = BASELINE_TREE  # (benchmarks/_baseline.py)
FLEET_MAX = 250  # vehicles per fleet in a real-time run (system ids 1..255)


def _fleet(n: int, speedup: float, base_port: int, sink: socket.socket) -> SimFleet:
    """A fleet streaming to ``sink``, built with either tree's SimFleet (the baseline's names it ``outs``)."""
    scenario = load_scenario(overrides={"uav.count": n, "vehicle.episode_start": "boot"})
    gcs = "gcs" if "gcs" in inspect.signature(SimFleet).parameters else "outs"
    return SimFleet(scenario, base_port=base_port, port_stride=1, speedup=speedup, **{gcs: [sink.getsockname()]})


def child_run(mode: str, n: int, vehicle_s: float) -> dict[str, float]:
    """One measurement in this process: ``unthrottled`` (one fleet) or ``realtime`` (fleets of FLEET_MAX)."""
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))  # never read: the kernel drops what overflows, the sender pays every send
    sizes = [n] if mode == "unthrottled" else [min(FLEET_MAX, n - k) for k in range(0, n, FLEET_MAX)]
    fleets = [_fleet(size, 1e9 if mode == "unthrottled" else 1.0, 31000 + 300 * j, sink)
              for j, size in enumerate(sizes)]

    async def run() -> dict[str, float]:
        for fleet in fleets:
            await fleet.start()
        start, cpu = time.perf_counter(), time.process_time()
        await asyncio.gather(*(fleet.run(vehicle_s) for fleet in fleets))
        wall, cpu = time.perf_counter() - start, time.process_time() - cpu
        sent = sum(fleet.counters()["sent"] for fleet in fleets)
        ticks = sum(fleet.ticks for fleet in fleets)
        overruns = sum(fleet.overruns for fleet in fleets)
        for fleet in fleets:
            await fleet.close()
        return {"wall_s": wall, "cpu_s": cpu, "messages_per_vehicle_s": sent / (n * vehicle_s),
                "overrun_fraction": overruns / max(1, ticks), "tick_s": fleets[0].tick_s}

    result = asyncio.run(run())
    sink.close()
    return result


def _measure(tree: Path, mode: str, n: int, vehicle_s: float) -> dict[str, float]:
    """:func:`child_run` in a fresh process on ``tree``'s code."""
    done = subprocess.run([sys.executable, __file__, "--child", mode, str(n), str(vehicle_s)], capture_output=True,
                          text=True, env={**os.environ, "PYTHONPATH": str(tree)}, timeout=30 * vehicle_s + 600)
    if done.returncode != 0:
        raise RuntimeError(f"{mode} run of {n} vehicles on {tree} failed:\n{done.stderr[-2000:]}")
    return json.loads(done.stdout.splitlines()[-1])


def _rounds(trees: dict[str, Path], mode: str, n: int, vehicle_s: float, rounds: int) -> dict[str, list[dict]]:
    """``rounds`` measurements of each tree, alternating (the order flips each round)."""
    runs: dict[str, list[dict]] = {name: [] for name in trees}
    names = list(trees)
    for r in range(rounds):
        for name in names if r % 2 == 0 else names[::-1]:
            runs[name].append(_measure(trees[name], mode, n, vehicle_s))
    return runs


def _summarise(runs: dict[str, list[dict]], vehicle_s: float, prefix: str) -> dict[str, object]:
    """Medians per tree of the wall and CPU speed-ups; median of the paired ratios new / baseline."""
    out: dict[str, object] = {}
    for name, rs in runs.items():
        out[f"{prefix}_{name}_speedup"] = statistics.median(vehicle_s / r["wall_s"] for r in rs)
        out[f"{prefix}_{name}_cpu_speedup"] = statistics.median(vehicle_s / r["cpu_s"] for r in rs)
        out[f"{prefix}_{name}_overrun_fraction"] = statistics.median(r["overrun_fraction"] for r in rs)
        out[f"{prefix}_{name}_messages_per_vehicle_s"] = rs[-1]["messages_per_vehicle_s"]
        out[f"{prefix}_{name}_runs"] = rs
    if "baseline" in runs:
        for kind in ("wall_s", "cpu_s"):
            ratios = [b[kind] / c[kind] for b, c in zip(runs["baseline"], runs["new"], strict=True)]
            out[f"{prefix}_median_paired_ratio_{kind.split('_')[0]}"] = statistics.median(ratios)
    return out


def compare(trees: dict[str, Path], sizes: list[int], realtime: list[int], realtime_s: float,
            rounds: int) -> dict[str, object]:
    """Unthrottled speed-ups at ``sizes`` and the real-time runs of ``realtime`` vehicles, tree by tree."""
    figures: dict[str, object] = {}
    for n in sizes:
        span = max(3.0, min(60.0, 600.0 / n))  # about the same work per run whatever the size
        figures |= _summarise(_rounds(trees, "unthrottled", n, span, rounds), span, f"n{n}")
        line = ", ".join(f"{name} {figures[f'n{n}_{name}_speedup']:.2f}x (CPU "
                         f"{figures[f'n{n}_{name}_cpu_speedup']:.2f}x)" for name in trees)
        ratio = f"; paired new/baseline wall {figures[f'n{n}_median_paired_ratio_wall']:.3f}, CPU " \
                f"{figures[f'n{n}_median_paired_ratio_cpu']:.3f}" if "baseline" in trees else ""
        print(f"{n:5d} vehicles unthrottled: {line}{ratio}", flush=True)
    for n in realtime:
        runs = _rounds(trees, "realtime", n, realtime_s, rounds)
        figures |= _summarise(runs, realtime_s, f"realtime{n}")
        for name, rs in runs.items():
            tick = rs[0]["tick_s"]
            kept = [r["wall_s"] <= realtime_s + tick for r in rs]
            figures[f"realtime{n}_{name}_kept_real_time"] = all(kept)
            print(f"{n:5d} vehicles in real time, {name}: wall {[round(r['wall_s'], 2) for r in rs]} s for "
                  f"{realtime_s:g} s; late ticks {[round(100 * r['overrun_fraction'], 1) for r in rs]} %; kept "
                  f"real time {sum(kept)} of {len(kept)}", flush=True)
    return figures


def _commit(tree: Path) -> str | None:
    done = subprocess.run(["git", "-C", str(tree), "rev-parse", "HEAD"], capture_output=True, text=True)
    return done.stdout.strip() or None


def _tlog_figures() -> dict[str, object]:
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
    return figures


def main() -> None:
    if len(sys.argv) == 5 and sys.argv[1] == "--child":  # one measurement, for compare(): a JSON line
        print(json.dumps(child_run(sys.argv[2], int(sys.argv[3]), float(sys.argv[4]))))
        return
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--tlog-ab", action="store_true",
                   help="only the tlog A/B: the same fleet without and with tlogs (sim_tlog_ab.json)")
    p.add_argument("--baseline", default=str(DEFAULT_BASELINE), metavar="DIR",
                   help="checkout of the code to compare against ('none': this tree alone)")
    p.add_argument("--rounds", type=int, default=3, help="alternating rounds per figure")
    p.add_argument("--sizes", default="12,50,100,250", help="fleet sizes run unthrottled")
    p.add_argument("--realtime", default="1000", help="vehicle counts run in real time in one process")
    p.add_argument("--realtime-s", type=float, default=30.0, help="vehicle seconds of each real-time run")
    args = parse_args(p)
    if args.tlog_ab:
        print(f"wrote {write('sim_tlog_ab', _tlog_figures())}")
        return
    trees = {"new": REPO}
    if args.baseline != "none":
        trees = {"baseline": Path(args.baseline), **trees}
    figures: dict[str, object] = {"baseline_commit": _commit(trees["baseline"]) if "baseline" in trees else None,
                                  "commit": _commit(REPO), "rounds": args.rounds,
                                  "load_average_1min_before": os.getloadavg()[0]}
    figures |= compare(trees, [int(x) for x in args.sizes.split(",") if x],
                       [int(x) for x in args.realtime.split(",") if x], args.realtime_s, args.rounds)
    figures["load_average_1min_after"] = os.getloadavg()[0]
    print(f"wrote {write('sim', figures)}")


if __name__ == "__main__":
    main()
