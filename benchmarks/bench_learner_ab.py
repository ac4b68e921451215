"""The learner's update, hand-written backward and RMSprop against autograd and torch.optim.RMSprop (issue 10, speed).

    python benchmarks/bench_learner_ab.py [--threads 1,2]     # writes runs/bench-*/learner_ab.json (or --update)

Both sides hold the same stacked parameters (weights ``[N, in, out]``, biases ``[N, 1, out]``, ``bmm`` per layer),
compute the same Double DQN target and the same loss (sum over agents of each agent's mean squared TD error), and
step RMSprop with the config's lr, alpha and eps. They are first checked to give the same weights after a few
updates from the same start, then timed in alternating rounds on the same batches; the figure is the median over
rounds of the paired ratio hand-written / autograd in learning steps per second (above 1: hand-written faster).
Asserts nothing about time.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import parse_args, write  # noqa: E402

from policies.training.config import TrainConfig  # noqa: E402
from policies.training.learner import StackedDDQN, StackedQNetwork  # noqa: E402
from policies.training.replay import ReplayBatch, ReplayMemory  # noqa: E402
from policies.training.train import tune_malloc  # noqa: E402


def _forward(weights: list[torch.Tensor], biases: list[torch.Tensor], x: torch.Tensor) -> torch.Tensor:
    last = len(weights) - 1
    for i, (w, b) in enumerate(zip(weights, biases, strict=True)):
        x = torch.bmm(x, w) + b  # (as StackedQNetwork: baddbmm with a broadcast bias is slower)
        if i < last:
            x = torch.relu(x)
    return x


class AutogradStackedDDQN:
    """The B side: StackedDDQN's parameters and target, with autograd's backward and ``torch.optim.RMSprop``."""

    def __init__(self, start: StackedDDQN, foreach: bool):
        c = start.config
        self.config = c
        self.weights = [w.clone().requires_grad_() for w in start.online.weights]
        self.biases = [b.clone().requires_grad_() for b in start.online.biases]
        self.target = StackedQNetwork([w.clone() for w in start.target.weights],
                                      [b.clone() for b in start.target.biases])
        self.optimizer = torch.optim.RMSprop(self.weights + self.biases, lr=c.learning_rate, alpha=c.rmsprop_alpha,
                                             eps=c.rmsprop_eps, foreach=foreach)
        self.learning_steps = 0

    def update(self, batch: ReplayBatch) -> float:
        obs, actions, rewards, next_obs, dones = (torch.from_numpy(np.ascontiguousarray(x)) for x in batch)
        with torch.no_grad():
            best = _forward(self.weights, self.biases, next_obs).argmax(dim=-1, keepdim=True)
            y = rewards + self.config.gamma * (1.0 - dones) * self.target(next_obs).gather(-1, best).squeeze(-1)
        q = _forward(self.weights, self.biases, obs).gather(-1, actions.unsqueeze(-1)).squeeze(-1)
        loss = torch.square(q - y).mean(dim=1).sum()
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        self.learning_steps += 1
        if self.learning_steps % self.config.target_update_every == 0:
            with torch.no_grad():
                for mine, online in zip(self.target.weights + self.target.biases, self.weights + self.biases,
                                        strict=True):
                    mine.copy_(online)
        return float(loss.detach())


def batches(n_agents: int, config: TrainConfig, count: int) -> list[ReplayBatch]:
    rng = np.random.default_rng(0)
    memory = ReplayMemory(config.replay_capacity, n_agents, 5, rng)
    for _ in range(config.replay_capacity):
        memory.add(rng.random((n_agents, 5)), rng.integers(0, 7, n_agents), rng.normal(size=n_agents),
                   rng.random((n_agents, 5)), rng.random(n_agents) < 0.05)
    return [memory.sample(config.batch_size) for _ in range(count)]


def max_weight_difference(n_agents: int, config: TrainConfig, data: list[ReplayBatch], steps: int) -> float:
    """Largest |difference| of any online or target weight after ``steps`` updates of both sides from one start
    (learning rate raised to 1e-3 and target copies every 5 steps so that the check moves the weights).

    The two sides sum in different orders (the hand-written output layer runs transposed), so they agree to float32
    rounding, not bit for bit; the check uses the authors' RMSprop eps (0.01), since with eps 1e-8 RMSprop's first
    steps turn a rounding-level difference in a near-zero gradient into a step of about 10 x the learning rate,
    and the two trajectories part (as any change of summation order would make them)."""
    config = TrainConfig(batch_size=config.batch_size, learning_rate=1e-3, target_update_every=5, seed=config.seed,
                         rmsprop_eps=0.01)
    hand = StackedDDQN(n_agents, 5, 7, config)
    auto = AutogradStackedDDQN(hand, foreach=True)
    for t in range(steps):
        loss_hand, loss_auto = hand.update(data[t % len(data)]), auto.update(data[t % len(data)])
        if abs(loss_hand - loss_auto) > 1e-4 * abs(loss_auto):
            raise AssertionError(f"losses differ at step {t}: {loss_hand} vs {loss_auto}")
    pairs = zip(hand.online.weights + hand.online.biases + hand.target.weights + hand.target.biases,
                auto.weights + auto.biases + auto.target.weights + auto.target.biases, strict=True)
    return max(float((a - b.detach()).abs().max()) for a, b in pairs)


def steps_per_s(learner, data: list[ReplayBatch], steps: int) -> float:
    start = time.perf_counter()
    for t in range(steps):
        learner.update(data[t % len(data)])
    return steps / (time.perf_counter() - start)


def ab(n_agents: int, config: TrainConfig, data: list[ReplayBatch], rounds: int, steps: int) -> dict[str, float]:
    hand = StackedDDQN(n_agents, 5, 7, config)
    sides = {"hand_written": hand, "autograd_foreach": AutogradStackedDDQN(hand, foreach=True),
             "autograd_loop": AutogradStackedDDQN(hand, foreach=False)}
    rates: dict[str, list[float]] = {name: [] for name in sides}
    for learner in sides.values():
        steps_per_s(learner, data, 5)  # warm up
    names = list(sides)
    for r in range(rounds):
        for name in names[r % len(names):] + names[:r % len(names)]:  # rotate who goes first
            rates[name].append(steps_per_s(sides[name], data, steps))
    out: dict[str, float] = {f"{name}_median_steps_per_s": statistics.median(v) for name, v in rates.items()}
    for name in ("autograd_foreach", "autograd_loop"):
        paired = [h / a for h, a in zip(rates["hand_written"], rates[name], strict=True)]
        out[f"ratio_hand_written_to_{name}_median"] = statistics.median(paired)
        out[f"ratio_hand_written_to_{name}_min_max"] = [min(paired), max(paired)]
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--threads", default="1,2", help="torch thread counts, comma-separated")
    p.add_argument("--rounds", type=int, default=9, help="alternating timing rounds per N and thread count")
    p.add_argument("--steps", type=int, default=30, help="learning steps per side and round")
    args = parse_args(p)
    tune_malloc()
    config = TrainConfig()
    figures: dict[str, object] = {
        "measured": "one Double DQN learning step on a sampled batch [N, 1024, ...] (targets, forward, backward, "
                    "RMSprop step): StackedDDQN.update (hand-written backward and RMSprop) against autograd with "
                    "torch.optim.RMSprop (foreach and for-loop) over the same stacked bmm parameters; paired ratio "
                    "per round (hand-written steps/s over autograd steps/s), median over rounds",
        "batch_size": config.batch_size, "rounds": args.rounds, "steps_per_round": args.steps,
        "torch": torch.__version__}
    for threads in (int(t) for t in args.threads.split(",")):
        torch.set_num_threads(threads)
        for n in (4, 6, 12):
            data = batches(n, config, 8)
            diff = max_weight_difference(n, config, data, 20)
            result = {"max_abs_weight_difference_after_20_updates": diff, **ab(n, config, data, args.rounds,
                                                                                 args.steps)}
            figures[f"t{threads}_n{n}"] = result
            print(f"threads={threads} N={n:2d}: hand-written {result['hand_written_median_steps_per_s']:6.1f}, "
                  f"autograd foreach {result['autograd_foreach_median_steps_per_s']:6.1f}, "
                  f"loop {result['autograd_loop_median_steps_per_s']:6.1f} steps/s; median ratio hand/foreach "
                  f"{result['ratio_hand_written_to_autograd_foreach_median']:.3f}, hand/loop "
                  f"{result['ratio_hand_written_to_autograd_loop_median']:.3f}; max |dw| after 20 updates {diff:.1e}")
    print(f"wrote {write('learner_ab', figures)}")


if __name__ == "__main__":
    main()
