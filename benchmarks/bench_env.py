"""Environment throughput: PettingZoo ParallelEnv steps/s and batched world steps/s, against the baseline commit.

    python benchmarks/bench_env.py            # writes runs/bench-*/env.json (or --update)
    python benchmarks/bench_env.py --rounds 7 --baseline-tree /work/base-0e55c1f
    git show REV:sim_bridge/world/radio.py > /tmp/radio_rev.py
    python benchmarks/bench_env.py --radio-baseline /tmp/radio_rev.py   # only the radio against REV's, interleaved
                                                                         # (writes env_radio_ab.json)

The figures are measured in alternating rounds, each in a fresh process, with the baseline checkout
(``--baseline-tree``, commit 0e55c1f by default) and this tree first on the import path (benchmarks/_baseline.py);
env.json holds per figure both medians and the median of the paired per-round ratios. Targets (issue 18): the
ParallelEnv (N = 6, 400 users) at 3x the baseline's steps/s, the batched world (2,000 worlds, N = 6 and 12) at
1.8x. Prints figures and ratios; asserts nothing about time.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import statistics
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _baseline import BASELINE_TREE, HERE_TREE, interleaved, load_average, paired, tree_commit  # noqa: E402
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


TARGETS = {"parallel_env_steps_per_s_n6": 3.0, "world_steps_per_s_n6_b2000": 1.8, "world_steps_per_s_n12_b2000": 1.8}


def measure(k: int) -> dict[str, Any]:
    """One round's figures in this process (``k`` divides the step counts: 5 with --quick)."""
    import sim_bridge

    figures: dict[str, Any] = {"tree": str(Path(sim_bridge.__file__).parents[1])}
    figures["parallel_env_steps_per_s_n6"] = parallel_env_steps_per_s(5000 // k)
    for n in (6, 12):
        figures[f"world_steps_per_s_n{n}_b2000"] = batched_world_steps_per_s(n, 2000, 40 // k)
    figures["batched_env_steps_per_s_n6_b2000"] = batched_env_steps_per_s(2000, 40 // k)
    return figures


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="fewer steps and rounds (a smoke run, figures less stable)")
    p.add_argument("--rounds", type=int, default=5, help="interleaved rounds per tree [5; --quick 2]")
    p.add_argument("--baseline-tree", type=Path, default=BASELINE_TREE, help=f"baseline checkout [{BASELINE_TREE}]")
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)  # one round, JSON on stdout
    p.add_argument("--radio-baseline", type=Path, help="an older sim_bridge/world/radio.py to compare against")
    args = parse_args(p)
    k = 5 if args.quick else 1
    if args.worker:
        print(json.dumps(measure(k)))
        return
    if args.radio_baseline is not None:
        ab = radio_ab(args.radio_baseline, 10 // k, 20)
        cur, base = ab["radio_ab_current_world_steps_per_s"], ab["radio_ab_baseline_world_steps_per_s"]
        print(f"radio vs {args.radio_baseline}, N=6, 2000 worlds, interleaved: median paired ratio "
              f"{ab['radio_ab_median_paired_ratio']:.3f} (best {cur:,.0f} vs {base:,.0f} world-steps/s)")
        print(f"wrote {write('env_radio_ab', {**ab, 'baseline': str(args.radio_baseline)})}")
        return
    rounds = 2 if args.quick and args.rounds == 5 else args.rounds
    load_before = load_average()
    figures = paired(interleaved(Path(__file__).resolve(), ["--quick"] if args.quick else [], rounds,
                                 args.baseline_tree))
    for key, f in figures.items():
        target = f" (target {TARGETS[key]}x)" if key in TARGETS else ""
        print(f"{key}: baseline {f['baseline_median']:,.0f}, now {f['current_median']:,.0f}: median paired ratio "
              f"{f['median_paired_ratio']:.2f}{target}")
    record = {"baseline_commit": tree_commit(args.baseline_tree), "commit": tree_commit(HERE_TREE), "rounds": rounds,
              "quick": args.quick, "load_average_before": load_before, "load_average_after": load_average(),
              "targets_ratio": TARGETS, "figures": figures}
    print(f"wrote {write('env', record)}")

if __name__ == "__main__":
    main()
