"""MAD-DDQN training loop and the ``uav-train`` command.

Reads top to bottom: build the environment, the stacked learner and the replay memory; for each episode, act
epsilon-greedily, store, learn every step once the memory holds a batch, until the environment ends the episode
(``episode.max_steps``, or every battery empty); after each episode log its metrics and save the training state,
so that a run stopped anywhere (Ctrl-C, SIGTERM, the end of a session) resumes where it was with ``uav-train --out
DIR`` again. A stop request (:meth:`Trainer.request_stop`, which is all the signal handlers do) is honoured between
two steps: the step under way finishes (its replay write and learning step included), then the state is saved, so
a saved state is never half-written. An episode cut short is run again from its start on resume, with the learner
and memory as they were when it stopped; the budget in the metadata counts every step actually run.

Randomness: the networks from ``seed``; the worlds, exploration and replay sampling from independent streams
derived from it (:mod:`policies.seeding`). The epsilon schedule's length is fixed at the first start and kept on
resume (:mod:`policies.training.config`).

Outputs in ``--out DIR``: ``policy.safetensors`` (+ ``policy.json``, the deployable policy, refreshed every
``--save-every`` episodes and at the end), ``train_state.pt`` (everything needed to resume: networks, optimiser,
replay memory, random generator, counters, the metrics so far), ``metrics.csv`` (one row per episode), and
TensorBoard event files under ``tb/`` when tensorboard is installed.
"""

from __future__ import annotations

import argparse
import contextlib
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

from mavlink_common.outputs import check_output_folder
from mavlink_common.version import add_version_argument
from sim_bridge.world import (
    Scenario,
    ScenarioError,
    add_scenario_arguments,
    parse_override,
    scenario_from_args,
)

from .. import __version__
from ..checkpoint import NumpyPolicy, save_policy
from ..env import BatchedFleetEnv
from ..evaluation.evaluate import evaluate
from ..progress import StepProgress
from ..seeding import derive_seed
from .config import TrainConfig
from .learner import StackedDDQN
from .recipes import RECIPES, recipe_config
from .replay import ReplayMemory
from .train_log import OUTCOME_FIELDS, EpisodeLog
from .train_state import STATE_FILE, read_state, write_state

__all__ = ["Trainer", "episode_seed", "main", "stop_on_signals"]

log = logging.getLogger(__name__)

POLICY_FILE = "policy.safetensors"
LAST_POLICY_FILE = "policy_last.safetensors"


def episode_seed(seed: int, episode: int) -> int:
    """The world seed of training episode ``episode``: the world stream's sub-stream ``episode`` of run ``seed``."""
    return derive_seed(seed, "world", episode)


class Trainer:
    def __init__(self, scenario: Scenario, config: TrainConfig, out_dir: str | Path):
        self.scenario, self.config = scenario, config
        self.out = Path(out_dir)
        # The worlds step on as many threads as torch learns on (the same numbers on any count: the histories
        # do not depend on it); the two take turns, never both at once.
        self.env = BatchedFleetEnv(scenario, n_worlds=config.n_worlds, reward=config.reward,
                                   reward_scale_bpj=config.reward_scale_bpj, neighbour_slots=config.neighbour_slots,
                                   energy_level_weight=config.energy_level_weight, threads=torch.get_num_threads())
        n = self.env.n_agents
        self.learner = StackedDDQN(n, self.env.obs_dim, self.env.n_actions, config)
        self.exploration_rng = np.random.default_rng(derive_seed(config.seed, "exploration"))
        replay_rng = np.random.default_rng(derive_seed(config.seed, "replay"))
        self.memory = ReplayMemory(config.replay_capacity, n, self.env.obs_dim, replay_rng)
        self.episode = 0  # next episode to run
        self.env_steps = 0
        # Fixed from the budget planned at the first start; a resumed state brings its own (see
        # policies.training.config).
        self.epsilon_decay_steps = config.epsilon_decay_steps(config.episodes * self.env.max_steps,
                                                              self.env.max_steps)
        self.rows: list[dict[str, float]] = []
        self.wall_s = 0.0
        self.stop_requested = False
        self.interrupted = False
        # Model selection: every snapshot's validation result, and the best snapshot's weights.
        self.snapshots: list[dict[str, float]] = []
        self.best_layers: list[tuple[np.ndarray, np.ndarray]] | None = None

    def request_stop(self) -> None:
        """Stop after the step under way and save (safe to call from a signal handler: it only sets a flag)."""
        self.stop_requested = True

    # -- state ----------------------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        replay = {k: (torch.from_numpy(v) if isinstance(v, np.ndarray) else v)
                  for k, v in self.memory.state_dict().items()}
        return {"config": self.config.to_dict(),
                "scenario": self.scenario.to_dict(), "learner": self.learner.state_dict(), "replay": replay,
                "exploration_rng": self.exploration_rng.bit_generator.state,
                "replay_rng": self.memory.rng.bit_generator.state, "episode": self.episode,
                "env_steps": self.env_steps, "epsilon_decay_steps": self.epsilon_decay_steps, "rows": self.rows,
                "wall_s": self.wall_s, "snapshots": self.snapshots,
                "best_layers": None if self.best_layers is None else
                [[torch.from_numpy(w), torch.from_numpy(b)] for w, b in self.best_layers]}

    def save_state(self) -> Path:
        return write_state(self.out, self.state_dict())

    def load_state(self, path: Path) -> None:
        state = read_state(path, self.config, self.scenario)
        self.learner.load_state_dict(state["learner"])
        self.memory.load_state_dict({k: (v.numpy() if torch.is_tensor(v) else v) for k, v in state["replay"].items()})
        self.exploration_rng.bit_generator.state = state["exploration_rng"]
        self.memory.rng.bit_generator.state = state["replay_rng"]
        self.episode, self.env_steps = int(state["episode"]), int(state["env_steps"])
        self.epsilon_decay_steps = int(state["epsilon_decay_steps"])
        self.rows, self.wall_s = list(state["rows"]), float(state["wall_s"])
        self.snapshots = list(state.get("snapshots", []))
        best = state.get("best_layers")
        self.best_layers = None if best is None else [(w.numpy(), b.numpy()) for w, b in best]

    def validate(self) -> dict[str, float]:
        """Evaluate the online network frozen and greedy on the validation worlds; keep it if it is the best."""
        c = self.config
        layers = self.learner.online.numpy_layers()
        policy = NumpyPolicy(layers, {"agent_spec": self.env.spec.to_dict()})
        result = evaluate(policy, self.scenario, episodes=c.validation_worlds, seed=c.validation_seed)
        snap = {"episode": self.episode, "env_steps": self.env_steps, "ee_bpj": result["ee_bpj"],
                "ee_bpj_sem": result["ee_bpj_sem"], "outage": result["outage"]}
        if not self.snapshots or snap["ee_bpj"] > max(s["ee_bpj"] for s in self.snapshots):
            self.best_layers = layers
        self.snapshots.append(snap)
        path = self.out / "validation.csv"
        with path.open("w", newline="") as fh:  # rewritten whole: a resumed run keeps every snapshot's row
            w = csv.DictWriter(fh, fieldnames=list(snap))
            w.writeheader()
            w.writerows(self.snapshots)
        return snap

    def selection(self) -> dict[str, Any] | None:
        """Which snapshot the policy file holds, and why (metadata)."""
        if not self.snapshots:
            return None
        best = max(self.snapshots, key=lambda s: s["ee_bpj"])
        c = self.config
        return {"rule": "the snapshot of highest EE on the validation worlds, evaluated frozen and greedy",
                "chosen_episode": best["episode"], "chosen_env_steps": best["env_steps"],
                "validation_ee_bpj": best["ee_bpj"], "validation_ee_bpj_sem": best["ee_bpj_sem"],
                "validation_seed": c.validation_seed, "validation_worlds": c.validation_worlds,
                "validation_steps": self.env.max_steps, "validate_every_episodes": c.validate_every,
                "snapshots": [[s["episode"], round(s["ee_bpj"], 1)] for s in self.snapshots]}

    def save_policy(self) -> Path:
        """Write the best validated snapshot as the policy (the last network if none was validated yet), and
        the last network as ``policy_last.safetensors``."""
        metadata = self._metadata()
        save_policy(self.out / LAST_POLICY_FILE, self.learner.online.numpy_layers(),
                    {**metadata, "selection": {"rule": "the last network of the run"}})
        selection = self.selection()
        layers = self.best_layers if selection is not None else self.learner.online.numpy_layers()
        return save_policy(self.out / POLICY_FILE, layers,
                           {**metadata, "selection": selection or {"rule": "the last network (none validated)"}})

    def _metadata(self) -> dict[str, Any]:
        last = self.rows[-10:]
        final = {k: float(np.mean([r[k] for r in last])) for k in OUTCOME_FIELDS} if last else {}
        c = self.config
        metadata = {
            "recipe": c.recipe,
            "reward": c.reward,
            "setup": c.setup,  # SPEC.md's set-up: its world is in "scenario", its training values in "train_config"
            "agent_spec": self.env.spec.to_dict(),
            "scenario": self.scenario.to_dict(),
            "train_config": c.to_dict(),
            "budget": {"episodes_run": self.episode, "episodes_planned": c.episodes,
                       "steps_per_episode": self.env.max_steps, "env_steps": self.env_steps,
                       "worlds_per_step": self.env.n_worlds,
                       "transitions_per_agent": self.env_steps * self.env.n_worlds,
                       "learning_steps": self.learner.learning_steps,
                       "epsilon_decay_steps": self.epsilon_decay_steps,
                       "paper_budget": self.env_steps * self.env.n_worlds >= 250 * 1500,
                       "wall_s": round(self.wall_s, 1)},
            "seed": c.seed,
            "final_metrics": {"window_episodes": len(last), **final},
            "package_version": __version__,
            "created": datetime.now(UTC).isoformat(timespec="seconds"),
        }
        return metadata

    # -- the loop -------------------------------------------------------------------------------------------
    def run(self, save_every: int = 10, progress: bool = True) -> Path:
        """Train up to ``config.episodes``, or until :meth:`request_stop`; returns the policy file.

        A ``KeyboardInterrupt`` (no :func:`stop_on_signals` around the call) is not caught: the state on disk stays
        the one saved at the end of the last whole episode.
        """
        c = self.config
        self.out.mkdir(parents=True, exist_ok=True)
        episode_log = EpisodeLog(self.out)
        bar = StepProgress(c.episodes * self.env.max_steps, "train", enabled=progress, done=self.env_steps,
                           unit="steps").start()
        started = time.perf_counter() - self.wall_s
        try:
            while self.episode < c.episodes and not self.stop_requested:
                ended, rewards, losses, epsilon = self._run_episode(bar)
                if not ended:
                    break  # stopped between two steps of this episode: it runs again from its start on resume
                self.episode += 1
                self.wall_s = time.perf_counter() - started
                row = self._log_episode(rewards, losses, epsilon, episode_log)
                if self.episode % c.validate_every == 0 or self.episode == c.episodes:
                    snap = self.validate()
                    log.info("episode %d: validation EE %.1f kbit/J (training %.1f), epsilon %.2f", self.episode,
                             snap["ee_bpj"] / 1e3, row["ee_bpj"] / 1e3, epsilon)
                log.debug("episode %d: %s", self.episode, row)
                self.save_state()
                if self.episode % save_every == 0 or self.episode == c.episodes:
                    self.save_policy()
            if self.stop_requested:
                self.interrupted = True
                self.wall_s = time.perf_counter() - started
                log.warning("stopped after step %d (episode %d of %d): saving the training state and the policy",
                            self.env_steps, self.episode + 1, c.episodes)
                self.save_state()
        finally:
            bar.close()
            episode_log.close()
        return self.save_policy()

    def _run_episode(self, bar: StepProgress) -> tuple[bool, list[float], list[float], float]:
        """Episode ``self.episode`` from its start to its end or a stop request: act, step, store, learn.

        Returns whether it ended, each step's mean reward, each learning step's loss and the last epsilon.
        """
        c, env, learner, memory = self.config, self.env, self.learner, self.memory
        obs = env.reset(episode_seed(c.seed, self.episode))
        # UAVs whose episode goes on: a UAV stores its terminal transition, then nothing more.
        flying = np.ones((env.n_worlds, env.n_agents), dtype=bool)
        rewards, losses = [], []
        while True:
            epsilon = c.epsilon(self.env_steps, self.epsilon_decay_steps, env.max_steps)
            actions = learner.act_batch(obs, epsilon, self.exploration_rng)
            next_obs, reward, terminated, truncated, _ = env.step(actions)
            for b in range(env.n_worlds):
                memory.add(obs[b], actions[b], reward[b], next_obs[b], terminated[b], store=flying[b])
            flying = ~terminated
            self.env_steps += 1
            rewards.append(reward.mean())
            if len(memory) >= c.batch_size and self.env_steps % c.learn_every == 0:
                losses.append(learner.update(memory.sample(c.batch_size)))
            obs = next_obs
            if self.env_steps % 100 == 0:
                bar.advance(100)
                bar.note(f"episode {self.episode}  EE {env.episode.ee_bpj[0] / 1e6:.2f} Mbit/J (logged)  "
                         f"epsilon {epsilon:.2f}")
            # The environment alone says when an episode ends (truncation or every battery empty).
            ended = bool(truncated.all() or terminated.all())
            if ended or self.stop_requested:
                return ended, rewards, losses, epsilon

    def _log_episode(self, rewards, losses, epsilon, episode_log: EpisodeLog) -> dict[str, float]:
        s = self.env.episode.summary()
        row = {"episode": self.episode, "env_steps": self.env_steps, "learning_steps": self.learner.learning_steps,
               "epsilon": epsilon, "ee_bpj": s["ee_bpj"], "mean_step_ee_bpj": s["mean_step_ee_bpj"],
               "outage": s["outage"], "energy_j": s["energy_j"], "jain": s["jain"],
               "mean_reward": float(np.mean(rewards)), "loss": float(np.mean(losses)) if losses else float("nan"),
               "wall_s": round(self.wall_s, 2)}
        self.rows.append(row)
        episode_log.write(self.rows)
        return row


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
    add_version_argument(p)
    add_scenario_arguments(p)
    p.add_argument("--recipe", default="letter", choices=sorted(RECIPES),
                   help="training recipe (policies.training.recipes): letter, the letter's as published [default]; "
                        "difference (difference reward of the fleet's EE, neighbours in view, 16 worlds per step); "
                        "neighbours (difference's set-up with the letter's reward); batched (the letter's, over 16 "
                        "worlds per step for 16 episodes, a validation snapshot every episode)")
    p.add_argument("--episodes", type=int, metavar="N",
                   help=TrainConfig.help_of("episodes") + " [the recipe's: 250 or 16]")
    p.add_argument("--steps", type=int, metavar="N",
                   help="steps per episode: the environment's truncation (same as --set "
                   "episode.max_steps=N) [1500]")
    p.add_argument("--seed", type=int, metavar="S", help=TrainConfig.help_of("seed") + " [0]")
    p.add_argument("--target-update-every", type=int, metavar="N",
                   help=TrainConfig.help_of("target_update_every") + " [100]")
    p.add_argument("--config", dest="config_overrides", action="append", default=[], metavar="FIELD=VALUE",
                   help="any other training configuration field, e.g. --config batch_size=256 (repeatable)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR",
                   help="folder for the policy, training state and logs (required)")
    p.add_argument("--restart", action="store_true", help="ignore a training state in --out and start over")
    p.add_argument("--save-every", type=int, default=10, metavar="N", help="episodes between policy snapshots [10]")
    p.add_argument("--threads", type=int, metavar="N",
                   help="threads of torch and of the batched world's steps [torch's choice, one per core]")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    args = _parser().parse_args(argv)
    try:
        _check_counts(args)
        scenario = scenario_from_args(args, {"episode.max_steps": args.steps})
        fields = dict(parse_override(t) for t in args.config_overrides)
        for name, value in (("episodes", args.episodes), ("seed", args.seed),
                            ("target_update_every", args.target_update_every)):
            if value is not None:
                fields[name] = value
        config = recipe_config(args.recipe, setup=args.setup, **fields)
        check_output_folder(args.out, "--out")  # last: a refused command line leaves no folder behind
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
    with stop_on_signals(trainer):
        path = trainer.run(save_every=args.save_every, progress=not args.no_progress)
    last = trainer.rows[-1] if trainer.rows else {}
    log.info("%s after %d episodes (%d env steps, %.0f s): policy %s%s", "stopped" if trainer.interrupted else "done",
             trainer.episode, trainer.env_steps, trainer.wall_s, path,
             f", last episode EE {last['ee_bpj'] / 1e3:.1f} kbit/J" if last else "")
    return 130 if trainer.interrupted else 0


def _check_counts(args: argparse.Namespace) -> None:
    """The command's own counts, refused naming the option (the configuration's fields check themselves)."""
    for option, value, rule in (("--steps", args.steps, "steps per episode"),
                                ("--save-every", args.save_every, "episodes between snapshots"),
                                ("--threads", args.threads, "torch threads; leave it out for torch's choice")):
        if value is not None and value < 1:
            raise ValueError(f"{option} {value}: allowed an integer of at least 1 ({rule})")


@contextlib.contextmanager
def stop_on_signals(trainer: Trainer, signals: tuple[int, ...] = (signal.SIGINT, signal.SIGTERM)):
    """Within the block, SIGINT and SIGTERM ask ``trainer`` to stop after its current step (then it saves).

    The handler only sets the flag: raising from it would interrupt the replay write or the optimiser step and
    leave half of it done. SIGINT is set explicitly too, since a shell starts background jobs ignoring it.
    """
    def handle(signum, frame):
        trainer.request_stop()

    previous = {sig: signal.signal(sig, handle) for sig in signals}
    try:
        yield trainer
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


if __name__ == "__main__":
    sys.exit(main())
