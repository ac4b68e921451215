"""MAD-DDQN training loop and the ``uav-train`` command.

Reads top to bottom: build the environment, the stacked learner and the replay memory; for each episode, act
epsilon-greedily, store, learn every step once the memory holds a batch; after each episode log its metrics and
save the training state, so that a run stopped anywhere (Ctrl-C, SIGTERM, the end of a session) resumes where it
was with ``uav-train --out DIR`` again. An episode cut short is run again from its start on resume, with the
learner and memory as they were when it stopped; the budget in the metadata counts every step actually run.

Outputs in ``--out DIR``: ``policy.safetensors`` (+ ``policy.json``, the deployable policy, refreshed every
``--save-every`` episodes and at the end), ``train_state.pt`` (everything needed to resume: networks, optimiser,
replay memory, random generator, counters, the metrics so far), ``metrics.csv`` (one row per episode), and
TensorBoard event files under ``tb/`` when tensorboard is installed.
"""

from __future__ import annotations

import argparse
import csv
import ctypes
import logging
import signal
import sys
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sim_bridge.world import Scenario, ScenarioError, load_scenario, parse_override

from . import __version__
from .checkpoint import save_policy
from .config import TrainConfig
from .env import BatchedFleetEnv
from .learner import StackedDDQN
from .replay import ReplayMemory

__all__ = ["Trainer", "main"]

log = logging.getLogger(__name__)

METRIC_FIELDS = ["episode", "env_steps", "learning_steps", "epsilon", "ee_bpj", "mean_step_ee_bpj", "outage",
                 "energy_j", "jain", "mean_reward", "loss", "wall_s"]
STATE_FILE = "train_state.pt"
POLICY_FILE = "policy.safetensors"


def episode_seed(seed: int, episode: int) -> int:
    """The world seed of training episode ``episode``: distinct per episode and per run seed."""
    return int(np.random.SeedSequence([seed, episode]).generate_state(1)[0])


class Trainer:
    def __init__(self, scenario: Scenario, config: TrainConfig, out_dir: str | Path):
        self.scenario, self.config = scenario, config
        self.out = Path(out_dir)
        self.env = BatchedFleetEnv(scenario, n_worlds=1)
        n = self.env.n_agents
        self.learner = StackedDDQN(n, self.env.obs_dim, self.env.n_actions, config)
        self.rng = np.random.default_rng(config.seed)
        self.memory = ReplayMemory(config.replay_capacity, n, self.env.obs_dim, self.rng)
        self.episode = 0  # next episode to run
        self.env_steps = 0
        self.rows: list[dict[str, float]] = []
        self.wall_s = 0.0
        self.interrupted = False

    # -- state ----------------------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        replay = {k: (torch.from_numpy(v) if isinstance(v, np.ndarray) else v)
                  for k, v in self.memory.state_dict().items()}
        return {"format": "mad-ddqn-train-state", "version": 1, "config": self.config.to_dict(),
                "scenario": self.scenario.to_dict(), "learner": self.learner.state_dict(), "replay": replay,
                "rng": self.rng.bit_generator.state, "episode": self.episode, "env_steps": self.env_steps,
                "rows": self.rows, "wall_s": self.wall_s}

    def save_state(self) -> Path:
        self.out.mkdir(parents=True, exist_ok=True)
        path = self.out / STATE_FILE
        tmp = path.with_suffix(".tmp")
        torch.save(self.state_dict(), tmp)
        tmp.replace(path)
        return path

    def load_state(self, path: Path) -> None:
        state = torch.load(path, weights_only=True)
        if state.get("format") != "mad-ddqn-train-state" or state.get("version") != 1:
            raise ValueError(f"{path} is not a version-1 MAD-DDQN training state")
        # The number of episodes may grow on resume (train longer); everything else must match.
        mine = {**self.config.to_dict(), "episodes": None}
        # The saved scenario is read through load_scenario, so that keys added to the defaults since (with their
        # default values) do not count as a change.
        try:
            same_scenario = load_scenario(state["scenario"]) == self.scenario
        except ScenarioError:
            same_scenario = False
        if {**state["config"], "episodes": None} != mine or not same_scenario:
            raise ValueError(f"{path} was written for another scenario or configuration; use another --out or "
                             f"--restart to start over")
        self.learner.load_state_dict(state["learner"])
        self.memory.load_state_dict({k: (v.numpy() if torch.is_tensor(v) else v) for k, v in state["replay"].items()})
        self.rng.bit_generator.state = state["rng"]
        self.episode, self.env_steps = int(state["episode"]), int(state["env_steps"])
        self.rows, self.wall_s = list(state["rows"]), float(state["wall_s"])

    def save_policy(self) -> Path:
        last = self.rows[-10:]
        final = {k: float(np.mean([r[k] for r in last])) for k in METRIC_FIELDS[4:11]} if last else {}
        c = self.config
        metadata = {
            "agent_spec": self.env.spec.to_dict(),
            "scenario": self.scenario.to_dict(),
            "train_config": c.to_dict(),
            "budget": {"episodes_run": self.episode, "episodes_planned": c.episodes,
                       "steps_per_episode": c.steps_per_episode, "env_steps": self.env_steps,
                       "learning_steps": self.learner.learning_steps,
                       "paper_budget": self.episode >= 250 and c.steps_per_episode >= 1500,
                       "wall_s": round(self.wall_s, 1)},
            "seed": c.seed,
            "final_metrics": {"window_episodes": len(last), **final},
            "package_version": __version__,
            "created": datetime.now(UTC).isoformat(timespec="seconds"),
        }
        return save_policy(self.out / POLICY_FILE, self.learner.online.numpy_layers(), metadata)

    # -- the loop -------------------------------------------------------------------------------------------
    def run(self, save_every: int = 10, progress: bool = True) -> Path:
        c, env, learner, memory = self.config, self.env, self.learner, self.memory
        self.out.mkdir(parents=True, exist_ok=True)
        writer = _tensorboard(self.out / "tb")
        bar = _progress(c.total_steps, self.env_steps, progress)
        started = time.perf_counter() - self.wall_s
        try:
            while self.episode < c.episodes:
                obs = env.reset(episode_seed(c.seed, self.episode))[0]
                rewards, losses = [], []
                for _ in range(c.steps_per_episode):
                    epsilon = c.epsilon(self.env_steps)
                    actions = learner.act(obs, epsilon, self.rng)
                    next_obs, reward, terminated, _, _ = env.step(actions[None])
                    memory.add(obs, actions, reward[0], next_obs[0], terminated[0])
                    self.env_steps += 1
                    rewards.append(reward[0].mean())
                    if len(memory) >= c.batch_size and self.env_steps % c.learn_every == 0:
                        losses.append(learner.update(memory.sample(c.batch_size)))
                    obs = next_obs[0]
                    if bar is not None and self.env_steps % 100 == 0:
                        bar.update(100)
                        bar.set_postfix(ep=self.episode, ee_kbpj=f"{env.episode.ee_bpj[0] / 1e3:.0f}",
                                        eps=f"{epsilon:.2f}")
                    if terminated.all():
                        break
                self.episode += 1
                self.wall_s = time.perf_counter() - started
                row = self._log_episode(env, rewards, losses, epsilon, writer)
                log.debug("episode %d: %s", self.episode, row)
                self.save_state()
                if self.episode % save_every == 0 or self.episode == c.episodes:
                    self.save_policy()
        except KeyboardInterrupt:
            self.interrupted = True
            self.wall_s = time.perf_counter() - started
            log.warning("interrupted during episode %d of %d: saving the training state and the policy",
                        self.episode + 1, c.episodes)
            self.save_state()
        finally:
            if bar is not None:
                bar.close()
            if writer is not None:
                writer.close()
        return self.save_policy()

    def _log_episode(self, env, rewards, losses, epsilon, writer) -> dict[str, float]:
        s = env.episode.summary()
        row = {"episode": self.episode, "env_steps": self.env_steps, "learning_steps": self.learner.learning_steps,
               "epsilon": epsilon, "ee_bpj": s["ee_bpj"], "mean_step_ee_bpj": s["mean_step_ee_bpj"],
               "outage": s["outage"], "energy_j": s["energy_j"], "jain": s["jain"],
               "mean_reward": float(np.mean(rewards)), "loss": float(np.mean(losses)) if losses else float("nan"),
               "wall_s": round(self.wall_s, 2)}
        self.rows.append(row)
        path = self.out / "metrics.csv"
        new = not path.exists() or self.episode == 1
        with path.open("w" if new else "a", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=METRIC_FIELDS)
            if new:
                w.writeheader()
                rows = self.rows  # (re)write every row, e.g. after a resume into a fresh folder
            else:
                rows = [row]
            w.writerows(rows)
        if writer is not None:
            for key in METRIC_FIELDS[3:11]:
                writer.add_scalar(f"train/{key}", row[key], self.episode)
        return row


def _tensorboard(folder: Path):
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # tensorboard is optional
        return None
    return SummaryWriter(str(folder))


def _progress(total: int, done: int, enabled: bool):
    if not enabled:
        return None
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm(total=total, initial=done, unit="step", dynamic_ncols=True, disable=None)


def tune_malloc() -> None:
    """Keep freed memory in the process (glibc): torch's CPU tensors of a few MB would otherwise be mapped and
    unmapped on every step, and the page faults cost about a third of a learning step here."""
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:
        return
    m_trim_threshold, m_mmap_threshold = -1, -3
    libc.mallopt(m_mmap_threshold, 32 * 1024 * 1024)  # glibc's maximum
    libc.mallopt(m_trim_threshold, 1024 * 1024 * 1024)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uav-train", description="Train MAD-DDQN agents for a UAV fleet.")
    p.add_argument("--scenario", type=Path, help="scenario YAML (defaults: sim_bridge/scenarios/default.yaml)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a scenario value (repeatable)")
    p.add_argument("--uavs", type=int, help="fleet size (same as --set uav.count=N)")
    p.add_argument("--episodes", type=int, help=TrainConfig.help_of("episodes") + " [250]")
    p.add_argument("--steps", type=int, help=TrainConfig.help_of("steps_per_episode") + " [1500]")
    p.add_argument("--seed", type=int, help=TrainConfig.help_of("seed") + " [0]")
    p.add_argument("--target-update-every", type=int, help=TrainConfig.help_of("target_update_every") + " [100]")
    p.add_argument("--config", dest="config_overrides", action="append", default=[], metavar="FIELD=VALUE",
                   help="any other training configuration field, e.g. --config batch_size=256 (repeatable)")
    p.add_argument("--out", type=Path, required=True, help="folder for the policy, training state and logs")
    p.add_argument("--restart", action="store_true", help="ignore a training state in --out and start over")
    p.add_argument("--save-every", type=int, default=10, help="episodes between policy snapshots [10]")
    p.add_argument("--threads", type=int, help="torch threads (default: torch's choice, one per core)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    args = _parser().parse_args(argv)
    try:
        overrides = dict(parse_override(t) for t in args.overrides)
        if args.uavs is not None:
            overrides["uav.count"] = args.uavs
        scenario = load_scenario(args.scenario, overrides)
        fields = dict(parse_override(t) for t in args.config_overrides)
        for name, value in (("episodes", args.episodes), ("steps_per_episode", args.steps), ("seed", args.seed),
                            ("target_update_every", args.target_update_every)):
            if value is not None:
                fields[name] = value
        config = TrainConfig.from_dict({**TrainConfig().to_dict(), **fields})
    except (ScenarioError, ValueError, TypeError) as exc:
        print(f"uav-train: {exc}", file=sys.stderr)
        return 2
    if args.threads:
        torch.set_num_threads(args.threads)
    tune_malloc()
    trainer = Trainer(scenario, config, args.out)
    state = args.out / STATE_FILE
    if state.exists() and not args.restart:
        try:
            trainer.load_state(state)
        except (ValueError, KeyError, RuntimeError) as exc:
            print(f"uav-train: cannot resume from {state}: {exc}", file=sys.stderr)
            return 2
        log.info("resuming %s at episode %d of %d (%d episodes, %d steps done)", args.out, trainer.episode + 1,
                 config.episodes, trainer.episode, trainer.env_steps)
    # Both stop like Ctrl-C, saving first (SIGINT explicitly too: a shell starts background jobs ignoring it).
    previous = {sig: signal.signal(sig, _raise_interrupt) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        path = trainer.run(save_every=max(1, args.save_every), progress=not args.no_progress)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    last = trainer.rows[-1] if trainer.rows else {}
    log.info("%s after %d episodes (%d env steps, %.0f s): policy %s%s", "stopped" if trainer.interrupted else "done",
             trainer.episode, trainer.env_steps, trainer.wall_s, path,
             f", last episode EE {last['ee_bpj'] / 1e3:.1f} kbit/J" if last else "")
    return 130 if trainer.interrupted else 0


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


if __name__ == "__main__":
    sys.exit(main())
