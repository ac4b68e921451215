"""Train MADDPG actors on the batched environment: ``python -m policies.maddpg.train --uavs N --out DIR``.

Centralised training, decentralised execution (Lowe et al. 2017, as Liu et al. IEEE TMC 2020 use it): agent j's
actor sees its own observation, its critic every agent's observation and move. Deterministic actors with Gaussian
exploration noise, target networks by Polyak averaging, one replay memory of joint transitions. The reward is
:class:`~policies.maddpg.coverage.CoverageReward` (coverage, fairness and energy, interference ignored); the
worlds are the real, interfering ones, so the EE logged in ``metrics.csv`` is the real one.

A round runs ``--worlds`` episodes at once (one batched world each) for ``--steps`` steps, with ``--updates``
gradient steps per environment step: the letter's 2000 episodes are ``--episodes 2000`` = 2000 / ``--worlds``
rounds. Every round appends a line to ``metrics.csv`` and rewrites ``policy.safetensors`` and ``state.pt``
(networks, optimisers, replay). SIGTERM or SIGINT sets a flag; the step under way finishes, the state is saved and
the process exits 0; running the same command again resumes at the start of the round that was stopped (its worlds
are seeded by the round's index, so it replays the same worlds).
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import dataclasses
import logging
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sim_bridge.world import load_scenario, parse_override

from ..env import BatchedFleetEnv
from ..seeding import derive_seed
from .coverage import CoverageReward
from .policy import clip_length, save_maddpg, step_moves

__all__ = ["MaddpgConfig", "MaddpgTrainer", "main"]

log = logging.getLogger(__name__)


@dataclass
class MaddpgConfig:
    uavs: int = 6
    """fleet size"""
    altitude_m: float = 300.0
    """the fixed altitude of every UAV, m (the middle of the 210..400 m bounds; Liu et al. fly at one altitude)"""
    max_move_m: float = 20.0
    """longest 2-D move per step, m (the letter: moves of up to 20 m)"""
    episodes: int = 2000
    """episodes in all (the letter's 2000)"""
    worlds: int = 50
    """episodes stepped together in one round"""
    steps: int = 1500
    """steps per episode (the letter's 1500)"""
    updates: int = 1
    """gradient steps per environment step"""
    actor_hidden: tuple[int, ...] = (64, 64)
    critic_hidden: tuple[int, ...] = (128, 128)
    actor_lr: float = 1e-4
    critic_lr: float = 1e-3
    gamma: float = 0.95
    tau: float = 0.01
    """Polyak rate of the target networks"""
    batch_size: int = 256
    replay_capacity: int = 200_000
    """joint transitions kept"""
    warmup: int = 5_000
    """joint transitions before the first update"""
    noise_start: float = 0.5
    noise_end: float = 0.05
    """Gaussian exploration noise, in units of max_move_m, linear over the episodes"""
    border_penalty: float = 1.0
    seed: int = 0
    overrides: list[str] = field(default_factory=list)


class StackedMLP(torch.nn.Module):
    """N independent MLPs as stacked weights ``[N, in, out]``: one ``baddbmm`` per layer for the whole fleet."""

    def __init__(self, n: int, sizes: list[int], out_tanh: bool, generator: torch.Generator):
        super().__init__()
        self.weights, self.biases = torch.nn.ParameterList(), torch.nn.ParameterList()
        for fan_in, fan_out in zip(sizes[:-1], sizes[1:], strict=True):
            bound = 1.0 / np.sqrt(fan_in)
            w = (torch.rand(n, fan_in, fan_out, generator=generator) * 2 - 1) * bound
            b = (torch.rand(n, fan_out, generator=generator) * 2 - 1) * bound
            self.weights.append(torch.nn.Parameter(w))
            self.biases.append(torch.nn.Parameter(b))
        self.out_tanh = out_tanh

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # x [N, batch, in]
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            x = torch.baddbmm(b[:, None, :], x, w)
            x = torch.relu(x) if i < last else (torch.tanh(x) if self.out_tanh else x)
        return x

    def numpy_layers(self) -> list[tuple[np.ndarray, np.ndarray]]:
        return [(w.detach().numpy().copy(), b.detach().numpy().copy())
                for w, b in zip(self.weights, self.biases, strict=True)]


def _unit_clip(a: torch.Tensor) -> torch.Tensor:
    """Moves in units of max_move_m, scaled down to length <= 1 (as :func:`clip_length`)."""
    return a * torch.clamp(1.0 / a.norm(dim=-1, keepdim=True).clamp_min(1e-9), max=1.0)


class MaddpgTrainer:
    def __init__(self, config: MaddpgConfig, out: Path):
        self.cfg, self.out = config, Path(out)
        c = config
        overrides: dict[str, Any] = dict(parse_override(t) for t in c.overrides)
        overrides["uav.count"] = c.uavs
        overrides["episode.max_steps"] = c.steps
        self.scenario = load_scenario(None, overrides)
        s = self.scenario.uav
        if not s.h_min_m <= c.altitude_m <= s.h_max_m:
            raise ValueError(f"--altitude-m must lie in the altitude bounds {s.h_min_m:g}..{s.h_max_m:g} m, "
                             f"got {c.altitude_m:g}")
        # The worlds step on torch's threads, as uav-train's (the same numbers on any count).
        self.env = BatchedFleetEnv(self.scenario, n_worlds=c.worlds, seed=derive_seed(c.seed, "world", 0),
                                   threads=torch.get_num_threads())
        n, d = c.uavs, self.env.obs_dim
        gen = torch.Generator().manual_seed(derive_seed(c.seed, "exploration") % 2**63)
        joint = n * (d + 2)
        self.actor = StackedMLP(n, [d, *c.actor_hidden, 2], True, gen)
        self.critic = StackedMLP(n, [joint, *c.critic_hidden, 1], False, gen)
        self.actor_target = StackedMLP(n, [d, *c.actor_hidden, 2], True, gen)
        self.critic_target = StackedMLP(n, [joint, *c.critic_hidden, 1], False, gen)
        self.actor_target.load_state_dict(self.actor.state_dict())
        self.critic_target.load_state_dict(self.critic.state_dict())
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=c.actor_lr)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=c.critic_lr)
        cap = c.replay_capacity
        self.replay = {"obs": np.zeros((cap, n, d), np.float32), "act": np.zeros((cap, n, 2), np.float32),
                       "rew": np.zeros((cap, n), np.float32), "next": np.zeros((cap, n, d), np.float32)}
        self.replay_size = self.replay_pos = 0
        self.round = self.updates_done = 0
        self.wall_s = 0.0
        self.critic_loss = float("nan")
        self.rng = np.random.default_rng(derive_seed(c.seed, "exploration", 1))
        self.replay_rng = np.random.default_rng(derive_seed(c.seed, "replay"))
        self.stop_requested = False
        self.rounds = -(-c.episodes // c.worlds)

    # -- state ------------------------------------------------------------------------------------------------
    @property
    def state_path(self) -> Path:
        return self.out / "state.pt"

    def save_state(self) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        state = {"config": dataclasses.asdict(self.cfg), "round": self.round, "updates_done": self.updates_done,
                 "wall_s": self.wall_s, "replay_size": self.replay_size, "replay_pos": self.replay_pos,
                 "replay": {k: torch.from_numpy(v[: self.replay_size]) for k, v in self.replay.items()},
                 "nets": {k: getattr(self, k).state_dict() for k in ("actor", "critic", "actor_target",
                                                                     "critic_target", "actor_opt", "critic_opt")},
                 "rng": self.rng.bit_generator.state, "replay_rng": self.replay_rng.bit_generator.state}
        tmp = self.state_path.with_suffix(".tmp")
        torch.save(state, tmp)
        tmp.replace(self.state_path)

    def load_state(self) -> bool:
        if not self.state_path.is_file():
            return False
        state = torch.load(self.state_path, weights_only=False)
        saved = {k: v for k, v in state["config"].items() if k not in ("episodes",)}
        mine = {k: v for k, v in dataclasses.asdict(self.cfg).items() if k not in ("episodes",)}
        saved["actor_hidden"], saved["critic_hidden"] = tuple(saved["actor_hidden"]), tuple(saved["critic_hidden"])
        if saved != mine:
            diff = sorted(k for k in mine if saved.get(k) != mine[k])
            raise ValueError(f"{self.state_path} was trained with other settings ({', '.join(diff)}); "
                             f"use another --out or the same options")
        self.round, self.updates_done, self.wall_s = state["round"], state["updates_done"], state["wall_s"]
        self.replay_size, self.replay_pos = state["replay_size"], state["replay_pos"]
        for k, v in state["replay"].items():
            self.replay[k][: self.replay_size] = v.numpy()
        for k, sd in state["nets"].items():
            getattr(self, k).load_state_dict(sd)
        self.rng.bit_generator.state, self.replay_rng.bit_generator.state = state["rng"], state["replay_rng"]
        return True

    # -- learning ---------------------------------------------------------------------------------------------
    def _store(self, obs, act, rew, nxt) -> None:
        b, cap = obs.shape[0], self.cfg.replay_capacity
        idx = (self.replay_pos + np.arange(b)) % cap
        for key, value in (("obs", obs), ("act", act), ("rew", rew), ("next", nxt)):
            self.replay[key][idx] = value
        self.replay_pos = int((self.replay_pos + b) % cap)
        self.replay_size = min(cap, self.replay_size + b)

    def update(self) -> None:
        c, n = self.cfg, self.cfg.uavs
        idx = self.replay_rng.integers(0, self.replay_size, c.batch_size)
        o, a, r, o2 = (torch.from_numpy(self.replay[k][idx]) for k in ("obs", "act", "rew", "next"))
        bs = o.shape[0]

        def joint(obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:  # [bs, N, .] -> [N, bs, joint]
            return torch.cat([obs.reshape(bs, -1), act.reshape(bs, -1)], -1).expand(n, bs, -1)

        with torch.no_grad():
            a2 = _unit_clip(self.actor_target(o2.transpose(0, 1)).transpose(0, 1))
            y = r.T[..., None] + c.gamma * self.critic_target(joint(o2, a2))  # [N, bs, 1]
        q = self.critic(joint(o, a))
        critic_loss = torch.nn.functional.mse_loss(q, y)
        self.critic_opt.zero_grad()
        critic_loss.backward()
        torch.nn.utils.clip_grad_norm_(self.critic.parameters(), 1.0)
        self.critic_opt.step()

        # Critic j values the replayed joint move with agent j's own replaced by its actor's current one.
        mine = _unit_clip(self.actor(o.transpose(0, 1)).transpose(0, 1))  # [bs, N, 2]
        own = torch.eye(n, dtype=torch.bool)[:, None, :, None]  # [N(critic), 1, N(agent), 1]
        acts = torch.where(own, mine[None], a[None])  # [N, bs, N, 2]
        x = torch.cat([o.reshape(1, bs, -1).expand(n, bs, -1), acts.reshape(n, bs, -1)], -1)
        actor_loss = -self.critic(x).mean() + 1e-3 * mine.pow(2).mean()
        self.actor_opt.zero_grad()
        actor_loss.backward()
        torch.nn.utils.clip_grad_norm_(self.actor.parameters(), 1.0)
        self.actor_opt.step()
        with torch.no_grad():
            for net, tgt in ((self.actor, self.actor_target), (self.critic, self.critic_target)):
                for p, tp in zip(net.parameters(), tgt.parameters(), strict=True):
                    tp.mul_(1 - c.tau).add_(p, alpha=c.tau)
        self.updates_done += 1
        self.critic_loss = float(critic_loss.detach())

    def noise_std(self) -> float:
        c = self.cfg
        frac = min(1.0, self.round * c.worlds / max(1, c.episodes))
        return c.noise_start + (c.noise_end - c.noise_start) * frac

    def run_round(self) -> dict[str, Any] | None:
        """One round of ``worlds`` episodes; None when stopped (the round is then rerun on resume)."""
        c, env = self.cfg, self.env
        started = time.perf_counter()
        obs = env.reset(derive_seed(c.seed, "world", self.round))
        reward_fn = CoverageReward(env.world, c.border_penalty)
        lo, hi = env.world.bounds_lo_m[:2], env.world.bounds_hi_m[:2]
        sigma, rewards = self.noise_std(), 0.0
        for _ in range(c.steps):
            if self.stop_requested:
                return None
            with torch.no_grad():
                a = self.actor(torch.from_numpy(obs).transpose(0, 1)).transpose(0, 1).numpy()
            a = clip_length(np.clip(a + self.rng.normal(0.0, sigma, a.shape), -1.0, 1.0), 1.0).astype(np.float32)
            move = a * c.max_move_m
            raw = env.world.uav_pos_m[..., :2] + move
            border = ((raw < lo) | (raw > hi)).any(axis=-1)
            nxt = step_moves(env, move, c.altitude_m)
            rew = reward_fn(border)
            rewards += float(rew.mean())
            self._store(obs, a, rew, nxt)
            obs = nxt
            if self.replay_size >= max(c.warmup, c.batch_size):
                for _ in range(c.updates):
                    self.update()
        self.round += 1
        self.wall_s += time.perf_counter() - started
        ep = env.episode
        return {"round": self.round, "episodes": self.round * c.worlds, "env_steps": self.round * c.steps,
                "updates": self.updates_done, "noise_std": round(sigma, 4), "ee_bpj": float(ep.ee_bpj.mean()),
                "outage": float(ep.outage.mean()), "energy_j": float(ep.energy_j.mean()),
                "mean_reward": rewards / c.steps, "critic_loss": self.critic_loss, "wall_s": round(self.wall_s, 1)}

    def save_policy(self, final: dict[str, Any] | None) -> Path:
        c = self.cfg
        meta = {"agent_spec": self.env.spec.to_dict(), "altitude_m": c.altitude_m, "max_move_m": c.max_move_m,
                "setup": "letter", "reward": "coverage-fairness-energy (Liu et al. 2020), interference ignored",
                "scenario": self.scenario.to_dict(), "train_config": dataclasses.asdict(c),
                "budget": {"episodes_run": self.round * c.worlds, "episodes_planned": c.episodes,
                           "rounds_run": self.round, "worlds_per_round": c.worlds, "steps_per_episode": c.steps,
                           "updates": self.updates_done, "wall_s": round(self.wall_s, 1)},
                "seed": c.seed, "final_metrics": final or {},
                "created": time.strftime("%Y-%m-%dT%H:%M:%S+00:00", time.gmtime())}
        return save_maddpg(self.out / "policy.safetensors", self.actor.numpy_layers(), meta)

    def train(self) -> bool:
        """Run the remaining rounds; True when every round is done, False when stopped."""
        metrics_path = self.out / "metrics.csv"
        self.out.mkdir(parents=True, exist_ok=True)
        last = None
        while self.round < self.rounds:
            row = self.run_round()
            if row is None:
                break
            last = row
            new = not metrics_path.is_file()
            with open(metrics_path, "a", newline="") as fh:
                writer = csv.DictWriter(fh, fieldnames=list(row))
                if new:
                    writer.writeheader()
                writer.writerow(row)
            log.info("round %d/%d: %d episodes, EE %.0f kbit/J, outage %.1f %%, reward %.3f, %d updates, %.0f s",
                     row["round"], self.rounds, row["episodes"], row["ee_bpj"] / 1e3, 100 * row["outage"],
                     row["mean_reward"], row["updates"], row["wall_s"])
            self.save_state()
            self.save_policy(row)
        if last is None and self.round:
            self.save_policy(None)
        self.save_state()
        return self.round >= self.rounds


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m policies.maddpg.train", description=__doc__.split("\n")[0])
    d = MaddpgConfig()
    p.add_argument("--uavs", type=int, default=d.uavs)
    p.add_argument("--out", type=Path, required=True, help="run folder (resumed when it holds state.pt)")
    for name in ("altitude_m", "max_move_m", "episodes", "worlds", "steps", "updates", "batch_size", "seed",
                 "actor_lr", "critic_lr", "warmup", "replay_capacity"):
        p.add_argument("--" + name.replace("_", "-"), type=type(getattr(d, name)), default=getattr(d, name))
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE")
    p.add_argument("--threads", type=int, default=1, help="torch threads [1]")
    return p


@contextlib.contextmanager
def _stop_on_signals(trainer: MaddpgTrainer):
    def handle(signum, frame):
        trainer.stop_requested = True

    previous = {sig: signal.signal(sig, handle) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, h in previous.items():
            signal.signal(sig, h)


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    args = _parser().parse_args(argv)
    torch.set_num_threads(args.threads)
    fields = {f.name for f in dataclasses.fields(MaddpgConfig)}
    config = MaddpgConfig(**{k: v for k, v in vars(args).items() if k in fields})
    for name, low in (("uavs", 1), ("episodes", 1), ("worlds", 1), ("steps", 1), ("updates", 0), ("batch_size", 1)):
        if getattr(config, name) < low:
            print(f"maddpg train: --{name.replace('_', '-')} must be at least {low}", file=sys.stderr)
            return 2
    try:
        trainer = MaddpgTrainer(config, args.out)
        if trainer.load_state():
            log.info("resuming %s at round %d of %d", args.out, trainer.round, trainer.rounds)
    except ValueError as exc:
        print(f"maddpg train: {exc}", file=sys.stderr)
        return 2
    with _stop_on_signals(trainer):
        done = trainer.train()
    log.info("%s after %d rounds (%d episodes): %s", "done" if done else "stopped", trainer.round,
             trainer.round * config.worlds, trainer.out / "policy.safetensors")
    return 0


if __name__ == "__main__":
    sys.exit(main())
