"""Our training step side by side with the authors' code and with a baseline commit (issue 18, item 3: 6x).

    python benchmarks/bench_authors.py --authors-dir DIR --baseline /work/base-0e55c1f [--threads 2]
                                          # writes runs/bench-*/authors_tT.json (or --update)

DIR holds the authors' DDQAgent.py, DeepQNetwork.py and replay_memory.py (tunjiomoniwa/DMARL, folder
"MAD_DDQN and CMAD_DDQN_Collaborative_Variants"); their code is never part of this repository. A ``shims.py`` in
DIR, if there is one, runs first (for what this machine lacks, e.g. numpy 2's missing ``np.bool`` or a stand-in
for tensorboard's SummaryWriter, which their agents construct). Without DIR the authors' side is not measured.
``--baseline ROOT``: a checkout of an earlier commit of this project, whose ``policies`` runs the same steps.

Each side is a worker process (this script with ``--worker``, ``PYTHONPATH`` set to its checkout) that builds its
learner once and then times, on request, one round of steps; the main process asks the sides in alternating order,
so that every round measures them all within seconds of each other on a shared machine. Figures: the median over
rounds of ms per step of each side, and the median of the paired per-round ratios.

- authors (4 UAVs): each of their 4 ``DoubleDQAgent`` stores its transition, then learns once from a batch of 1024
  (their main loop's values; their environment and per-step tensorboard log left out).
- ours / baseline, ``store_learn``: the same with our fleet learner (``StackedDDQN``, the fleet's
  ``ReplayMemory``); ``whole``: act, environment step (the letter's world, 1 world), store, learn: a whole step of
  ``policies.training.train``'s loop, at 4 UAVs and (``--uavs6``) 6, from which the paper's budget (250 x 1500
  steps) at 6 UAVs is projected.

Every memory is first filled to its 10,000 transitions with the same random data. Asserts nothing about time.
"""

from __future__ import annotations

import argparse
import os
import runpy
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

N_OBS, N_ACTIONS, CAPACITY, BATCH = 5, 7, 10_000, 1024
AUTHORS_FILES = ("DDQAgent.py", "DeepQNetwork.py", "replay_memory.py")
PAPER_STEPS = 250 * 1500
ROOT = Path(__file__).resolve().parent.parent


def transitions(n_uavs: int, steps: int, seed: int) -> list[tuple[np.ndarray, ...]]:
    """``steps`` random fleet transitions (obs [N, 5], actions [N], rewards [N], next obs [N, 5], dones [N])."""
    rng = np.random.default_rng(seed)
    return [(rng.random((n_uavs, N_OBS), dtype=np.float32), rng.integers(0, N_ACTIONS, n_uavs),
             rng.normal(size=n_uavs).astype(np.float32), rng.random((n_uavs, N_OBS), dtype=np.float32),
             rng.random(n_uavs) < 0.01) for _ in range(steps)]


class Ours:
    """Store + learn of the fleet learner of the checkout on the path, and act + env step + store + learn."""

    def __init__(self, n_uavs: int, fill: list[tuple[np.ndarray, ...]]):
        from policies.env import BatchedFleetEnv
        from policies.training.config import TrainConfig
        from policies.training.learner import StackedDDQN
        from policies.training.replay import ReplayMemory
        from policies.training.setups import setup_training
        from sim_bridge.world import load_scenario

        config = TrainConfig(**setup_training("authors"))  # their target copy (1000) and RMSprop eps (0.01)
        assert (config.learning_rate, config.gamma, config.batch_size, config.replay_capacity) == (1e-4, 0.95, BATCH,
                                                                                                    CAPACITY)
        self.learner = StackedDDQN(n_uavs, N_OBS, N_ACTIONS, config)
        self.memory = ReplayMemory(CAPACITY, n_uavs, N_OBS, np.random.default_rng(1))
        for t in fill:
            self.memory.add(*t)
        self.env = BatchedFleetEnv(load_scenario(overrides={"uav.count": n_uavs}), n_worlds=1, seed=0)
        self.obs = self.env.reset(0)
        self.rng = np.random.default_rng(2)

    def store_learn(self, t: tuple[np.ndarray, ...]) -> None:
        self.memory.add(*t)
        self.learner.update(self.memory.sample(BATCH))

    def whole(self, _t) -> None:
        actions = self.learner.act_batch(self.obs, 0.5, self.rng)
        next_obs, reward, terminated, truncated, _ = self.env.step(actions)
        self.memory.add(self.obs[0], actions[0], reward[0], next_obs[0], terminated[0])
        self.learner.update(self.memory.sample(BATCH))
        self.obs = self.env.reset(0) if truncated.all() or terminated.all() else next_obs


class Authors:
    """Their 4 DoubleDQAgent with the values of their main loop (MAIN_MAD_DDQN_Indirect_Communication_Variant)."""

    def __init__(self, folder: Path, n_uavs: int, fill: list[tuple[np.ndarray, ...]]):
        if (folder / "shims.py").exists():
            runpy.run_path(str(folder / "shims.py"))
        sys.path.insert(0, str(folder))
        from DDQAgent import DoubleDQAgent  # (their module, from DIR)

        self._scratch = tempfile.TemporaryDirectory(prefix="dmarl_")  # their checkpoint_dir, never written here
        self.agents = [DoubleDQAgent(lr=0.0001, gamma=0.95, obs_dims=N_OBS, num_actions=N_ACTIONS,
                                     mem_size=CAPACITY, mini_batchsize=BATCH, epsilon_dec=1 / 250,
                                     env_name="Multi_UAVBS_Deployment", algo_name="DoubleDQAgent", epsilon=1,
                                     epsilon_min=0.1, checkpoint_dir=self._scratch.name) for _ in range(n_uavs)]
        for t in fill:
            self.store(t)

    def store(self, t: tuple[np.ndarray, ...]) -> None:
        obs, actions, rewards, next_obs, dones = t
        for j, agent in enumerate(self.agents):
            agent.store_memory(obs[j], actions[j], rewards[j], next_obs[j], dones[j])

    def store_learn(self, t: tuple[np.ndarray, ...]) -> None:
        self.store(t)
        for agent in self.agents:
            agent.learn()


def worker(args: argparse.Namespace) -> None:
    """Build one side, then answer each mode name read from stdin with its ms per step over ``--steps`` steps."""
    import torch

    torch.set_num_threads(args.threads)
    try:
        from policies.training.train import tune_malloc
    except ImportError:
        tune_malloc = None
    if tune_malloc is not None:
        tune_malloc()
    fill, data = transitions(args.uavs, CAPACITY, 0), transitions(args.uavs, args.steps, 1)
    side = Authors(args.authors_dir, args.uavs, fill) if args.worker == "authors" else Ours(args.uavs, fill)
    for mode in ("store_learn", "whole"):
        if hasattr(side, mode):
            for t in data[:5]:  # warm up
                getattr(side, mode)(t)
    print("ready", flush=True)
    for line in sys.stdin:
        step = getattr(side, line.strip())
        start = time.perf_counter()
        for t in data:
            step(t)
        print(1e3 * (time.perf_counter() - start) / len(data), flush=True)


class Side:
    """A worker process: ``name`` (e.g. ``ours_n4``) timing ``modes`` of ``kind`` with ``PYTHONPATH=root``."""

    def __init__(self, name: str, kind: str, root: Path, uavs: int, modes: list[str], args: argparse.Namespace):
        self.name, self.modes = name, modes
        cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", kind, "--uavs", str(uavs), "--threads",
               str(args.threads), "--steps", str(args.steps)]
        if args.authors_dir is not None:
            cmd += ["--authors-dir", str(args.authors_dir)]
        env = {**os.environ, "PYTHONPATH": str(root)}
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env,
                                     cwd=str(root))
        self._expect("ready")

    def _expect(self, word: str) -> None:
        while True:
            line = self.proc.stdout.readline()
            if not line:
                raise RuntimeError(f"worker {self.name} ended before saying {word!r}")
            if line.strip() == word:
                return

    def time(self, mode: str) -> float:
        self.proc.stdin.write(mode + "\n")
        self.proc.stdin.flush()
        return float(self.proc.stdout.readline())

    def close(self) -> None:
        self.proc.stdin.close()
        try:
            self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()




def measure(sides: list[Side], rounds: int) -> dict[str, list[float]]:
    """ms per step of every (side, mode), round after round, the order of the sides reversed every other round."""
    times: dict[str, list[float]] = {f"{s.name}_{m}": [] for s in sides for m in s.modes}
    for r in range(rounds):
        for side in sides if r % 2 == 0 else sides[::-1]:
            for mode in side.modes:
                times[f"{side.name}_{mode}"].append(side.time(mode))
        print(f"round {r + 1}/{rounds}: " + ", ".join(f"{k} {v[-1]:.2f}" for k, v in times.items()), flush=True)
    return times


def paired(times: dict[str, list[float]], slow: str, fast: str) -> float:
    """Median over rounds of ``slow / fast`` (above 1: ``fast`` is faster)."""
    return statistics.median(a / b for a, b in zip(times[slow], times[fast], strict=True))


def start_sides(args: argparse.Namespace) -> list[Side]:
    sides = []
    uav_counts = (4, 6) if args.uavs6 else (4,)
    for n in uav_counts:
        modes = ["store_learn", "whole"] if n == 4 else ["whole"]
        sides.append(Side(f"ours_n{n}", "ours", ROOT, n, modes, args))
        if args.baseline is not None:
            sides.append(Side(f"baseline_n{n}", "ours", args.baseline, n, modes, args))
    if args.authors_dir is not None:
        sides.append(Side("authors_n4", "authors", ROOT, 4, ["store_learn"], args))
    return sides


def figures_of(times: dict[str, list[float]], args: argparse.Namespace) -> dict[str, object]:
    figures: dict[str, object] = {
        "measured": "ms per fleet step, batch 1024, memories full (10,000); each side in its own worker process, "
                    "sides interleaved round by round (order reversed every other round); medians over rounds, "
                    "ratios paired per round. store_learn: store the fleet's transitions, learn once per agent; "
                    "whole: act, environment step (letter's world, 1 world), store, learn (policies.training.train's "
                    "loop). "
                    "The authors' figure leaves out their environment and per-step log().",
        "threads": args.threads, "rounds": args.rounds, "steps_per_round": args.steps,
        "target_ratio_authors_to_ours_whole_n4": 6.0,
        "ms_median": {k: statistics.median(v) for k, v in times.items()},
    }
    ratios = {}
    if args.authors_dir is not None:
        for mine in ("ours_n4_store_learn", "ours_n4_whole", "baseline_n4_store_learn", "baseline_n4_whole"):
            if mine in times:
                ratios[f"authors_n4_store_learn / {mine}"] = paired(times, "authors_n4_store_learn", mine)
        figures["authors_dir"] = str(args.authors_dir)
    if args.baseline is not None:
        from _baseline import tree_commit  # (main put benchmarks/ on the path)

        figures["baseline_commit"] = tree_commit(args.baseline)
        for key in times:
            if key.startswith("ours_"):
                ratios[f"{key.replace('ours_', 'baseline_')} / {key}"] = paired(times, key.replace("ours_",
                                                                                                   "baseline_"), key)
    figures["paired_ratio_median"] = ratios
    if "ours_n6_whole" in times:
        figures["paper_budget_n6_minutes"] = {
            side: PAPER_STEPS * statistics.median(times[f"{side}_n6_whole"]) / 1e3 / 60
            for side in ("ours", "baseline") if f"{side}_n6_whole" in times}
        figures["paper_budget_target_minutes"] = 25.0
    return figures


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--authors-dir", type=Path, help="folder with the authors' " + ", ".join(AUTHORS_FILES))
    p.add_argument("--baseline", type=Path, metavar="ROOT", help="checkout of a baseline commit of this project")
    p.add_argument("--uavs6", action="store_true", help="also time the whole step at 6 UAVs (the paper's budget)")
    p.add_argument("--threads", type=int, default=1, help="torch threads of every side [1]")
    p.add_argument("--rounds", type=int, default=25, help="alternating timing rounds")
    p.add_argument("--steps", type=int, default=10, help="steps per side, mode and round (few: on a shared "
                   "machine the sides then run seconds apart, so that each round's ratio compares like with like)")
    p.add_argument("--worker", choices=("ours", "authors"), help=argparse.SUPPRESS)
    p.add_argument("--uavs", type=int, default=4, help=argparse.SUPPRESS)
    if "--worker" in sys.argv:
        worker(p.parse_args())
        return
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from _common import parse_args, write

    args = parse_args(p)
    if args.authors_dir is not None:
        missing = [f for f in AUTHORS_FILES if not (args.authors_dir / f).exists()]
        if missing:
            p.error(f"--authors-dir {args.authors_dir}: missing {', '.join(missing)}")
    load_before = os.getloadavg()
    sides = start_sides(args)
    try:
        times = measure(sides, args.rounds)
    finally:
        for side in sides:
            side.close()
    figures = figures_of(times, args)
    figures["load_average_1_5_15_min"] = {"before": load_before, "after": os.getloadavg()}  # a shared machine
    for key, value in figures["ms_median"].items():
        print(f"{key}: {value:.2f} ms per step (median of {args.rounds} rounds)")
    for key, value in figures["paired_ratio_median"].items():
        print(f"{key}: {value:.2f}x (median of paired ratios)")
    for side, minutes in figures.get("paper_budget_n6_minutes", {}).items():
        print(f"paper budget at 6 UAVs, {side}: {minutes:.1f} min (target 25)")
    print(f"wrote {write(f'authors_t{args.threads}', figures)}")


if __name__ == "__main__":
    main()
