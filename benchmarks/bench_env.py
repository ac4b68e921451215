"""Environment throughput: PettingZoo ParallelEnv steps/s and batched world steps/s, against the baseline commit.

    python benchmarks/bench_env.py            # writes runs/bench-*/env.json (or --update)
    python benchmarks/bench_env.py --rounds 7 --baseline-tree /work/base-0e55c1f

Each figure is measured by two processes, one with the baseline checkout (``--baseline-tree``, commit 0e55c1f by
default) and one with this tree first on the import path, back to back and in alternating order, ``--rounds``
times (benchmarks/_baseline.py); env.json holds per figure, by the wall clock and by CPU time, both medians and the
median of the paired ratios. Targets (issue 18): the ParallelEnv (N = 6, 400 users) at 3x the baseline's steps/s,
the batched world (2,000 worlds, N = 6 and 12) at 1.8x. The ``_t2`` figures give the world (and the environment)
``threads=2``, both of this machine's cores (sim_bridge.world.parallel); a tree without that option (0e55c1f) runs
them on one thread, all it can. Prints figures and ratios; asserts nothing about time.
"""

from __future__ import annotations

import argparse
import inspect
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _baseline import BASELINE_TREE, HERE_TREE, interleaved, load_average, paired, rates, serve, tree_commit  # noqa: E402,E501
from _common import parse_args, write  # noqa: E402

from policies.env import BatchedFleetEnv, parallel_env  # noqa: E402
from sim_bridge.world import World, load_scenario  # noqa: E402


def parallel_env_steps_per_s(steps: int) -> dict[str, float]:
    env = parallel_env(uav__count=6)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = [dict(zip(env.possible_agents, map(int, row), strict=True)) for row in rng.integers(0, 7, (512, 6))]

    def run() -> int:
        env.reset(seed=0)
        for t in range(steps):
            env.step(actions[t % 512])
        return steps

    return rates(run)


def _threads(cls: type, threads: int) -> dict[str, int]:
    """``threads`` as the keyword ``cls`` takes, or nothing for a tree whose ``cls`` has no such option."""
    return {"threads": threads} if threads > 1 and "threads" in inspect.signature(cls).parameters else {}


def batched_world_steps_per_s(n_uavs: int, n_worlds: int, steps: int, threads: int = 1) -> dict[str, float]:
    s = load_scenario(overrides={"uav.count": n_uavs})
    world = World(s, n_worlds=n_worlds, seed=0, **_threads(World, threads))
    rng = np.random.default_rng(0)
    moves = rng.choice([-20.0, 0.0, 20.0], size=(8, n_worlds, n_uavs, 3))

    def run() -> int:
        for t in range(steps):
            world.step(world.uav_pos_m + moves[t % 8])
        return steps * n_worlds

    return rates(run)


def batched_env_steps_per_s(n_worlds: int, steps: int, threads: int = 1) -> dict[str, float]:
    env = BatchedFleetEnv(n_worlds=n_worlds, seed=0, **_threads(BatchedFleetEnv, threads))
    actions = np.random.default_rng(0).integers(0, 7, (8, n_worlds, 6))

    def run() -> int:
        env.reset(seed=0)
        for t in range(steps):
            env.step(actions[t % 8])
        return steps * n_worlds

    return rates(run)


TARGETS = {"parallel_env_steps_per_s_n6": 3.0, "world_steps_per_s_n6_b2000": 1.8, "world_steps_per_s_n12_b2000": 1.8,
           "world_steps_per_s_n6_b2000_t2": 1.8, "world_steps_per_s_n12_b2000_t2": 1.8}
ITEMS = ("parallel_env_steps_per_s_n6", "world_steps_per_s_n6_b2000", "world_steps_per_s_n12_b2000",
         "batched_env_steps_per_s_n6_b2000", "world_steps_per_s_n6_b2000_t2", "world_steps_per_s_n12_b2000_t2",
         "batched_env_steps_per_s_n6_b2000_t2")


def measure(item: str, k: int) -> dict[str, float]:
    """One figure in this process, wall and CPU (``k`` divides the step counts: 5 with --quick)."""
    if item == "parallel_env_steps_per_s_n6":
        return parallel_env_steps_per_s(5000 // k)
    threads = 2 if item.endswith("_t2") else 1
    if item.startswith("world_steps_per_s_n"):
        return batched_world_steps_per_s(int(item.split("_n")[1].split("_")[0]), 2000, 40 // k, threads)
    if item.startswith("batched_env_steps_per_s_n6_b2000"):
        return batched_env_steps_per_s(2000, 40 // k, threads)
    raise ValueError(f"unknown figure {item!r}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="fewer steps and rounds (a smoke run, figures less stable)")
    p.add_argument("--rounds", type=int, default=7, help="interleaved rounds [7; --quick 2]")
    p.add_argument("--baseline-tree", type=Path, default=BASELINE_TREE, help=f"baseline checkout [{BASELINE_TREE}]")
    p.add_argument("--serve", action="store_true", help=argparse.SUPPRESS)  # measure items named on stdin
    args = parse_args(p)
    k = 5 if args.quick else 1
    if args.serve:
        serve(lambda item: measure(item, k))
        return
    rounds = 2 if args.quick and args.rounds == 7 else args.rounds
    load_before = load_average()
    figures = paired(interleaved(Path(__file__).resolve(), ["--quick"] if args.quick else [], list(ITEMS), rounds,
                                 args.baseline_tree))
    for key, f in figures.items():
        target = f" (target {TARGETS[key]}x)" if key in TARGETS else ""
        print(f"{key}: baseline {f['wall']['baseline_median']:,.0f}, now {f['wall']['current_median']:,.0f} by the "
              f"clock; median paired ratio {f['wall']['median_paired_ratio']:.2f} by the clock, "
              f"{f['cpu']['median_paired_ratio']:.2f} by CPU time{target}")
    record = {"baseline_commit": tree_commit(args.baseline_tree), "commit": tree_commit(HERE_TREE), "rounds": rounds,
              "quick": args.quick, "load_average_before": load_before, "load_average_after": load_average(),
              "targets_ratio": TARGETS, "figures": figures}
    print(f"wrote {write('env', record)}")

if __name__ == "__main__":
    main()
