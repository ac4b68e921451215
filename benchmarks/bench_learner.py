"""Learner throughput: the stacked fleet learner against a plain per-agent loop (issue: MAD-DDQN training).

    python benchmarks/bench_learner.py [--threads T]     # writes runs/bench-*/learner[_tT].json (or --update)

For N = 4, 6 and 12 agents with the paper's network (5-128-64-7) and batch (1024), both learners run on the same
sampled batches in one process. Reported: learning steps/s of each and their ratio; the floating-point work of
one learning step and the share of this machine's measured batched matrix-multiply throughput the stacked learner
reaches; and the wall time of the paper's budget (250 episodes x 1500 steps) at N = 6, projected from the measured
learning step plus the measured environment step and action selection. Asserts nothing about time.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import best_rate, parse_args, write  # noqa: E402

from policies.env import BatchedFleetEnv  # noqa: E402
from policies.training.config import TrainConfig  # noqa: E402
from policies.training.learner import PerAgentDDQN, StackedDDQN, layer_sizes  # noqa: E402
from policies.training.replay import ReplayMemory  # noqa: E402
from policies.training.train import tune_malloc  # noqa: E402
from sim_bridge.world import load_scenario  # noqa: E402


def flops_per_learning_step(n_agents: int, batch: int, sizes: list[int]) -> float:
    """Multiply-adds x 2 of one Double DQN update: three forward passes (online on s and s', target on s') and one
    backward pass (weight gradients of every layer, input gradients of all but the first)."""
    macs = sum(a * b for a, b in zip(sizes[:-1], sizes[1:], strict=True))
    first = sizes[0] * sizes[1]
    return 2.0 * batch * n_agents * (3 * macs + 2 * macs - first)


def matmul_gflops(n_agents: int, batch: int, sizes: list[int], repeats: int = 50) -> float:
    """Best batched matmul throughput over the learner's own layer shapes (what the hardware gives it)."""
    best = 0.0
    for a, b in zip(sizes[:-1], sizes[1:], strict=True):
        x, w = torch.randn(n_agents, batch, a), torch.randn(n_agents, a, b)
        for _ in range(3):
            torch.bmm(x, w)
        start = time.perf_counter()
        for _ in range(repeats):
            torch.bmm(x, w)
        best = max(best, 2.0 * n_agents * batch * a * b * repeats / (time.perf_counter() - start) / 1e9)
    return best


def learning_rates(n_agents: int, config: TrainConfig, steps: int) -> tuple[float, float]:
    rng = np.random.default_rng(0)
    memory = ReplayMemory(config.replay_capacity, n_agents, 5, rng)
    for _ in range(config.replay_capacity):
        memory.add(rng.random((n_agents, 5)), rng.integers(0, 7, n_agents), rng.normal(size=n_agents),
                   rng.random((n_agents, 5)), np.zeros(n_agents))
    batches = [memory.sample(config.batch_size) for _ in range(8)]
    stacked = StackedDDQN(n_agents, 5, 7, config)
    plain = PerAgentDDQN(n_agents, 5, 7, config, init_from=stacked.online)

    def runner(learner):
        def run() -> int:
            for t in range(steps):
                learner.update(batches[t % 8])
            return steps
        run()  # warm up
        return run

    return best_rate(runner(stacked)), best_rate(runner(plain))


def env_and_act_seconds_per_step(config: TrainConfig, steps: int = 1500) -> float:
    env = BatchedFleetEnv(n_worlds=1, seed=0)
    learner = StackedDDQN(6, 5, 7, config)
    rng = np.random.default_rng(0)
    memory = ReplayMemory(config.replay_capacity, 6, 5, rng)
    obs = env.reset(0)[0]

    def run() -> int:
        nonlocal obs
        for _ in range(steps):
            actions = learner.act(obs, 0.5, rng)
            nxt, rew, term, _, _ = env.step(actions[None])
            memory.add(obs, actions, rew[0], nxt[0], term[0])
            obs = nxt[0]
        return steps

    return 1.0 / best_rate(run)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--threads", type=int, default=torch.get_num_threads(), help="torch threads")
    p.add_argument("--steps", type=int, default=60, help="learning steps per timing run")
    args = parse_args(p)
    torch.set_num_threads(args.threads)
    tune_malloc()
    config = TrainConfig()
    figures: dict[str, object] = {"threads": args.threads, "batch_size": config.batch_size}
    for n in (4, 6, 12):
        sizes = layer_sizes(5, 7, config)
        stacked, plain = learning_rates(n, config, args.steps)
        flops = flops_per_learning_step(n, config.batch_size, sizes)
        peak = matmul_gflops(n, config.batch_size, sizes)
        share = stacked * flops / 1e9 / peak
        figures[f"n{n}"] = {"stacked_steps_per_s": stacked, "per_agent_steps_per_s": plain,
                            "ratio_stacked_to_per_agent": stacked / plain, "gflop_per_step": flops / 1e9,
                            "stacked_gflops": stacked * flops / 1e9, "matmul_gflops_measured": peak,
                            "share_of_matmul_throughput": share}
        print(f"N={n:2d}: stacked {stacked:6.1f} steps/s, per-agent loop {plain:6.1f} steps/s, ratio "
              f"{stacked / plain:4.2f}; {flops / 1e9:.3f} GFLOP/step -> {stacked * flops / 1e9:5.1f} GFLOP/s, "
              f"{100 * share:4.1f} % of the measured {peak:.0f} GFLOP/s batched matmul")
    env_s = env_and_act_seconds_per_step(config)
    steps = config.episodes * load_scenario().episode.max_steps  # the paper's budget: 250 x 1500
    learning = steps - (config.batch_size - 1)
    n6 = figures["n6"]
    projected = {"env_and_act_ms_per_step": 1e3 * env_s,
                 "stacked_minutes": (learning / n6["stacked_steps_per_s"] + steps * env_s) / 60,
                 "per_agent_minutes": (learning / n6["per_agent_steps_per_s"] + steps * env_s) / 60}
    figures["paper_budget_n6_projection"] = projected
    print(f"paper budget (250 x 1500 steps) at N=6: {projected['stacked_minutes']:.1f} min stacked, "
          f"{projected['per_agent_minutes']:.1f} min per-agent loop (env + acting {1e3 * env_s:.2f} ms/step)")
    print(f"wrote {write(f'learner_t{args.threads}', figures)}")


if __name__ == "__main__":
    main()
