"""The agent daemon: decision latency, memory, and how many UAVs this machine flies in real time.

    python benchmarks/bench_agent.py                      # writes runs/bench-*/agent.json (or --update)
    python benchmarks/bench_agent.py --sizes 10,30,50 --episode-steps 60

Every figure comes from real processes on loopback: one ``uav-sim`` and one ``uav-agent`` per UAV, flying a 6-UAV
checkpoint (UAV j flies network (j - 1) mod 6): the letter recipe's for the agent's own latency (it observes
only itself), the shipped one (it observes its neighbours, so each decision also waits for their messages of the
step) for the second latency figure and the real-time fleet.

- ``decision_latency_p50_ms`` / ``_p99_ms``: measured inside each agent, from the arrival of the datagram that
  closes a world step (NAMED_VALUE_INT SERVED) to the return of ``sendto`` of its position target: observation,
  inference and the target on the wire. Target p99 < 1 ms; the letter reports 5.6 ms per decision.
- ``agent_rss_mb``: peak resident memory (VmHWM) of one agent process. Target < 80 MB.
- ``uavs_realtime``: the largest fleet (agent processes and one ``uav-sim`` at speed-up 1) whose decisions are
  under 1 % late over ``--episode-steps`` world steps, as every smaller size tried. A decision is late when its
  target reached the vehicle after the step's first physics tick had run (``target_late`` in the simulator's
  record), or when the agent missed the step altogether. Target 50.
Prints figures and writes JSON; asserts nothing about time.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import parse_args, write  # noqa: E402

from policies.checkpoint import load_policy, shipped_policy_path  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(REPO)}


def _peak_rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def fly(n: int, speedup: float, episode_steps: int, folder: Path, climb_mps: float, policy: Path) -> dict:
    """One fleet of ``n``: start everything, wait for ``episode_steps`` world steps of the episode, stop."""
    base = random.randrange(20000, 60000 - 10 * n)
    record = folder / "record.jsonl"
    sim = subprocess.Popen(
        [sys.executable, "-m", "sim_bridge", "--uavs", str(n), "--base-port", str(base), "--speedup", str(speedup),
         "--record", str(record), "--set", f"kinematics.takeoff_climb_rate_mps={climb_mps}"],
        stdout=subprocess.PIPE, stderr=open(folder / "sim.stderr", "w"), text=True, cwd=REPO, env=ENV)
    for _ in range(n):
        if not sim.stdout.readline():
            raise RuntimeError(f"uav-sim did not start: {(folder / 'sim.stderr').read_text()}")
    n_networks = load_policy(policy).n_agents
    bus = f"udp://239.255.{random.randrange(1, 250)}.{random.randrange(1, 250)}:{random.randrange(20000, 60000)}"
    agents = []
    for s in range(1, n + 1):
        cmd = [sys.executable, "-m", "uav_ctrl", "--connect", f"udpout:127.0.0.1:{base + 10 * (s - 1)}",
               "--policy", str(policy), "--agent-index", str((s - 1) % n_networks), "--bus", bus,
               "--log", str(folder / f"agent-{s}.jsonl"), "--summary", str(folder / f"agent-{s}.json")]
        agents.append(subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=open(folder / f"agent-{s}.err", "w"),
                                       cwd=REPO, env=ENV))
    started = time.monotonic()
    rss: list[float] = []
    try:
        deadline = started + 600
        while time.monotonic() < deadline:
            time.sleep(1.0)
            if record.exists() and sum(1 for _ in record.open()) > episode_steps:
                break
            if sim.poll() is not None:
                raise RuntimeError(f"uav-sim exited: {(folder / 'sim.stderr').read_text()[-2000:]}")
        rss = [r for r in (_peak_rss_mb(a.pid) for a in agents) if r is not None]
    finally:
        for a in agents:
            a.send_signal(signal.SIGTERM)
        for a in agents:
            try:
                a.wait(20)
            except subprocess.TimeoutExpired:
                a.kill()
        sim.send_signal(signal.SIGTERM)
        try:
            sim.wait(20)
        except subprocess.TimeoutExpired:
            sim.kill()
    rows = [json.loads(line) for line in record.read_text().splitlines()][1:episode_steps + 1]  # steps 1..
    slots = sum(len(r["vehicles"]) for r in rows)
    late = sum(bool(v.get("target_late")) for r in rows for v in r["vehicles"])
    latencies = []
    missed = decisions = 0
    for s in range(1, n + 1):
        summary = json.loads((folder / f"agent-{s}.json").read_text())
        missed += summary["missed"]
        decisions += summary["decisions"]
        for line in (folder / f"agent-{s}.jsonl").read_text().splitlines():
            row = json.loads(line)
            if row.get("type") == "decision":
                latencies.append(row["latency_ms"])
    lat = np.array(latencies)
    return {
        "uavs": n, "speedup": speedup, "episode_steps": len(rows), "wall_s": round(time.monotonic() - started, 1),
        "late_targets": late, "target_slots": slots, "missed": missed, "decisions": decisions,
        "late_fraction": (late + missed) / max(1, slots),
        "latency_p50_ms": float(np.percentile(lat, 50)), "latency_p99_ms": float(np.percentile(lat, 99)),
        "latency_max_ms": float(lat.max()), "agent_rss_mb_max": max(rss) if rss else None,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--sizes", default="10,20,30,40,50,60", help="fleet sizes to try in real time")
    p.add_argument("--letter-sizes", default="50",
                   help="fleet sizes to try in real time with the letter recipe's policy (no neighbour wait) [50]")
    p.add_argument("--episode-steps", type=int, default=60, help="world steps per real-time run [60]")
    p.add_argument("--climb-mps", type=float, default=30.0,
                   help="take-off climb rate of the simulated vehicles (only shortens the wait) [30]")
    args = parse_args(p)
    runs = []
    shipped, letter = shipped_policy_path(6), shipped_policy_path(6, "mad_ddqn_letter")
    with tempfile.TemporaryDirectory(prefix="bench-agent-") as tmp:
        latency = {}
        for name, policy in (("letter", letter), ("shipped", shipped)):
            folder = Path(tmp) / f"latency-{name}"
            folder.mkdir()
            latency[name] = run = fly(6, 10.0, 300, folder, args.climb_mps, policy)
            print(f"6 UAVs at speed-up 10, {policy.name}: p50 {run['latency_p50_ms']:.3f} ms, p99 "
                  f"{run['latency_p99_ms']:.3f} ms, max {run['latency_max_ms']:.2f} ms; agent peak RSS "
                  f"{run['agent_rss_mb_max']:.1f} MB", flush=True)
        folder = Path(tmp) / "single"
        folder.mkdir()
        single = fly(1, 1.0, args.episode_steps, folder, args.climb_mps, letter)
        print(f"1 UAV in real time: p50 {single['latency_p50_ms']:.3f} ms, p99 {single['latency_p99_ms']:.3f} ms",
              flush=True)
        best = {}
        for name, policy, sizes in (("shipped", shipped, args.sizes), ("letter", letter, args.letter_sizes)):
            best[name], tried = 0, []
            for n in (int(x) for x in sizes.split(",") if x):
                folder = Path(tmp) / f"rt-{name}-{n}"
                folder.mkdir()
                run = fly(n, 1.0, args.episode_steps, folder, args.climb_mps, policy)
                run["policy"] = policy.name
                runs.append(run)
                tried.append(run)
                print(f"{n} UAVs in real time, {policy.name}: {100 * run['late_fraction']:.2f} % late "
                      f"({run['late_targets']} late, {run['missed']} missed of {run['target_slots']}), p99 "
                      f"{run['latency_p99_ms']:.3f} ms, RSS {run['agent_rss_mb_max']:.1f} MB", flush=True)
                if all(r["late_fraction"] < 0.01 for r in tried):
                    best[name] = n  # the largest size such that it and every smaller one tried stayed under 1 %
    own = latency["letter"]  # the agent's own path: a policy that does not wait for its neighbours (spec 1)
    path = write("agent", {
        "decision_latency_p50_ms": round(own["latency_p50_ms"], 4),
        "decision_latency_p99_ms": round(own["latency_p99_ms"], 4),
        "decision_latency_policy": letter.name,
        "decision_latency_target_p99_ms": 1.0, "letter_decision_ms": 5.6,
        "p99_over_target": round(own["latency_p99_ms"] / 1.0, 3),
        "letter_over_p99": round(5.6 / own["latency_p99_ms"], 2),
        "neighbour_policy_latency_p50_ms": round(latency["shipped"]["latency_p50_ms"], 4),
        "neighbour_policy_latency_p99_ms": round(latency["shipped"]["latency_p99_ms"], 4),
        "neighbour_policy": shipped.name,
        "single_agent_realtime_latency_p50_ms": round(single["latency_p50_ms"], 4),
        "single_agent_realtime_latency_p99_ms": round(single["latency_p99_ms"], 4),
        "agent_rss_mb": round(max(r["agent_rss_mb_max"] for r in latency.values()), 1), "agent_rss_target_mb": 80,
        "uavs_realtime": best["shipped"], "uavs_realtime_target": 50, "uavs_realtime_policy": shipped.name,
        "uavs_realtime_letter_policy": best["letter"],
        "latency_runs": latency, "single_agent_run": single, "realtime_runs": runs,
    })
    print(f"uavs_realtime {best['shipped']} with {shipped.name}, {best['letter']} with {letter.name} (target 50); "
          f"wrote {path}")


if __name__ == "__main__":
    main()
