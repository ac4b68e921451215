"""The Monte-Carlo grid's throughput: world steps per second in the batched evaluation, per policy and fleet size,
and the projected wall time of the letter's full grid (6 fleet sizes 2..12, 7 policies, 2000 trials of 1500 steps).

    python benchmarks/bench_sweep.py            # writes runs/bench-*/sweep.json (or --update)

Each policy is stepped through the evaluation engine's step (policies.evaluation.engine.policy_step) on
``--worlds`` worlds for ``--steps`` steps at 2, 6 and 12 UAVs; 4, 8 and 10 are interpolated linearly in N (the
radio's work grows with N). Networks get random weights of the shipped shapes, so every size is measured whether or
not a checkpoint exists. Target: the full grid under 30 minutes on this machine. Prints figures and ratios;
asserts nothing about time.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import parse_args, write  # noqa: E402

from policies.baselines import GridPolicy, HoverPolicy, KMeansPolicy, RandomPolicy  # noqa: E402
from policies.checkpoint import NumpyPolicy  # noqa: E402
from policies.env import BatchedFleetEnv  # noqa: E402
from policies.evaluation.engine import policy_step  # noqa: E402
from policies.evaluation.grid import limit_blas_threads  # noqa: E402
from policies.maddpg import MaddpgPolicy  # noqa: E402
from policies.mdp import AgentSpec  # noqa: E402
from sim_bridge.world import load_scenario  # noqa: E402

MEASURED_SIZES = (2, 6, 12)
FULL_SIZES = (2, 4, 6, 8, 10, 12)
# Policy name in the letter's grid -> the one measured for its cost (both MAD-DDQN recipes run the same network).
FULL_POLICIES = {"mad-ddqn": "mad-ddqn", "mad-ddqn-letter": "mad-ddqn", "random": "random", "hover": "hover",
                 "grid": "grid", "kmeans": "kmeans", "maddpg": "maddpg"}


def _layers(rng, n, sizes):
    return [(rng.normal(0, 0.1, (n, a, b)).astype(np.float32), np.zeros((n, b), np.float32))
            for a, b in zip(sizes[:-1], sizes[1:], strict=True)]


def make(name: str, n: int, spec: AgentSpec):
    rng = np.random.default_rng(0)
    if name == "mad-ddqn":
        return NumpyPolicy(_layers(rng, n, [5, 128, 64, 7]), {"agent_spec": spec.to_dict()})
    if name == "maddpg":
        return MaddpgPolicy(_layers(rng, n, [5, 64, 64, 2]),
                            {"agent_spec": spec.to_dict(), "altitude_m": 300.0, "max_move_m": 20.0})
    return {"random": lambda: RandomPolicy(0), "hover": lambda: HoverPolicy(), "grid": lambda: GridPolicy(spec),
            "kmeans": lambda: KMeansPolicy(0)}[name]()


def rate(name: str, n: int, worlds: int, steps: int) -> float:
    scenario = load_scenario(overrides={"uav.count": n, "episode.max_steps": steps})
    env = BatchedFleetEnv(scenario, n_worlds=worlds, seed=0)
    policy = make(name, n, env.spec)
    obs = env.reset(0)
    start = time.perf_counter()
    for _ in range(steps):
        obs = policy_step(env, policy, obs)[0]
    return worlds * steps / (time.perf_counter() - start)


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--worlds", type=int, default=200)
    p.add_argument("--steps", type=int, default=100, help="at least 50: k-means replans every 50 steps")
    p.add_argument("--trials", type=int, default=2000)
    p.add_argument("--episode-steps", type=int, default=1500)
    args = parse_args(p)
    print(f"one OpenBLAS thread: {limit_blas_threads(1)} (as policies.evaluation.grid runs)")
    measured = {}
    for name in dict.fromkeys(FULL_POLICIES.values()):
        for n in MEASURED_SIZES:
            measured[f"{name}_n{n}"] = r = rate(name, n, args.worlds, args.steps)
            print(f"{name:>9} N={n:<2}: {r:10.0f} world steps/s")
    seconds_per_step = {}
    for name in dict.fromkeys(FULL_POLICIES.values()):
        xs = np.array(MEASURED_SIZES, dtype=float)
        ys = np.array([1.0 / measured[f"{name}_n{n}"] for n in MEASURED_SIZES])
        seconds_per_step[name] = {n: float(np.interp(n, xs, ys)) for n in FULL_SIZES}
    per_cell = args.trials * args.episode_steps
    total_s = sum(seconds_per_step[m][n] * per_cell for m in FULL_POLICIES.values() for n in FULL_SIZES)
    cells = len(FULL_POLICIES) * len(FULL_SIZES)
    print(f"full grid: {cells} cells x {args.trials} x {args.episode_steps} steps = {cells * per_cell:.3g} world "
          f"steps, projected {total_s / 60:.1f} min on this machine (target 30 min: ratio {total_s / 1800:.2f})")
    path = write("sweep", {
        "worlds": args.worlds, "steps": args.steps, "world_steps_per_s": measured,
        "full_grid": {"sizes": list(FULL_SIZES), "policies": list(FULL_POLICIES), "trials": args.trials,
                      "episode_steps": args.episode_steps, "world_steps": cells * per_cell,
                      "projected_wall_s": round(total_s, 1), "projected_wall_min": round(total_s / 60, 1),
                      "ratio_to_target_30_min": round(total_s / 1800, 3)},
        "per_policy_projected_wall_s": {m: round(sum(seconds_per_step[FULL_POLICIES[m]][n] * per_cell
                                                     for n in FULL_SIZES), 1) for m in FULL_POLICIES},
    })
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
