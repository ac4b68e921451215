"""Shipped MAD-DDQN policies against the random and hover baselines on the same Monte-Carlo worlds.

    python benchmarks/eval_shipped.py [--episodes 500] [--steps 1500]   # writes benchmarks/results/shipped.json

Every policy runs on the same seeded worlds through the batched environment (the letter uses 2,000 Monte-Carlo
runs); reported per fleet size: episode EE, outage and energy of each policy, and MAD-DDQN's EE gain over random
and hover with a paired standard error.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import write  # noqa: E402

from policies.baselines import HoverPolicy, RandomPolicy  # noqa: E402
from policies.checkpoint import load_policy  # noqa: E402
from policies.evaluate import evaluate  # noqa: E402
from sim_bridge.world import load_scenario  # noqa: E402

CHECKPOINTS = Path(__file__).resolve().parents[1] / "policies" / "checkpoints"
SEED = 20_220_808  # evaluation worlds: never a training episode's seed (those come from SeedSequence([seed, ep]))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=500)
    p.add_argument("--steps", type=int, default=1500)
    args = p.parse_args()
    figures: dict[str, object] = {"episodes": args.episodes, "steps": args.steps, "seed": SEED}
    for path in sorted(CHECKPOINTS.glob("mad_ddqn_n*.safetensors"), key=lambda q: int(q.stem.split("_n")[-1])):
        policy = load_policy(path)
        n = policy.n_agents
        scenario = load_scenario(policy.metadata["scenario"])
        runs = {name: evaluate(pol, scenario, episodes=args.episodes, steps=args.steps, seed=SEED)
                for name, pol in (("mad_ddqn", policy), ("random", RandomPolicy(seed=1)), ("hover", HoverPolicy()))}
        entry: dict[str, object] = {"budget": policy.metadata["budget"]}
        for name, r in runs.items():
            entry[name] = {k: r[k] for k in ("ee_bpj", "ee_bpj_sem", "outage", "energy_j", "jain")}
        ours = np.array(runs["mad_ddqn"]["per_episode_ee_bpj"])
        for base in ("random", "hover"):
            diff = ours - np.array(runs[base]["per_episode_ee_bpj"])
            entry[f"ee_gain_over_{base}"] = float(ours.mean() / np.mean(runs[base]["per_episode_ee_bpj"]) - 1)
            entry[f"ee_gain_over_{base}_paired_sem_bpj"] = float(diff.std(ddof=1) / np.sqrt(len(diff)))
        figures[f"n{n}"] = entry
        print(f"N={n:2d}: MAD-DDQN {runs['mad_ddqn']['ee_bpj'] / 1e3:7.1f} kbit/J, random "
              f"{runs['random']['ee_bpj'] / 1e3:7.1f}, hover {runs['hover']['ee_bpj'] / 1e3:7.1f} "
              f"(+{100 * entry['ee_gain_over_random']:.0f} % over random); outage "
              f"{100 * runs['mad_ddqn']['outage']:.1f} / {100 * runs['random']['outage']:.1f} %; energy "
              f"{runs['mad_ddqn']['energy_j'] / 1e3:.0f} / {runs['random']['energy_j'] / 1e3:.0f} kJ")
    print(f"wrote {write('shipped', figures)}")


if __name__ == "__main__":
    main()
