"""Replay memory of the fleet: one preallocated array ``[capacity, N, ...]`` holding every agent's own ring buffer.

Every agent is an independent learner with its own memory. The fleet's transitions of a step share a call, each
agent writes at its own cursor, and each draws its own indices when sampling, so no agent's batch depends on
another's. An agent keeps its own count because it stops storing when its episode ends for it: a UAV whose battery
is empty stores its terminal transition once, and nothing while the others fly on.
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
        self.sizes = np.zeros(n_agents, dtype=np.int64)  # transitions held by each agent
        self.cursors = np.zeros(n_agents, dtype=np.int64)  # each agent's next row
        self._all_agents = np.arange(n_agents)
        # Each array as [capacity * N, ...] rows (views: the arrays are only ever written in place).
        self._rows = {name: getattr(self, name).reshape(capacity * n_agents, *getattr(self, name).shape[2:])
                      for name in ReplayBatch._fields}

    def __len__(self) -> int:
        """Transitions that every agent holds (the smallest agent memory): what a fleet's batch is drawn from."""
        return int(self.sizes.min())

    def add(self, obs, actions, rewards, next_obs, dones, store=None) -> None:
        """Store one step of the fleet (arrays ``[N, obs_dim]`` and ``[N]``) for the agents where ``store [N]`` is
        true (default: all), each in its own ring."""
        agents = self._all_agents if store is None else np.flatnonzero(np.asarray(store, dtype=bool))
        if agents.size == 0:
            return
        rows = self.cursors[agents]
        self.obs[rows, agents] = np.asarray(obs)[agents]
        self.actions[rows, agents] = np.asarray(actions)[agents]
        self.rewards[rows, agents] = np.asarray(rewards)[agents]
        self.next_obs[rows, agents] = np.asarray(next_obs)[agents]
        self.dones[rows, agents] = np.asarray(dones)[agents]
        self.cursors[agents] = (rows + 1) % self.capacity
        self.sizes[agents] = np.minimum(self.sizes[agents] + 1, self.capacity)

    def sample(self, batch_size: int) -> ReplayBatch:
        """``batch_size`` transitions for each agent, drawn uniformly from its own memory, independently per agent."""
        if len(self) < batch_size:
            raise ValueError(f"the memory holds {len(self)} transitions for some agent, fewer than a batch of "
                             f"{batch_size}")
        # Equal counts (the common case) draw with a scalar bound: the same numbers as the per-agent bounds
        # (tests/unit/test_learner.py checks it), a few times faster.
        high = int(self.sizes[0]) if (self.sizes == self.sizes[0]).all() else self.sizes[:, None]
        idx = self.rng.integers(0, high, size=(self.n_agents, batch_size))
        # Agent j's row i is row i * N + j of the [capacity * N, ...] view: np.take gathers it without the
        # broadcasting of a two-array fancy index.
        flat = idx * self.n_agents + self._all_agents[:, None]
        return ReplayBatch(*(self._rows[name].take(flat, axis=0) for name in ReplayBatch._fields))

    def state_dict(self) -> dict[str, Any]:
        n = int(self.sizes.max())
        return {"obs": self.obs[:n].copy(), "next_obs": self.next_obs[:n].copy(), "actions": self.actions[:n].copy(),
                "rewards": self.rewards[:n].copy(), "dones": self.dones[:n].copy(), "sizes": self.sizes.copy(),
                "cursors": self.cursors.copy()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        n = len(state["actions"])
        sizes, cursors = np.asarray(state["sizes"], dtype=np.int64), np.asarray(state["cursors"], dtype=np.int64)
        if (n > self.capacity or tuple(np.shape(state["obs"])[1:]) != (self.n_agents, self.obs_dim)
                or sizes.shape != (self.n_agents,) or cursors.shape != (self.n_agents,)):
            raise ValueError(f"replay state of shape {np.shape(state['obs'])} does not fit a memory of "
                             f"{self.capacity} x {self.n_agents} agents x {self.obs_dim}")
        if sizes.max(initial=0) != n or (sizes < 0).any() or (cursors < 0).any() or (cursors >= self.capacity).any():
            raise ValueError(f"replay state with counts {sizes.tolist()} and cursors {cursors.tolist()} does not "
                             f"match its {n} rows")
        for key in ("obs", "next_obs", "actions", "rewards", "dones"):
            getattr(self, key)[:n] = np.asarray(state[key])
        self.sizes[:], self.cursors[:] = sizes, cursors
