"""The Monte-Carlo grid's throughput against the baseline commit: world steps per second in the batched evaluation,
per policy and fleet size, and the projected wall time of the letter's full grid (6 fleet sizes 2..12, 8 policies,
2000 trials of 1500 steps) in one process and in two (the machine's two cores).

    python benchmarks/bench_sweep.py            # writes runs/bench-*/sweep.json (or --update)
    python benchmarks/bench_sweep.py --rounds 3 --worlds 200 --steps 100

Each policy is stepped through the evaluation engine's step (policies.evaluation.engine.policy_step) on ``--worlds``
worlds for ``--steps`` steps at 2, 6 and 12 UAVs by two processes, one with the baseline checkout
(``--baseline-tree``, commit 0e55c1f by default) and one with this tree first on the import path, each cell by both
back to back in alternating order (benchmarks/_baseline.py), by the wall clock and by CPU time; 4, 8 and 10 are
interpolated linearly in N (the radio's work grows with N). Networks get random weights of the shipped shapes, so
every size is measured whether or not a checkpoint exists. The two-process projection deals the grid's cells to two
``uav-eval grid`` processes (largest first, to the less loaded one) and takes the longer of the two; two processes on
two cores share the memory bus, so it is a floor for the clock, not a measurement. Target (issue 18): the full grid in
at most 25 minutes by the clock on this machine's two cores. Prints figures and ratios; asserts nothing about time.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _baseline import BASELINE_TREE, HERE_TREE, interleaved, load_average, paired, rates, serve, tree_commit  # noqa: E402,E501
from _common import parse_args, write  # noqa: E402

MEASURED_SIZES = (2, 6, 12)
FULL_SIZES = (2, 4, 6, 8, 10, 12)
# Policy name in the letter's grid -> the one measured for its cost (both MAD-DDQN recipes run the same network).
FULL_POLICIES = {"mad-ddqn": "mad-ddqn", "mad-ddqn-letter": "mad-ddqn", "random": "random", "hover": "hover",
                 "climb": "climb", "grid": "grid", "kmeans": "kmeans", "maddpg": "maddpg"}


def _layers(rng, n, sizes):
    return [(rng.normal(0, 0.1, (n, a, b)).astype(np.float32), np.zeros((n, b), np.float32))
            for a, b in zip(sizes[:-1], sizes[1:], strict=True)]


def make(name: str, n: int, spec):
    from policies.baselines import ClimbPolicy, GridPolicy, HoverPolicy, KMeansPolicy, RandomPolicy
    from policies.checkpoint import NumpyPolicy
    from policies.maddpg import MaddpgPolicy

    rng = np.random.default_rng(0)
    if name == "mad-ddqn":
        return NumpyPolicy(_layers(rng, n, [5, 128, 64, 7]), {"agent_spec": spec.to_dict()})
    if name == "maddpg":
        return MaddpgPolicy(_layers(rng, n, [5, 64, 64, 2]),
                            {"agent_spec": spec.to_dict(), "altitude_m": 300.0, "max_move_m": 20.0})
    return {"random": lambda: RandomPolicy(0), "hover": lambda: HoverPolicy(), "climb": lambda: ClimbPolicy(),
            "grid": lambda: GridPolicy(spec), "kmeans": lambda: KMeansPolicy(0)}[name]()


def _grid_loop():
    """``(step, limit_blas_threads)`` of the tree this process imports: the evaluation engine's step (observations
    only) and the grid's thread cap, in this layout (policies/evaluation/) or the baseline's (policies/sweep.py)."""
    try:
        from policies.evaluation.engine import policy_step
        from policies.evaluation.grid import limit_blas_threads
    except ImportError:  # the baseline tree
        from policies.sweep import limit_blas_threads, policy_step

        return policy_step, limit_blas_threads
    return (lambda env, policy, obs: policy_step(env, policy, obs)[0]), limit_blas_threads


def rate(name: str, n: int, worlds: int, steps: int) -> dict[str, float]:
    """World steps per second of one cell, by the wall clock and by CPU time."""
    from policies.env import BatchedFleetEnv
    from sim_bridge.world import load_scenario

    scenario = load_scenario(overrides={"uav.count": n, "episode.max_steps": steps})
    env = BatchedFleetEnv(scenario, n_worlds=worlds, seed=0)
    policy = make(name, n, env.spec)
    policy_step = _grid_loop()[0]

    def run() -> int:
        obs = env.reset(0)
        for _ in range(steps):
            obs = policy_step(env, policy, obs)
        return worlds * steps

    return rates(run, repeats=1)


def serve_cells(worlds: int, steps: int) -> None:
    """The serving mode: cells ``NAME:N`` on stdin, their rates on stdout (benchmarks/_baseline.py)."""
    _grid_loop()[1](1)  # as the grid runs
    for name in dict.fromkeys(FULL_POLICIES.values()):
        rate(name, 2, 4, 2)  # first-use costs out of the timing (k-means imports scipy)

    def measure(cell: str) -> dict[str, float]:
        name, n = cell.rsplit(":", 1)
        return rate(name, int(n), worlds, steps)

    serve(measure)


def project(steps_per_s: dict[str, float], trials: int, episode_steps: int) -> dict[str, Any]:
    """Wall time of the full grid from measured world steps/s: per cell, in one process and dealt to two."""
    xs = np.array(MEASURED_SIZES, dtype=float)
    cell_s = {}
    for grid_name, measured in FULL_POLICIES.items():
        ys = np.array([1.0 / steps_per_s[f"{measured}_n{n}"] for n in MEASURED_SIZES])
        for n in FULL_SIZES:
            cell_s[f"{grid_name}_n{n}"] = float(np.interp(n, xs, ys)) * trials * episode_steps
    loads = [0.0, 0.0]
    for s in sorted(cell_s.values(), reverse=True):
        loads[loads.index(min(loads))] += s
    return {"one_process_s": round(sum(cell_s.values()), 1), "two_processes_s": round(max(loads), 1),
            "per_policy_s": {p: round(sum(cell_s[f"{p}_n{n}"] for n in FULL_SIZES), 1) for p in FULL_POLICIES}}


def two_process_plan(steps_per_s: dict[str, float]) -> list[str]:
    """The fleet sizes each of two sweep processes takes (balanced by projected time), for the lead's command."""
    xs = np.array(MEASURED_SIZES, dtype=float)
    per_size = {n: sum(float(np.interp(n, xs, [1.0 / steps_per_s[f"{m}_n{k}"] for k in MEASURED_SIZES]))
                       for m in FULL_POLICIES.values()) for n in FULL_SIZES}
    groups: list[list[int]] = [[], []]
    loads = [0.0, 0.0]
    for n in sorted(per_size, key=per_size.get, reverse=True):
        i = loads.index(min(loads))
        groups[i].append(n)
        loads[i] += per_size[n]
    return [",".join(map(str, sorted(g))) for g in groups]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--worlds", type=int, default=200)
    p.add_argument("--steps", type=int, default=100, help="at least 50: k-means replans every 50 steps")
    p.add_argument("--trials", type=int, default=2000)
    p.add_argument("--episode-steps", type=int, default=1500)
    p.add_argument("--rounds", type=int, default=3, help="interleaved rounds [3]")
    p.add_argument("--baseline-tree", type=Path, default=BASELINE_TREE, help=f"baseline checkout [{BASELINE_TREE}]")
    p.add_argument("--serve", action="store_true", help=argparse.SUPPRESS)  # measure cells named on stdin
    args = parse_args(p)
    if args.serve:
        serve_cells(args.worlds, args.steps)
        return
    load_before = load_average()
    cells = [f"{name}:{n}" for name in dict.fromkeys(FULL_POLICIES.values()) for n in MEASURED_SIZES]
    runs = interleaved(Path(__file__).resolve(), ["--worlds", str(args.worlds), "--steps", str(args.steps)], cells,
                       args.rounds, args.baseline_tree)
    figures = {cell.replace(":", "_n"): f for cell, f in paired(runs).items()}
    for key, f in figures.items():
        print(f"{key:>14}: baseline {f['wall']['baseline_median']:9.0f}, now {f['wall']['current_median']:9.0f} "
              f"world steps/s; median paired ratio {f['wall']['median_paired_ratio']:.2f} by the clock, "
              f"{f['cpu']['median_paired_ratio']:.2f} by CPU time")
    grid = {clock: _grid(figures, clock, args.trials, args.episode_steps) for clock in ("wall", "cpu")}
    for clock, g in grid.items():
        print(f"full grid by {clock}: baseline {g['baseline']['two_processes_s'] / 60:.1f} min, now "
              f"{g['current']['two_processes_s'] / 60:.1f} min in two processes "
              f"({g['current']['one_process_s'] / 60:.1f} in one); now / baseline {g['ratio']:.2f}; the issue's "
              f"38 min x ratio = {38 * g['ratio']:.1f} min (target 25)")
    plan = two_process_plan({k: f["cpu"]["current_median"] for k, f in figures.items()})
    print(f"two processes: --uavs {plan[0]} and --uavs {plan[1]}")
    path = write("sweep", {
        "baseline_commit": tree_commit(args.baseline_tree), "commit": tree_commit(HERE_TREE),
        "rounds": args.rounds, "worlds": args.worlds, "steps": args.steps,
        "load_average_before": load_before, "load_average_after": load_average(),
        "world_steps_per_s": figures,
        "full_grid": {"sizes": list(FULL_SIZES), "policies": list(FULL_POLICIES), "trials": args.trials,
                      "episode_steps": args.episode_steps,
                      "world_steps": len(FULL_POLICIES) * len(FULL_SIZES) * args.trials * args.episode_steps,
                      "by_clock": grid, "two_process_uavs": plan, "target_min": 25},
    })
    print(f"wrote {path}")


def _grid(figures: dict[str, Any], clock: str, trials: int, episode_steps: int) -> dict[str, Any]:
    """The full grid projected from one clock's figures for both trees, and the ratio of their two-process times
    (this tree's rate per cell: the baseline's median times the median of the cell's paired ratios)."""
    base = {k: f[clock]["baseline_median"] for k, f in figures.items()}
    cur = {k: f[clock]["baseline_median"] * f[clock]["median_paired_ratio"] for k, f in figures.items()}
    out = {"baseline": project(base, trials, episode_steps), "current": project(cur, trials, episode_steps)}
    out["ratio"] = out["current"]["two_processes_s"] / out["baseline"]["two_processes_s"]
    return out


if __name__ == "__main__":
    main()
