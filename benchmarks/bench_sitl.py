"""How many ArduCopter SITL UAVs (each with its agent, and the payload world) this machine keeps on time.

    python benchmarks/bench_sitl.py                       # writes runs/bench-*/sitl.json (or --update)
    python benchmarks/bench_sitl.py --sitl PATH --speedups 10 --sizes 2,4 --duration 60

Each configuration is one real ``uav-fleet up --sitl PATH --uavs N --speedup X`` (N SITL processes, the payload
world, N agents flying the shipped N-UAV policy, the UDP bus), read from its run folder. A configuration keeps pace
when the run completed, every agent decided every world step (missed 0) and the autopilots' clocks ran at least
90 % of the asked speed-up (the record's vehicle time against its wall time: SITL slows its own clock when the CPU
cannot keep up, and the payload world keeps the pace of the slowest); it is on time when also at most 1 % of the
decisions were late (slower than one physics tick of vehicle time from the SERVED datagram to the target's
``sendto``: 10 ms of wall time at speed-up 10). Sizes grow until one does not keep pace. Also the decision
latency p50/p99 on SITL, over every decision of every agent.
Prints figures and writes JSON; asserts nothing about time.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import parse_args, write  # noqa: E402
from _fleet import find_sitl, fly  # noqa: E402


def late_fraction(result: dict) -> float:
    return sum(x or 0 for x in result["slow_decisions"]) / max(1, sum(result["decisions"]))


def kept_pace(result: dict, speedup: float) -> bool:
    return (result["outcome"] == "completed" and result["decisions_on_time"]
            and (result["vehicle_speed_x"] or 0) >= 0.9 * speedup)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sitl", help="arducopter binary [$ARDUCOPTER_SITL or ../shared/sitl/arducopter]")
    p.add_argument("--speedups", default="10,1", help="speed-ups to try [10,1]")
    p.add_argument("--sizes", default="2,4,6,8,10,12", help="fleet sizes with a shipped policy, in order")
    p.add_argument("--duration", type=float, default=100.0, help="vehicle seconds of each episode [100]")
    p.add_argument("--name", default="sitl", help="the result's file name, NAME.json [sitl]")
    args = parse_args(p)
    sitl = find_sitl(args.sitl)
    if sitl is None:
        print("bench_sitl: no ArduCopter SITL binary (--sitl PATH or $ARDUCOPTER_SITL): not measured")
        write(args.name, {"measured": False, "reason": "no SITL binary"})
        return 0
    sizes = [int(x) for x in args.sizes.split(",")]
    figures: dict = {"sitl": str(sitl), "duration_s": args.duration, "runs": [], "kept_on_time": {}, "kept_pace": {}}
    with tempfile.TemporaryDirectory(prefix="bench-sitl-") as tmp:
        for speedup in (float(x) for x in args.speedups.split(",")):
            best = pace = 0
            for n in sizes:
                out = Path(tmp) / f"x{speedup:g}-n{n}"
                result = fly(out, "--sitl", str(sitl), "--uavs", str(n), "--speedup", f"{speedup:g}", "--duration",
                             f"{args.duration:g}", timeout_s=600 + 3 * args.duration / speedup)
                kept = kept_pace(result, speedup) and late_fraction(result) <= 0.01
                result |= {"uavs": n, "speedup": speedup, "kept_pace": kept_pace(result, speedup),
                           "late_fraction": round(late_fraction(result), 4), "kept_on_time": kept}
                figures["runs"].append(result)
                print(f"speed-up {speedup:g}, {n} UAVs: {'on time' if kept else 'NOT on time'} (pace "
                      f"{'kept' if result['kept_pace'] else 'NOT kept'}, {result['late_fraction']:.1%} late); clock "
                      f"{result['vehicle_speed_x']}x, decisions {result['decisions']} of {result['steps'] + 1}, "
                      f"missed {result['missed']}, slow decisions {result['slow_decisions']}, "
                      f"latency p50 {result['latency_ms']['p50']} "
                      f"p99 {result['latency_ms']['p99']} ms, EE {result['ee_mbpj']} Mbit/J ({result['wall_s']} s)",
                      flush=True)
                if kept:
                    best = n
                if not result["kept_pace"]:
                    break  # a larger fleet will not keep it either
                pace = n
            figures["kept_on_time"][f"{speedup:g}"] = best
            figures["kept_pace"][f"{speedup:g}"] = pace
    print(f"largest fleet per speed-up, of those tried: on time {figures['kept_on_time']}, pace kept "
          f"{figures['kept_pace']}")
    print(f"wrote {write(args.name, figures)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
