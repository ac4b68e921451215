"""The same policy on both kinds of vehicle, side by side: the built-in ``uav-sim`` and ArduCopter SITL.

    python benchmarks/sitl_vs_sim.py                  # writes runs/bench-*/sitl_vs_sim.json (or --update); a table
    python benchmarks/sitl_vs_sim.py --sizes 2 --duration 100

For each fleet size, two real ``uav-fleet up`` runs with the shipped policy, the same world and seed (users, start
positions), the same duration and speed-up: one on ``uav-sim`` (the project's kinematics and rotary-wing energy
model, docs/model.md),
one on SITL with the payload world (ArduCopter's flight controller and its battery model). From each run folder:
the fleet's EE and outage; the mean energy of one vehicle-step while hovering (moved under 1 m) and while moving,
from the record (``energy_j``: the model in uav-sim, the battery in SITL; SITL's record also carries the project's model
of the same flight, ``model_energy_j``); and the decisions (every step decided, none missed). Then the time one
vehicle of each kind takes, on its own clock, to reach a 20 m position target from a hover (within 0.5 m).
Prints figures and writes JSON; asserts nothing about time.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink: MAVLink 2 frames, as the vehicles speak
sys.path.insert(0, str(Path(__file__).resolve().parent))
import numpy as np  # noqa: E402
from _common import parse_args, write  # noqa: E402
from _fleet import ENV, REPO, find_sitl, fly  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from sim_bridge.payload.sitl import write_sitl_parameters  # noqa: E402
from sim_bridge.world import load_scenario  # noqa: E402

M = mavutil.mavlink


def _wait(conn, kind: str, cond, timeout_s: float):
    deadline = time.monotonic() + timeout_s
    last_hb = 0.0
    while time.monotonic() < deadline:
        if time.monotonic() - last_hb > 0.5:
            conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            last_hb = time.monotonic()
        msg = conn.recv_match(type=kind, blocking=True, timeout=0.1)
        if msg is not None and msg.get_srcComponent() == 1 and cond(msg):
            return msg
    raise TimeoutError(f"no {kind} as wanted within {timeout_s} s")


def time_to_20m(conn, sysid: int) -> float:
    """Vehicle seconds from a 20 m north target sent at a hover at 210 m to within 0.5 m of it."""
    conn.target_system, conn.target_component = sysid, 1
    _wait(conn, "HEARTBEAT", lambda m: True, 30)  # udpin: nothing goes out before the vehicle is heard
    conn.mav.command_long_send(sysid, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                               50_000, 0, 0, 0, 0, 0)
    deadline = time.monotonic() + 120
    while True:  # GUIDED and armed when the autopilot allows it (SITL: once its EKF uses GPS)
        conn.mav.command_long_send(sysid, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 4, 0, 0, 0, 0, 0)
        conn.mav.command_long_send(sysid, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        hb = _wait(conn, "HEARTBEAT", lambda m: True, 5)
        if hb.custom_mode == 4 and hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED:
            break
        if time.monotonic() > deadline:
            raise TimeoutError("not armed in GUIDED")
        time.sleep(1.0)
    conn.mav.command_long_send(sysid, 1, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, math.nan, 0, 0, 210)
    _wait(conn, "LOCAL_POSITION_NED", lambda m: -m.z > 209.5, 120)
    here = _wait(conn, "LOCAL_POSITION_NED", lambda m: abs(m.vx) + abs(m.vy) + abs(m.vz) < 0.1, 60)
    x, y = here.x, here.y
    conn.mav.set_position_target_local_ned_send(0, sysid, 1, M.MAV_FRAME_LOCAL_NED, 0x0DF8, x + 20, y, -210,
                                                0, 0, 0, 0, 0, 0, 0, 0)
    sent = _wait(conn, "LOCAL_POSITION_NED", lambda m: True, 5)
    there = _wait(conn, "LOCAL_POSITION_NED", lambda m: math.hypot(m.x - x - 20, m.y - y) < 0.5, 60)
    return round((there.time_boot_ms - sent.time_boot_ms) / 1000.0, 2)


def energy_feature_effect(out: Path, result: dict) -> dict:
    """How much SITL's energy telemetry changes the policy's choices: each decision of the run again with the
    observation's energy feature scaled by the project's model over SITL's battery (hover steps of the same flight)."""
    from uav_ctrl.policy import load_agent_policy

    e = result["energy_per_step_j"]
    if not e["hover"] or not e["model_hover"]:
        return {}
    factor = e["model_hover"] / e["hover"]
    changed = total = 0
    for j in range(len(result["decisions"])):
        policy = load_agent_policy(json.loads((out / "summary.json").read_text())["run"]["policy"], j)
        for line in (out / "agents" / f"agent-{j + 1}.jsonl").read_text().splitlines():
            d = json.loads(line)
            if d.get("type") != "decision":
                continue
            obs = np.array(d["obs"], dtype=np.float32)
            obs[4] *= factor
            total += 1
            changed += int(policy.q_values(obs).argmax()) != d["action"]
    return {"scale": round(factor, 4), "decisions": total, "actions_changed": changed,
            "share_changed": round(changed / max(1, total), 4)}


def reach_times(sitl: Path, folder: Path) -> dict:
    out = {}
    sim = subprocess.Popen([sys.executable, "-m", "sim_bridge", "--uavs", "1", "--base-port", "27560", "--speedup",
                            "10"], cwd=REPO, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        time.sleep(1.0)
        out["uav_sim"] = time_to_20m(mavutil.mavlink_connection("udpout:127.0.0.1:27560", source_system=255), 1)
    finally:
        sim.terminate()
        sim.wait()
    parms = folder / "fleet.parm"
    write_sitl_parameters(load_scenario(), parms)
    defaults = [str(sitl.parent / "copter.parm")] if (sitl.parent / "copter.parm").is_file() else []
    conn = mavutil.mavlink_connection("udpin:127.0.0.1:27570", source_system=255)
    proc = subprocess.Popen([str(sitl), "--model", "+", "--speedup", "10", "-I", "23", "-w", "--sysid", "1",
                             "--defaults", ",".join([*defaults, str(parms)]), "--serial0",
                             "udpclient:127.0.0.1:27570", "--serial1", "none", "--serial2", "none"], cwd=folder,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        out["sitl"] = time_to_20m(conn, 1)
    finally:
        proc.terminate()
        proc.wait()
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sitl", help="arducopter binary [$ARDUCOPTER_SITL or ../shared/sitl/arducopter]")
    p.add_argument("--sizes", default="2,4", help="fleet sizes (shipped policies) [2,4]")
    p.add_argument("--duration", type=float, default=300.0, help="vehicle seconds of each episode [300]")
    p.add_argument("--speedup", type=float, default=10.0, help="speed-up of both kinds of vehicle [10]")
    p.add_argument("--seed", type=int, default=0, help="world seed of both [0]")
    args = parse_args(p)
    sitl = find_sitl(args.sitl)
    if sitl is None:
        print("sitl_vs_sim: no ArduCopter SITL binary (--sitl PATH or $ARDUCOPTER_SITL): not measured")
        return 0
    figures: dict = {"sitl": str(sitl), "duration_s": args.duration, "speedup": args.speedup, "seed": args.seed,
                     "runs": {}}
    common = ["--duration", f"{args.duration:g}", "--speedup", f"{args.speedup:g}", "--seed", str(args.seed)]
    with tempfile.TemporaryDirectory(prefix="sitl-vs-sim-") as tmp:
        for n in (int(x) for x in args.sizes.split(",")):
            for kind, extra in (("uav_sim", []), ("sitl", ["--sitl", str(sitl)])):
                out = Path(tmp) / f"{kind}-{n}"
                result = fly(out, "--uavs", str(n), *common, *extra)
                if kind == "sitl":
                    result["energy_feature"] = energy_feature_effect(out, result)
                figures["runs"][f"{kind}_n{n}"] = result
                print(f"{n} UAVs on {kind}: {result}", flush=True)
        write("sitl_vs_sim", figures)  # the runs are kept even if what follows fails
        try:
            figures["time_to_20m_target_s"] = reach_times(sitl, Path(tmp))
        except (TimeoutError, OSError) as exc:
            figures["time_to_20m_target_s"] = {"error": str(exc)}
    print(f"time to a 20 m target (vehicle s): {figures['time_to_20m_target_s']}")
    print()
    print(table(figures))
    print(f"wrote {write('sitl_vs_sim', figures)}")
    return 0


def table(figures: dict) -> str:
    reach = figures.get("time_to_20m_target_s", {})
    lines = ["| fleet | vehicles | EE Mbit/J | outage | J per vehicle-step: hover (steps) | moving (steps) | "
             "the project's model of the same flight: hover / moving J | 20 m target reached in | decisions on time |",
             "|---|---|---|---|---|---|---|---|---|"]
    for key, r in figures["runs"].items():
        kind, n = key.rsplit("_n", 1)
        e = r["energy_per_step_j"]
        model = f"{e['model_hover']} / {e['model_moving']}" if e["model_hover"] is not None else "(the same)"
        ee = f"{r['ee_mbpj']:.2f}" + (f" (model {r['model_ee_mbpj']:.2f})" if r["model_ee_mbpj"] else "")
        decided = f"{min(r['decisions'])} of {r['steps'] + 1}, missed {max(m or 0 for m in r['missed'])}, slow " \
                  f"{sum(x or 0 for x in r['slow_decisions'])}"
        t = reach.get(kind)
        lines.append(f"| {n} UAVs | {'SITL (battery)' if kind == 'sitl' else 'uav-sim (model)'} | {ee} | "
                     f"{r['outage']:.1%} | {e['hover']} ({e['hover_steps']}) | {e['moving']} ({e['moving_steps']}) | "
                     f"{model} | {'-' if t is None else f'{t} s'} | {decided} |")
    return "\n".join(lines)

if __name__ == "__main__":
    sys.exit(main())
