"""Does the letter's reward rank policies by energy efficiency? Its terms under fixed policies, frozen and greedy.

    python -m research.reward_diagnosis [--uavs 2,4,6] [--worlds 32] [--steps 1500] [--seed 7]

For each policy (random, hover, climb, grid, the shipped checkpoints) on the same seeded worlds: the episode EE, the
mean reward of eq. 10-11 and of each of its three terms after the fleet is deployed (steps after ``--settle``), the
share of steps whose cooperative term is -1, and the mean reward with the authors' tie rule (0 on a tie). Under
random play it also reports the share of the reward's variance that the agent's own action explains (between-action
variance of the mean reward over the total). Prints a markdown table and writes JSON with ``--json``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from policies.baselines import make_baseline
from policies.checkpoint import CheckpointError, load_policy, shipped_policy_path
from policies.env import BatchedFleetEnv
from policies.mdp import N_ACTIONS
from policies.seeding import derive_seed
from sim_bridge.world import load_scenario


def reward_terms(env: BatchedFleetEnv, policy, steps: int, settle: int, seed: int) -> dict[str, float]:
    env = BatchedFleetEnv(env.scenario, n_worlds=env.n_worlds, spec=getattr(policy, "spec", env.spec))
    obs = env.reset(derive_seed(seed, "world"))
    sums = {k: 0.0 for k in ("reward", "coop", "omega", "own", "coop_neg", "tie", "reward_tie0")}
    count = 0
    per_action = np.zeros((N_ACTIONS, 2))  # sum, count of the reward by own action
    rewards = []
    for t in range(steps):
        actions = policy.act(obs)
        nb_prev, served_prev = env._neighbourhood_prev, env._served_prev
        e_prev = env._energy_prev
        obs, rew, *_ = env.step(actions)
        if t < settle:
            continue
        served, e_now = env._served_prev, env._energy_prev
        nb = env._neighbourhood_prev
        coop = np.where(nb > nb_prev, 1.0, -1.0)
        tot = e_now + e_prev
        omega = np.divide(e_prev - e_now, tot, out=np.zeros_like(tot), where=tot > 0)
        own = np.sign(served - served_prev)
        coop0 = np.where(nb > nb_prev, 1.0, np.where(nb < nb_prev, -1.0, 0.0))
        sums["reward"] += rew.sum()
        sums["coop"] += coop.sum()
        sums["omega"] += omega.sum()
        sums["own"] += own.sum()
        sums["coop_neg"] += (coop < 0).sum()
        sums["tie"] += (nb == nb_prev).sum()
        sums["reward_tie0"] += (coop0 + omega + own).sum()
        count += rew.size
        np.add.at(per_action, (actions.ravel(), 0), rew.ravel())
        np.add.at(per_action, (actions.ravel(), 1), 1)
        rewards.append(rew.ravel())
    out = {k: v / count for k, v in sums.items()}
    r = np.concatenate(rewards)
    means = per_action[:, 0] / np.maximum(per_action[:, 1], 1)
    weights = per_action[:, 1] / per_action[:, 1].sum()
    out["action_r2"] = float((weights * (means - r.mean()) ** 2).sum() / r.var())
    out["ee_bpj"] = float(env.episode.ee_bpj.mean())
    out["ee_sem_bpj"] = float(env.episode.ee_bpj.std(ddof=1) / np.sqrt(env.n_worlds))
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--uavs", default="2,4,6")
    p.add_argument("--worlds", type=int, default=32)
    p.add_argument("--steps", type=int, default=1500)
    p.add_argument("--settle", type=int, default=300, help="steps before the terms are counted (deployment)")
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--json", type=Path)
    args = p.parse_args(argv)
    results = {}
    print("| N | policy | EE kbit/J | mean R | coop | omega | own sign | coop=-1 share | tie share | R (tie 0) | "
          "action R^2 |\n|---|---|---|---|---|---|---|---|---|---|---|")
    for n in (int(x) for x in args.uavs.split(",")):
        scenario = load_scenario(None, {"uav.count": n})
        env = BatchedFleetEnv(scenario, n_worlds=args.worlds)
        policies = {name: make_baseline(name, seed=derive_seed(args.seed, "baseline"), spec=env.spec)
                    for name in ("random", "hover", "climb", "grid")}
        for label, prefix in (("shipped mad_ddqn", "mad_ddqn"), ("shipped letter", "mad_ddqn_letter")):
            try:
                policies[label] = load_policy(shipped_policy_path(n, prefix), n_agents=n)
            except CheckpointError:
                pass
        for name, policy in policies.items():
            r = reward_terms(env, policy, args.steps, args.settle, args.seed)
            results[f"n{n}/{name}"] = r
            print(f"| {n} | {name} | {r['ee_bpj'] / 1e3:.0f} +- {r['ee_sem_bpj'] / 1e3:.0f} | {r['reward']:+.3f} | "
                  f"{r['coop']:+.3f} | {r['omega']:+.4f} | {r['own']:+.4f} | {r['coop_neg']:.3f} | {r['tie']:.3f} | "
                  f"{r['reward_tie0']:+.3f} | {r['action_r2']:.3f} |", flush=True)
    if args.json:
        args.json.write_text(json.dumps({"args": vars(args) | {"json": str(args.json)}, "results": results},
                                        indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
