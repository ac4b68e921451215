"""Environment throughput: PettingZoo ParallelEnv steps/s and batched world steps/s (issue: foundation).

    python benchmarks/bench_env.py            # writes runs/bench-*/env.json (or --update)
    git show REV:sim_bridge/world/radio.py > /tmp/radio_rev.py
    python benchmarks/bench_env.py --radio-baseline /tmp/radio_rev.py   # only the radio against REV's, interleaved
                                                                         # (writes env_radio_ab.json)

Targets on the 2-core reference machine: 10,000 ParallelEnv steps/s (N = 6, 400 users) and 100,000 world-steps/s
batched over 2,000 worlds (N = 6). Prints figures and ratios; asserts nothing about time.
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import best_rate, parse_args, write  # noqa: E402

from policies.env import BatchedFleetEnv, parallel_env  # noqa: E402
from sim_bridge.world import World, load_scenario  # noqa: E402


def parallel_env_steps_per_s(steps: int) -> float:
    env = parallel_env(uav__count=6)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = [dict(zip(env.possible_agents, map(int, row), strict=True)) for row in rng.integers(0, 7, (512, 6))]

    def run() -> int:
        env.reset(seed=0)
        for t in range(steps):
            env.step(actions[t % 512])
        return steps

    return best_rate(run)


def batched_world_steps_per_s(n_uavs: int, n_worlds: int, steps: int) -> float:
    s = load_scenario(overrides={"uav.count": n_uavs})
    world = World(s, n_worlds=n_worlds, seed=0)
    rng = np.random.default_rng(0)
    moves = rng.choice([-20.0, 0.0, 20.0], size=(8, n_worlds, n_uavs, 3))

    def run() -> int:
        for t in range(steps):
            world.step(world.uav_pos_m + moves[t % 8])
        return steps * n_worlds

    return best_rate(run)


def batched_env_steps_per_s(n_worlds: int, steps: int) -> float:
    env = BatchedFleetEnv(n_worlds=n_worlds, seed=0)
    actions = np.random.default_rng(0).integers(0, 7, (8, n_worlds, 6))

    def run() -> int:
        env.reset(seed=0)
        for t in range(steps):
            env.step(actions[t % 8])
        return steps * n_worlds

    return best_rate(run)


def radio_ab(baseline: Path, rounds: int, steps: int) -> dict[str, float]:
    """World steps/s (N = 6, 2000 worlds) with this radio and a baseline radio.py, in alternating rounds."""
    from sim_bridge.world import radio

    spec = importlib.util.spec_from_file_location("sim_bridge.world._radio_baseline", baseline)
    old = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = old  # (dataclasses look their module up)
    spec.loader.exec_module(old)
    chunks = {"current": radio.RadioModel._power_chunk, "baseline": old.RadioModel._power_chunk}
    rates: dict[str, list[float]] = {"current": [], "baseline": []}
    try:
        for r in range(rounds):
            for name in ("baseline", "current") if r % 2 == 0 else ("current", "baseline"):
                radio.RadioModel._power_chunk = chunks[name]
                rates[name].append(batched_world_steps_per_s(6, 2000, steps))
    finally:
        radio.RadioModel._power_chunk = chunks["current"]
    ratios = [c / b for c, b in zip(rates["current"], rates["baseline"], strict=True)]
    return {"radio_ab_current_world_steps_per_s": max(rates["current"]),
            "radio_ab_baseline_world_steps_per_s": max(rates["baseline"]),
            "radio_ab_median_paired_ratio": statistics.median(ratios)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="fewer steps (a smoke run, figures less stable)")
    p.add_argument("--radio-baseline", type=Path, help="an older sim_bridge/world/radio.py to compare against")
    args = parse_args(p)
    k = 5 if args.quick else 1
    if args.radio_baseline is not None:
        ab = radio_ab(args.radio_baseline, 10 // k, 20)
        cur, base = ab["radio_ab_current_world_steps_per_s"], ab["radio_ab_baseline_world_steps_per_s"]
        print(f"radio vs {args.radio_baseline}, N=6, 2000 worlds, interleaved: median paired ratio "
              f"{ab['radio_ab_median_paired_ratio']:.3f} (best {cur:,.0f} vs {base:,.0f} world-steps/s)")
        print(f"wrote {write('env_radio_ab', {**ab, 'baseline': str(args.radio_baseline)})}")
        return
    figures: dict[str, float] = {}
    figures["parallel_env_steps_per_s_n6"] = parallel_env_steps_per_s(5000 // k)
    print(f"ParallelEnv, N=6, 400 users: {figures['parallel_env_steps_per_s_n6']:,.0f} env steps/s (target 10,000)")
    for n in (6, 12):
        key = f"world_steps_per_s_n{n}_b2000"
        figures[key] = batched_world_steps_per_s(n, 2000, 40 // k)
        print(f"World, N={n}, 2000 worlds: {figures[key]:,.0f} world-steps/s")
    figures["batched_env_steps_per_s_n6_b2000"] = batched_env_steps_per_s(2000, 40 // k)
    print(f"BatchedFleetEnv, N=6, 2000 worlds: {figures['batched_env_steps_per_s_n6_b2000']:,.0f} env-steps/s")
    figures["ratio_world_n6_to_target_100k"] = figures["world_steps_per_s_n6_b2000"] / 100_000
    figures["ratio_parallel_env_to_target_10k"] = figures["parallel_env_steps_per_s_n6"] / 10_000
    for key in ("ratio_world_n6_to_target_100k", "ratio_parallel_env_to_target_10k"):
        print(f"{key}: {figures[key]:.2f}")
    print(f"wrote {write('env', figures)}")


if __name__ == "__main__":
    main()
