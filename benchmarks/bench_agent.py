"""The agent daemon: decision latency, memory, and how many UAVs this machine flies in real time, against a baseline.

    python benchmarks/bench_agent.py        # this tree against /work/base-0e55c1f: runs/bench-*/agent.json
    python benchmarks/bench_agent.py --rounds 3 --sizes 30,50 --letter-sizes 50 --episode-steps 60
    python benchmarks/bench_agent.py --baseline none --sizes 50   # this tree alone

Every figure comes from real processes on loopback: one ``uav-sim`` and one ``uav-agent`` per UAV (all from one
tree: this one, or the baseline checkout's, by ``PYTHONPATH``), flying a 6-UAV checkpoint of this tree (UAV j flies
network (j - 1) mod 6): the letter recipe's for the agent's own latency (it observes only itself) and, with the
shipped one, the real-time fleet. The second latency figure flies the shipped 8-UAV checkpoint's networks 0-5 (it
observes its neighbours, so each decision also waits for their messages of the step).

- ``decision_latency_p50_ms`` / ``_p99_ms``: measured inside each agent, from the arrival of the datagram that
  closes a world step (NAMED_VALUE_INT SERVED) to the return of ``sendto`` of its position target: observation,
  inference and the target on the wire; 6 UAVs at speed-up 10, ``--rounds`` rounds alternating the trees (the
  order flips each round), the medians per tree and the median of the paired ratios baseline / new.
- ``cpu_p50_ms`` / ``_p99_ms`` (per run, a tree that logs it): each decision's CPU time in its agent, from the
  step's close to the target's ``sendto`` (a spec-2 decision's handling of its neighbours' messages included);
  ``fleet_cpu_per_step_*``: all agents' together per world step, which the machine's cores must get through before
  the step's last decision.
- ``letter_alone_*``: the same figures for one agent flying alone (1 UAV): no other agent to share the cores with,
  so what is left is the decision path's own cost on this machine.
- ``decision_path_cpu_us_hot`` / ``_cold``: the CPU time of the decision's own calls in this tree, in one process
  (decode of the STEP + SERVED datagram, observation, network, greedy action, target, pack, ``sendto`` on
  loopback, as ``uav_ctrl.steps.StepLoop`` makes them): back to back (``hot``) and each after a 10 ms sleep, as an
  agent waits between a fleet's datagrams (``cold``); medians over interleaved blocks, and their ratio.
- ``agent_rss_mb``: peak resident memory (VmHWM) of one agent process.
- ``uavs_realtime``: the largest fleet (agent processes and one ``uav-sim`` at speed-up 1) whose decisions are
  under 1 % late over ``--episode-steps`` world steps, as every smaller size tried. A decision is late when its
  target reached the vehicle after the step's first physics tick had run (``target_late`` in the simulator's
  record), or when the agent missed the step altogether.
Prints figures and writes JSON; asserts nothing about time.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _baseline import BASELINE_TREE  # noqa: E402
from _common import parse_args, write  # noqa: E402

from policies.checkpoint import load_policy, shipped_policy_path  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def _peak_rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


DEFAULT_BASELINE = BASELINE_TREE  # (benchmarks/_baseline.py)


def _start_sim(tree: Path, n: int, speedup: float, folder: Path, climb_mps: float) -> tuple[subprocess.Popen, int]:
    base = random.randrange(20000, 60000 - 10 * n)
    sim = subprocess.Popen(
        [sys.executable, "-m", "sim_bridge", "--uavs", str(n), "--base-port", str(base), "--speedup", str(speedup),
         "--record", str(folder / "record.jsonl"), "--set", f"kinematics.takeoff_climb_rate_mps={climb_mps}"],
        stdout=subprocess.PIPE, stderr=open(folder / "sim.stderr", "w"), text=True, cwd=tree, env=_env(tree))
    for _ in range(n):
        if not sim.stdout.readline():
            raise RuntimeError(f"uav-sim did not start: {(folder / 'sim.stderr').read_text()}")
    return sim, base


def _start_agents(tree: Path, n: int, base: int, policy: Path, folder: Path) -> list[subprocess.Popen]:
    n_networks = load_policy(policy).n_agents
    bus = f"udp://239.255.{random.randrange(1, 250)}.{random.randrange(1, 250)}:{random.randrange(20000, 60000)}"
    agents = []
    for s in range(1, n + 1):
        cmd = [sys.executable, "-m", "uav_ctrl", "--connect", f"udpout:127.0.0.1:{base + 10 * (s - 1)}",
               "--policy", str(policy), "--agent-index", str((s - 1) % n_networks), "--bus", bus,
               "--log", str(folder / f"agent-{s}.jsonl"), "--summary", str(folder / f"agent-{s}.json")]
        agents.append(subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=open(folder / f"agent-{s}.err", "w"),
                                       cwd=tree, env=_env(tree)))
    return agents


def _env(tree: Path) -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(tree)}


def _wait_steps(sim: subprocess.Popen, folder: Path, steps: int, timeout_s: float = 600) -> None:
    """Until the simulator's record holds ``steps`` world steps after step 0."""
    record, deadline = folder / "record.jsonl", time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        time.sleep(1.0)
        if record.exists() and sum(1 for _ in record.open()) > steps:
            return
        if sim.poll() is not None:
            raise RuntimeError(f"uav-sim exited: {(folder / 'sim.stderr').read_text()[-2000:]}")


def _stop(agents: list[subprocess.Popen], sim: subprocess.Popen) -> None:
    """SIGTERM the agents, then the simulator; one still there after 20 s is killed."""
    for group in (agents, [sim]):
        for proc in group:
            proc.send_signal(signal.SIGTERM)
        for proc in group:
            try:
                proc.wait(20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def _read_run(folder: Path, n: int, steps: int) -> dict:
    """What the record (late targets) and the agents' logs and summaries (latencies, missed steps) say."""
    rows = [json.loads(line) for line in (folder / "record.jsonl").read_text().splitlines()][1:steps + 1]
    slots = sum(len(r["vehicles"]) for r in rows)
    late = sum(bool(v.get("target_late")) for r in rows for v in r["vehicles"])
    latencies, missed, decisions = [], 0, 0
    cpu_by_step: dict[int, list[float]] = {}  # the agents' CPU per world step (a tree that logs it)
    for s in range(1, n + 1):
        summary = json.loads((folder / f"agent-{s}.json").read_text())
        missed += summary["missed"]
        decisions += summary["decisions"]
        for line in (folder / f"agent-{s}.jsonl").read_text().splitlines():
            row = json.loads(line)
            if row.get("type") == "decision":
                latencies.append(row["latency_ms"])
                if "cpu_ms" in row and row.get("world_step") is not None:
                    cpu_by_step.setdefault(row["world_step"], []).append(row["cpu_ms"])
    lat = np.array(latencies)
    out = {"uavs": n, "episode_steps": len(rows), "late_targets": late, "target_slots": slots, "missed": missed,
           "decisions": decisions, "late_fraction": (late + missed) / max(1, slots),
           "latency_p50_ms": float(np.percentile(lat, 50)), "latency_p99_ms": float(np.percentile(lat, 99)),
           "latency_max_ms": float(lat.max())}
    cpu = np.array([c for cs in cpu_by_step.values() for c in cs])
    fleet = np.array([sum(cs) for cs in cpu_by_step.values() if len(cs) == n])  # steps every agent decided
    if cpu.size and fleet.size:
        out |= {"cpu_p50_ms": float(np.percentile(cpu, 50)), "cpu_p99_ms": float(np.percentile(cpu, 99)),
                "fleet_cpu_per_step_p50_ms": float(np.percentile(fleet, 50)),
                "fleet_cpu_per_step_p99_ms": float(np.percentile(fleet, 99))}
    return out


def fly(tree: Path, n: int, speedup: float, episode_steps: int, folder: Path, climb_mps: float,
        policy: Path) -> dict:
    """One fleet of ``n`` on ``tree``'s code: start everything, wait for ``episode_steps`` world steps, stop."""
    folder.mkdir(parents=True)
    started = time.monotonic()
    for tries in range(3):  # random ports: another process on the machine may hold one
        try:
            sim, base = _start_sim(tree, n, speedup, folder, climb_mps)
            break
        except RuntimeError as exc:
            if "already in use" not in str(exc) or tries == 2:
                raise
    agents = _start_agents(tree, n, base, policy, folder)
    try:
        _wait_steps(sim, folder, episode_steps)
        rss = [r for r in (_peak_rss_mb(a.pid) for a in agents) if r is not None]
    finally:
        _stop(agents, sim)
    return {**_read_run(folder, n, episode_steps), "speedup": speedup, "wall_s": round(time.monotonic() - started, 1),
            "agent_rss_mb_max": max(rss) if rss else None, "load_average_1min": os.getloadavg()[0]}


def latency_rounds(trees: dict[str, Path], policies: dict[str, Path], rounds: int, tmp: Path, climb_mps: float,
                   uavs: int = 6, speedup: float = 10.0) -> dict[str, dict[str, list[dict]]]:
    """``uavs`` UAVs at ``speedup`` for 300 steps, per policy and tree, in alternating rounds."""
    runs = {name: {tree: [] for tree in trees} for name in policies}
    order = list(trees)
    for r in range(rounds):
        for tree in order if r % 2 == 0 else order[::-1]:
            for name, policy in policies.items():
                run = fly(trees[tree], uavs, speedup, 300, tmp / f"latency-{name}-{tree}-{r}", climb_mps, policy)
                runs[name][tree].append(run)
                print(f"round {r + 1}, {tree}, {uavs} UAVs at speed-up {speedup:g}, {policy.name}: p50 "
                      f"{run['latency_p50_ms']:.3f} ms, p99 {run['latency_p99_ms']:.3f} ms, "
                      f"{100 * run['late_fraction']:.2f} % late; RSS {run['agent_rss_mb_max']:.1f} MB (load "
                      f"{run['load_average_1min']:.1f})", flush=True)
    return runs


def _latency_figures(runs: dict[str, dict[str, list[dict]]]) -> dict[str, object]:
    out: dict[str, object] = {}
    for name, by_tree in runs.items():
        for tree, rs in by_tree.items():
            for q in ("p50", "p99"):
                out[f"{name}_{tree}_latency_{q}_ms"] = statistics.median(r[f"latency_{q}_ms"] for r in rs)
            out[f"{name}_{tree}_late_fraction"] = statistics.median(r["late_fraction"] for r in rs)
            for key in ("cpu_p50_ms", "cpu_p99_ms", "fleet_cpu_per_step_p50_ms", "fleet_cpu_per_step_p99_ms"):
                if all(key in r for r in rs):
                    out[f"{name}_{tree}_{key}"] = statistics.median(r[key] for r in rs)
        if "baseline" in by_tree:
            for q in ("p50", "p99"):
                out[f"{name}_median_paired_ratio_{q}"] = statistics.median(
                    b[f"latency_{q}_ms"] / c[f"latency_{q}_ms"] for b, c in zip(by_tree["baseline"], by_tree["new"],
                                                                                strict=True))
    return out


def realtime(trees: dict[str, Path], plan: list[tuple[str, Path, list[int]]], steps: int, tmp: Path,
             climb_mps: float) -> tuple[dict[str, int], list[dict]]:
    """Real-time fleets of each size per policy and tree; the largest size under 1 % late (with every smaller)."""
    best, runs = {}, []
    for tree in trees:
        for name, policy, sizes in plan:
            key, tried = f"{name}_{tree}", []
            best[key] = 0
            for n in sizes:
                run = fly(trees[tree], n, 1.0, steps, tmp / f"rt-{key}-{n}", climb_mps, policy)
                run |= {"policy": policy.name, "tree": tree}
                runs.append(run)
                tried.append(run)
                print(f"{tree}, {n} UAVs in real time, {policy.name}: {100 * run['late_fraction']:.2f} % late "
                      f"({run['late_targets']} late, {run['missed']} missed of {run['target_slots']}), p99 "
                      f"{run['latency_p99_ms']:.3f} ms (load {run['load_average_1min']:.1f})", flush=True)
                if all(r["late_fraction"] < 0.01 for r in tried):
                    best[key] = n
    return best, runs


def decision_path_cpu_us(samples: int, sleep_s: float = 0.010) -> dict[str, float]:
    """CPU µs of the decision's calls (this tree), hot and after ``sleep_s``; interleaved blocks of 50."""
    import socket

    from pymavlink.dialects.v20 import common as mavlink

    from policies import mdp_one
    from uav_ctrl.policy import load_agent_policy
    from uav_ctrl.steps import _greedy

    policy = load_agent_policy(shipped_policy_path(6, "mad_ddqn_letter"), 0)
    sim, agent = mavlink.MAVLink(None, srcSystem=1, srcComponent=1), mavlink.MAVLink(None, srcSystem=1,
                                                                                      srcComponent=191)
    frames = [bytes(mavlink.MAVLink_named_value_int_message(1000, name, value).pack(sim))
              for name, value in ((b"STEP", 7), (b"SERVED", 12))]
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    rx, tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM), socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    tx.connect(rx.getsockname())
    pos_m = (480.0, 510.0, 100.0)

    def decide() -> None:
        for frame in frames:
            parser.decode(bytearray(frame))
        pos = np.array(pos_m, dtype=float)
        obs = mdp_one.observation(policy.spec, pos, 12, 3600.0)
        action = _greedy(obs, policy.q_values(obs))
        target = mdp_one.action_target(policy.spec, pos, 0 if action is None else action)
        msg = agent.set_position_target_local_ned_encode(1000, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0x0DF8,
                                                         float(target[0]), float(target[1]), -float(target[2]),
                                                         0, 0, 0, 0, 0, 0, 0, 0)
        tx.send(msg.pack(agent))

    times: dict[str, list[float]] = {"hot": [], "cold": []}
    try:
        for block in range(max(2, samples // 50)):
            kind = ("hot", "cold")[block % 2]
            for _ in range(50):
                if kind == "cold":
                    time.sleep(sleep_s)
                else:
                    decide()
                start = time.thread_time_ns()
                decide()
                times[kind].append((time.thread_time_ns() - start) / 1000)
                while True:  # drain what was sent (the hot case sent two)
                    try:
                        rx.recv(256, socket.MSG_DONTWAIT)
                    except BlockingIOError:
                        break
    finally:
        rx.close()
        tx.close()
    hot, cold = (statistics.median(times[k]) for k in ("hot", "cold"))
    return {"decision_path_cpu_us_hot": round(hot, 1), "decision_path_cpu_us_cold": round(cold, 1),
            "decision_path_cold_over_hot": round(cold / hot, 2), "decision_path_sleep_s": sleep_s,
            "decision_path_samples": len(times["hot"]) + len(times["cold"])}


def _commit(tree: Path) -> str | None:
    done = subprocess.run(["git", "-C", str(tree), "rev-parse", "HEAD"], capture_output=True, text=True)
    return done.stdout.strip() or None


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--baseline", default=str(DEFAULT_BASELINE), metavar="DIR",
                   help="checkout of the code to compare against ('none': this tree alone)")
    p.add_argument("--rounds", type=int, default=3, help="alternating rounds of the latency runs")
    p.add_argument("--latency-uavs", type=int, default=6, help="UAVs of the latency runs")
    p.add_argument("--latency-speedup", type=float, default=10.0, help="speed-up of the latency runs")
    p.add_argument("--alone-uavs", type=int, default=1,
                   help="UAVs of the letter policy's latency runs without the rest of the fleet (0: none)")
    p.add_argument("--path-samples", type=int, default=1000,
                   help="samples of the decision path's CPU time, hot and cold (0: not measured)")
    p.add_argument("--sizes", default="30,50", help="fleet sizes to try in real time with the shipped policy")
    p.add_argument("--letter-sizes", default="50",
                   help="fleet sizes to try in real time with the letter recipe's policy (no neighbour wait)")
    p.add_argument("--realtime-trees", default="new", help="trees whose real-time fleets are flown (new,baseline)")
    p.add_argument("--episode-steps", type=int, default=60, help="world steps per real-time run")
    p.add_argument("--climb-mps", type=float, default=30.0,
                   help="take-off climb rate of the simulated vehicles (only shortens the wait)")
    args = parse_args(p)
    trees = {"new": REPO} if args.baseline == "none" else {"baseline": Path(args.baseline), "new": REPO}
    # The agent's own path (spec 1, the letter recipe's) and the neighbour wait (spec 2: the shipped 8-UAV
    # checkpoint, the smallest shipped fleet size whose policy observes its neighbours, networks 0-5 flying).
    policies = {"letter": shipped_policy_path(6, "mad_ddqn_letter"), "neighbours": shipped_policy_path(8)}
    sizes = {name: [int(x) for x in text.split(",") if x] for name, text in
             (("shipped", args.sizes), ("letter", args.letter_sizes))}
    figures: dict[str, object] = {"baseline_commit": _commit(trees["baseline"]) if "baseline" in trees else None,
                                  "commit": _commit(REPO), "rounds": args.rounds, "latency_uavs": args.latency_uavs,
                                  "latency_speedup": args.latency_speedup,
                                  "decision_latency_target_p99_ms": 0.7, "neighbour_policy_target_p99_ms": 5.0,
                                  "uavs_realtime_target": 50, "load_average_1min_before": os.getloadavg()[0]}
    with tempfile.TemporaryDirectory(prefix="bench-agent-") as tmp:
        runs = latency_rounds(trees, policies, args.rounds, Path(tmp), args.climb_mps, args.latency_uavs,
                              args.latency_speedup)
        if args.alone_uavs:
            runs |= latency_rounds(trees, {"letter_alone": policies["letter"]}, args.rounds, Path(tmp),
                                   args.climb_mps, args.alone_uavs, args.latency_speedup)
        figures |= _latency_figures(runs)
        if args.path_samples:
            figures |= decision_path_cpu_us(args.path_samples)
        plan = [("shipped", shipped_policy_path(6), sizes["shipped"]), ("letter", policies["letter"], sizes["letter"])]
        rt_trees = {t: trees[t] for t in args.realtime_trees.split(",") if t in trees}
        best, rt_runs = realtime(rt_trees, plan, args.episode_steps, Path(tmp), args.climb_mps)
    # None, not 0, for a policy whose real-time sizes were not tried (--sizes "" / --letter-sizes "")
    figures |= {f"uavs_realtime_{key}": n if sizes[key.split("_")[0]] else None for key, n in best.items()}
    figures["agent_rss_mb"] = round(max(r["agent_rss_mb_max"] for rs in runs.values() for t in rs.values()
                                        for r in t), 1)
    figures |= {"latency_runs": runs, "realtime_runs": rt_runs, "load_average_1min_after": os.getloadavg()[0]}
    for key, value in figures.items():
        if not key.endswith("_runs"):
            print(f"{key}: {value}")
    print(f"wrote {write('agent', figures)}")


if __name__ == "__main__":
    main()
