"""Replay memory of the fleet: one preallocated ring buffer ``[capacity, N, ...]``, sampled per agent.

Every agent is an independent learner with its own memory; storing the fleet's transitions of a step in one row
keeps that cheap, and each agent draws its own indices when sampling, so no agent's batch depends on another's.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

__all__ = ["ReplayBatch", "ReplayMemory"]


class ReplayBatch(NamedTuple):
    obs: np.ndarray  # [N, B, obs_dim] float32
    actions: np.ndarray  # [N, B] int64
    rewards: np.ndarray  # [N, B] float32
    next_obs: np.ndarray  # [N, B, obs_dim] float32
    dones: np.ndarray  # [N, B] float32, 1 where the episode ended for that agent (no bootstrap)


class ReplayMemory:
    def __init__(self, capacity: int, n_agents: int, obs_dim: int, rng: np.random.Generator):
        self.capacity, self.n_agents, self.obs_dim = capacity, n_agents, obs_dim
        self.rng = rng
        self.obs = np.zeros((capacity, n_agents, obs_dim), dtype=np.float32)
        self.next_obs = np.zeros((capacity, n_agents, obs_dim), dtype=np.float32)
        self.actions = np.zeros((capacity, n_agents), dtype=np.int64)
        self.rewards = np.zeros((capacity, n_agents), dtype=np.float32)
        self.dones = np.zeros((capacity, n_agents), dtype=np.float32)
        self.size = 0
        self.cursor = 0
        self._agent_index = np.arange(n_agents)[:, None]

    def __len__(self) -> int:
        return self.size

    def add(self, obs, actions, rewards, next_obs, dones) -> None:
        """Store one step of the fleet: arrays ``[N, obs_dim]`` and ``[N]``."""
        i = self.cursor
        self.obs[i] = obs
        self.actions[i] = actions
        self.rewards[i] = rewards
        self.next_obs[i] = next_obs
        self.dones[i] = dones
        self.cursor = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, batch_size: int) -> ReplayBatch:
        """``batch_size`` transitions for each agent, drawn uniformly and independently per agent."""
        if self.size < batch_size:
            raise ValueError(f"the memory holds {self.size} transitions, fewer than a batch of {batch_size}")
        idx = self.rng.integers(0, self.size, size=(self.n_agents, batch_size))
        a = self._agent_index
        return ReplayBatch(self.obs[idx, a], self.actions[idx, a], self.rewards[idx, a], self.next_obs[idx, a],
                           self.dones[idx, a])

    def state_dict(self) -> dict[str, Any]:
        n = self.size
        return {"obs": self.obs[:n].copy(), "next_obs": self.next_obs[:n].copy(), "actions": self.actions[:n].copy(),
                "rewards": self.rewards[:n].copy(), "dones": self.dones[:n].copy(), "cursor": self.cursor}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        n = len(state["actions"])
        if n > self.capacity or tuple(np.shape(state["obs"])[1:]) != (self.n_agents, self.obs_dim):
            raise ValueError(f"replay state of shape {np.shape(state['obs'])} does not fit a memory of "
                             f"{self.capacity} x {self.n_agents} agents x {self.obs_dim}")
        for key in ("obs", "next_obs", "actions", "rewards", "dones"):
            getattr(self, key)[:n] = np.asarray(state[key])
        self.size, self.cursor = n, int(state["cursor"])
