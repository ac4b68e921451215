"""Spread over training seeds: each run's chosen policy, frozen and greedy, on the same unseen worlds.

    python -m research.seeds runs/recipe/ship/difference_n6_s*  [--episodes 100]

Prints each run's EE (with its standard error over the worlds), its ratio to random and to the grid at 350 m and
at its best altitude, then the mean and the sample standard deviation over the runs. The worlds are those of
``benchmarks/eval_shipped.py`` (seed 20220808), which no training or validation run draws.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from policies.baselines import GridPolicy, RandomPolicy
from policies.baselines.grid import TUNED_ALTITUDE_M
from policies.checkpoint import load_policy
from policies.evaluation.evaluate import evaluate
from policies.mdp import AgentSpec
from sim_bridge.world import load_scenario

TEST_SEED = 20_220_808


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", type=Path)
    p.add_argument("--episodes", type=int, default=100)
    args = p.parse_args(argv)
    policies = [load_policy(run / "policy.safetensors") for run in args.runs]
    n = policies[0].n_agents
    scenario = load_scenario(None, {"uav.count": n})
    spec = AgentSpec.from_scenario(scenario)
    refs = {"random": RandomPolicy(seed=1), "grid 350 m": GridPolicy(spec, 350.0),
            f"grid {TUNED_ALTITUDE_M.get(n, 350.0):.0f} m": GridPolicy(spec, TUNED_ALTITUDE_M.get(n, 350.0))}
    ref_ee = {k: evaluate(v, scenario, episodes=args.episodes, seed=TEST_SEED)["ee_bpj"] for k, v in refs.items()}
    print(f"{n} UAVs, {args.episodes} worlds of seed {TEST_SEED}: " +
          ", ".join(f"{k} {v / 1e3:.0f} kbit/J" for k, v in ref_ee.items()))
    print("| run | seed | chosen episode | EE kbit/J | " + " | ".join(f"x {k}" for k in ref_ee) + " |")
    print("|---|---|---|---|" + "---|" * len(ref_ee))
    ees = []
    for run, policy in zip(args.runs, policies, strict=True):
        r = evaluate(policy, scenario, episodes=args.episodes, seed=TEST_SEED)
        ees.append(r["ee_bpj"])
        sel = policy.metadata.get("selection", {})
        print(f"| {run.name} | {policy.metadata.get('seed')} | {sel.get('chosen_episode')} | "
              f"{r['ee_bpj'] / 1e3:.0f} +- {r['ee_bpj_sem'] / 1e3:.0f} | " +
              " | ".join(f"{r['ee_bpj'] / v:.2f}" for v in ref_ee.values()) + " |", flush=True)
    ees = np.array(ees)
    sd = ees.std(ddof=1) if len(ees) > 1 else 0.0
    print(f"| mean over {len(ees)} seeds | | | {ees.mean() / 1e3:.0f} (sd {sd / 1e3:.0f}) | " +
          " | ".join(f"{ees.mean() / v:.2f} (sd {sd / v:.2f})" for v in ref_ee.values()) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
