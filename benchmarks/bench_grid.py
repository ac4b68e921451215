"""The letter's grid by the clock, this tree against the baseline commit: the real ``uav-eval grid`` processes on a
share of the trials, fleet size by fleet size in alternating order, and the full grid's wall time projected from it.

    python benchmarks/bench_grid.py                  # 200 of the 2,000 trials: writes runs/bench-*/grid.json
    python benchmarks/bench_grid.py --trials 100 --sizes 2,6,12 --baseline-tree /work/base-0e55c1f

Each size runs all 8 policies for ``--trials`` episodes of 1,500 steps in one grid process of each tree (the
baseline's ``python -m policies.sweep``, this tree's ``python -m policies.evaluation.grid``; ``PYTHONPATH`` picks
the tree), one after the other, the order flipping from size to size, each into a fresh output folder. Per size and
tree: wall and CPU seconds of the process. The projection scales each size by 2,000 / ``--trials`` and deals the
sizes to two processes, as the README's two-process command does (the heaviest first, to the less loaded), whose
longer one is the full grid's clock: an estimate (two processes on two cores share the memory bus, and a batch of
``--trials`` worlds steps a little less efficiently than one of 500). Target (issue 18): the full grid in at most
25 minutes by the clock on this machine's two cores. Prints figures; asserts nothing about time.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _baseline import BASELINE_TREE, HERE_TREE, load_average, tree_commit  # noqa: E402
from _common import parse_args, write  # noqa: E402

POLICIES = "mad-ddqn,mad-ddqn-letter,random,hover,climb,grid,kmeans,maddpg"
FULL_TRIALS, EPISODE_STEPS = 2000, 1500


def run_grid(tree: Path, baseline: bool, n: int, trials: int, steps: int, batch: int) -> dict[str, float]:
    """One grid process of ``tree`` for fleet size ``n``: its wall and CPU seconds."""
    module = "policies.sweep" if baseline else "policies.evaluation.grid"
    env = {**os.environ, "PYTHONPATH": str(tree)}
    with tempfile.TemporaryDirectory(prefix="bench-grid-") as out:
        cmd = [sys.executable, "-m", module, "--policy", POLICIES, "--uavs", str(n), "--episodes", str(trials),
               "--steps", str(steps), "--batch", str(batch), "--seed", "0", "--out", out, "--no-progress"]
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        started = time.perf_counter()
        subprocess.run(cmd, env=env, cwd=tree, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        wall = time.perf_counter() - started
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return {"wall_s": round(wall, 2), "cpu_s": round(after.ru_utime + after.ru_stime - before.ru_utime
                                                      - before.ru_stime, 2)}


def two_processes_s(per_size_s: dict[int, float]) -> float:
    """The clock of the sizes dealt to two processes (heaviest first, to the less loaded one)."""
    loads = [0.0, 0.0]
    for s in sorted(per_size_s.values(), reverse=True):
        loads[loads.index(min(loads))] += s
    return max(loads)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", type=int, default=200, help="episodes per cell [200 of the grid's 2,000]")
    p.add_argument("--sizes", default="2,4,6,8,10,12", help="fleet sizes [2,4,6,8,10,12]")
    p.add_argument("--steps", type=int, default=EPISODE_STEPS, help="steps per episode [1500]")
    p.add_argument("--batch", type=int, default=500, help="worlds stepped together [500, the grid's]")
    p.add_argument("--baseline-tree", type=Path, default=BASELINE_TREE, help=f"baseline checkout [{BASELINE_TREE}]")
    args = parse_args(p)
    sizes = [int(x) for x in args.sizes.split(",")]
    load_before = load_average()
    trees = {"baseline": args.baseline_tree, "current": HERE_TREE}
    runs: dict[str, dict[int, dict[str, float]]] = {"baseline": {}, "current": {}}
    for i, n in enumerate(sizes):
        for name in (("baseline", "current") if i % 2 == 0 else ("current", "baseline")):
            runs[name][n] = run_grid(trees[name], name == "baseline", n, args.trials, args.steps, args.batch)
            print(f"{n} UAVs, {name}: {runs[name][n]['wall_s']:.1f} s by the clock, {runs[name][n]['cpu_s']:.1f} s CPU",
                  flush=True)
    scale = FULL_TRIALS / args.trials * EPISODE_STEPS / args.steps
    projected = {name: {"one_process_s": round(sum(r["wall_s"] for r in per.values()) * scale, 1),
                        "two_processes_s": round(two_processes_s({n: r["wall_s"] * scale for n, r in per.items()}), 1)}
                 for name, per in runs.items()}
    ratios = {n: round(runs["baseline"][n]["wall_s"] / runs["current"][n]["wall_s"], 3) for n in sizes}
    for name, proj in projected.items():
        print(f"{name}: full grid projected {proj['two_processes_s'] / 60:.1f} min by the clock in two processes "
              f"({proj['one_process_s'] / 60:.1f} min in one)")
    print(f"speed-up per size (baseline / current, by the clock): {ratios}")
    record = {"baseline_commit": tree_commit(args.baseline_tree), "commit": tree_commit(HERE_TREE),
              "trials": args.trials, "steps": args.steps, "batch": args.batch, "sizes": sizes, "policies": POLICIES,
              "load_average_before": load_before, "load_average_after": load_average(), "per_size": runs,
              "speedup_per_size": ratios, "projected_full_grid": projected, "target_two_processes_s": 25 * 60}
    print(f"wrote {write('grid', record)}")


if __name__ == "__main__":
    main()
