"""Our learner side by side with the authors' code, 4 UAVs, the paper's values (issue 10, speed: target 6x).

    python benchmarks/bench_authors.py --authors-dir DIR    # writes runs/bench-*/authors.json (or --update)

DIR holds the authors' DDQAgent.py, DeepQNetwork.py and replay_memory.py (tunjiomoniwa/DMARL, folder
"MAD_DDQN and CMAD_DDQN_Collaborative_Variants"); their code is never part of this repository. A ``shims.py`` in
DIR, if there is one, runs first (for what this machine lacks, e.g. a stand-in for tensorboard's SummaryWriter,
which their agents construct). Without DIR the authors' side is reported as not measured.

One step, as their main loop does it: each of the 4 agents stores its transition, then each learns once from a
batch of 1024 (theirs: 4 DoubleDQAgent, one network, optimiser and memory each; ours: StackedDDQN and the fleet's
ReplayMemory). Both memories are first filled to their 10,000 transitions with the same random data. The sides run
in alternating rounds; the figure is the median over rounds of ms per step and of the paired ratio authors / ours.
A second figure times our whole training step (act, environment step, store, learn: the pieces of
policies.training.train's loop) on the letter's world with 4 UAVs, against the same authors' store + learn, which
leaves out
their environment, so that ratio understates theirs. Asserts nothing about time.
"""

from __future__ import annotations

import argparse
import runpy
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import parse_args, write  # noqa: E402

from policies.env import BatchedFleetEnv  # noqa: E402
from policies.training.config import TrainConfig  # noqa: E402
from policies.training.learner import StackedDDQN  # noqa: E402
from policies.training.replay import ReplayMemory  # noqa: E402
from policies.training.setups import setup_training  # noqa: E402
from policies.training.train import tune_malloc  # noqa: E402
from sim_bridge.world import load_scenario  # noqa: E402

N_UAVS, OBS_DIM, N_ACTIONS, CAPACITY, BATCH = 4, 5, 7, 10_000, 1024
AUTHORS_FILES = ("DDQAgent.py", "DeepQNetwork.py", "replay_memory.py")


def transitions(steps: int, seed: int) -> list[tuple[np.ndarray, ...]]:
    """``steps`` random fleet transitions (obs [N, 5], actions [N], rewards [N], next obs [N, 5], dones [N])."""
    rng = np.random.default_rng(seed)
    return [(rng.random((N_UAVS, OBS_DIM), dtype=np.float32), rng.integers(0, N_ACTIONS, N_UAVS),
             rng.normal(size=N_UAVS).astype(np.float32), rng.random((N_UAVS, OBS_DIM), dtype=np.float32),
             rng.random(N_UAVS) < 0.01) for _ in range(steps)]


class Ours:
    """Store + learn of our fleet learner, and (``whole_step``) act + env step + store + learn as
    policies.training.train."""

    def __init__(self, fill: list[tuple[np.ndarray, ...]]):
        config = TrainConfig(**setup_training("authors"))  # their target copy (1000) and RMSprop eps (0.01)
        assert (config.learning_rate, config.gamma, config.batch_size, config.replay_capacity) == (1e-4, 0.95, BATCH,
                                                                                                    CAPACITY)
        self.learner = StackedDDQN(N_UAVS, OBS_DIM, N_ACTIONS, config)
        self.memory = ReplayMemory(CAPACITY, N_UAVS, OBS_DIM, np.random.default_rng(1))
        for t in fill:
            self.memory.add(*t)
        self.env = BatchedFleetEnv(load_scenario(overrides={"uav.count": N_UAVS}), n_worlds=1, seed=0)
        self.obs = self.env.reset(0)
        self.rng = np.random.default_rng(2)

    def step(self, t: tuple[np.ndarray, ...]) -> None:
        self.memory.add(*t)
        self.learner.update(self.memory.sample(BATCH))

    def whole_step(self, _t) -> None:
        actions = self.learner.act_batch(self.obs, 0.5, self.rng)
        next_obs, reward, terminated, truncated, _ = self.env.step(actions)
        self.memory.add(self.obs[0], actions[0], reward[0], next_obs[0], terminated[0])
        self.learner.update(self.memory.sample(BATCH))
        self.obs = self.env.reset(0) if truncated.all() or terminated.all() else next_obs


class Authors:
    """Their 4 DoubleDQAgent with the values of their main loop (MAIN_MAD_DDQN_Indirect_Communication_Variant)."""

    def __init__(self, folder: Path, fill: list[tuple[np.ndarray, ...]]):
        if (folder / "shims.py").exists():
            runpy.run_path(str(folder / "shims.py"))
        sys.path.insert(0, str(folder))
        from DDQAgent import DoubleDQAgent  # (their module, from DIR)

        self._scratch = tempfile.TemporaryDirectory(prefix="dmarl_")  # their checkpoint_dir, never written here
        self.agents = [DoubleDQAgent(lr=0.0001, gamma=0.95, obs_dims=OBS_DIM, num_actions=N_ACTIONS,
                                     mem_size=CAPACITY, mini_batchsize=BATCH, epsilon_dec=1 / 250,
                                     env_name="Multi_UAVBS_Deployment", algo_name="DoubleDQAgent", epsilon=1,
                                     epsilon_min=0.1, checkpoint_dir=self._scratch.name) for _ in range(N_UAVS)]
        for t in fill:
            self.store(t)

    def store(self, t: tuple[np.ndarray, ...]) -> None:
        obs, actions, rewards, next_obs, dones = t
        for j, agent in enumerate(self.agents):
            agent.store_memory(obs[j], actions[j], rewards[j], next_obs[j], dones[j])

    def step(self, t: tuple[np.ndarray, ...]) -> None:
        self.store(t)
        for agent in self.agents:
            agent.learn()


def ms_per_step(step, data: list[tuple[np.ndarray, ...]]) -> float:
    start = time.perf_counter()
    for t in data:
        step(t)
    return 1e3 * (time.perf_counter() - start) / len(data)


def interleaved(sides: dict[str, object], data, rounds: int) -> dict[str, list[float]]:
    times: dict[str, list[float]] = {name: [] for name in sides}
    for step in sides.values():
        ms_per_step(step, data[:3])  # warm up
    names = list(sides)
    for r in range(rounds):
        for name in names if r % 2 == 0 else names[::-1]:
            times[name].append(ms_per_step(sides[name], data))
    return times


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--authors-dir", type=Path, help="folder with the authors' " + ", ".join(AUTHORS_FILES))
    p.add_argument("--threads", type=int, default=1, help="torch threads [1]")
    p.add_argument("--rounds", type=int, default=9, help="alternating timing rounds")
    p.add_argument("--steps", type=int, default=40, help="steps per side and round")
    args = parse_args(p)
    torch.set_num_threads(args.threads)
    tune_malloc()
    fill, data = transitions(CAPACITY, 0), transitions(args.steps, 1)
    ours = Ours(fill)
    sides: dict[str, object] = {"ours_store_learn": ours.step, "ours_whole_step": ours.whole_step}
    missing = [] if args.authors_dir is None else [f for f in AUTHORS_FILES if not (args.authors_dir / f).exists()]
    measured = args.authors_dir is not None and not missing
    if measured:
        sides["authors_store_learn"] = Authors(args.authors_dir, fill).step
    times = interleaved(sides, data, args.rounds)
    figures: dict[str, object] = {
        "measured": "ms per fleet step, 4 UAVs, batch 1024, memories full (10,000): store the 4 transitions, then "
                    "learn once per agent. ours_whole_step adds acting and the environment step (letter's world, 4 "
                    "UAVs, 1 world), as policies.training.train's loop; the authors' figure leaves out their "
                    "environment and their per-step log() (tensorboard). Medians over alternating rounds; ratios "
                    "paired per round.",
        "threads": args.threads, "rounds": args.rounds, "steps_per_round": args.steps,
        "target_ratio_authors_to_ours": 6.0, "issue_figures": {"authors_ms": 15.3, "ours_ms": 4.0, "ratio": 3.8}}
    for name, v in times.items():
        figures[f"{name}_ms_median"] = statistics.median(v)
        print(f"{name}: {statistics.median(v):.2f} ms per step (median of {len(v)} rounds)")
    if measured:
        for ours_name in ("ours_store_learn", "ours_whole_step"):
            ratio = statistics.median(a / o for a, o in zip(times["authors_store_learn"], times[ours_name],
                                                           strict=True))
            figures[f"ratio_authors_store_learn_to_{ours_name}_median"] = ratio
            print(f"authors' store + learn / {ours_name}: {ratio:.2f}x (target 6x)")
        figures["authors_dir"] = str(args.authors_dir)
    else:
        why = "no --authors-dir" if args.authors_dir is None else f"missing in {args.authors_dir}: {', '.join(missing)}"
        figures["authors_store_learn"] = f"not measured ({why})"
        print(f"authors' code: not measured ({why})")
    print(f"wrote {write('authors', figures)}")


if __name__ == "__main__":
    main()
