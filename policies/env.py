"""The MAD-DDQN training environment: the world of ``sim_bridge`` seen through :mod:`policies.mdp`.

Two interfaces over one implementation:

- :class:`BatchedFleetEnv`: ``B`` independent episodes in lockstep, arrays in and out (``obs [B, N, 5]``,
  ``actions [B, N]``, ``reward [B, N]``), for training and Monte-Carlo evaluation.
- :class:`FleetParallelEnv` (made by :func:`parallel_env`): a PettingZoo ``ParallelEnv`` over one world, agents
  ``uav_0 .. uav_{N-1}``; it passes PettingZoo's ``parallel_api_test`` and ``parallel_seed_test``.

An agent is *terminated* when its battery is empty (it stops, transmits nothing and leaves ``agents``); every agent
is *truncated* after ``episode.max_steps`` steps. ``reset(seed)`` seeds the world's one generator.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from sim_bridge.world import EpisodeMetrics, Scenario, StepMetrics, World, load_scenario

from . import mdp_fused
from .mdp import (
    N_ACTIONS,
    OBS_CEILING,
    AgentSpec,
    action_targets,
    fleet_observation,
    neighbourhood_totals,
    reward,
)
from .rewards import fleet_ee_difference

__all__ = ["BatchedFleetEnv", "FleetParallelEnv", "parallel_env", "make_scenario"]


def make_scenario(scenario: Scenario | str | Mapping[str, Any] | None = None, **overrides: Any) -> Scenario:
    """A scenario from a :class:`Scenario`, a YAML path or mapping, or the defaults, then ``overrides``.

    Overrides are ``section__key=value`` (``uav__count=4``) or ``section={...}`` (``episode={"max_steps": 200}``).
    """
    if isinstance(scenario, Scenario):
        return scenario.with_overrides(overrides) if overrides else scenario
    return load_scenario(scenario, overrides)


class BatchedFleetEnv:
    """``n_worlds`` independent MAD-DDQN episodes stepped together (see the module docstring)."""

    def __init__(
        self,
        scenario: Scenario | str | Mapping[str, Any] | None = None,
        n_worlds: int = 1,
        seed: int | None = None,
        reward: str = "letter",
        reward_scale_bpj: float = 1e6,
        neighbour_slots: int = 0,
        energy_level_weight: float = 0.0,
        spec: AgentSpec | None = None,
        threads: int = 1,
        **overrides: Any,
    ):
        """``reward``: ``letter`` (eq. 10-11, :func:`policies.mdp.reward`) or ``fleet_ee_difference``
        (:func:`policies.rewards.fleet_ee_difference` divided by ``reward_scale_bpj``); ``neighbour_slots``: neighbours
        in the observation (:func:`policies.mdp.encode_neighbour_observation`), 0 for the letter's;
        ``energy_level_weight`` w adds ``-w (e_j - e_hover) / e_hover`` to each reward, the step's energy against a
        hover step's (0 for the letter's: its omega term sees only the change of energy, not its level);
        ``spec``: the observation and step lengths to encode and move with, a policy's own (a checkpoint's), instead
        of the scenario's with ``neighbour_slots``; ``threads``: the world's compiled users, radio and metrics
        split the worlds over this many threads (:mod:`sim_bridge.world.parallel`, the same numbers)."""
        if reward not in ("letter", "fleet_ee_difference"):
            raise ValueError(f"reward must be 'letter' or 'fleet_ee_difference', got {reward!r}")
        self.reward_kind, self.reward_scale_bpj = reward, float(reward_scale_bpj)
        self.energy_level_weight = float(energy_level_weight)
        self.scenario = make_scenario(scenario, **overrides)
        self.spec = spec if spec is not None else AgentSpec.from_scenario(self.scenario, neighbour_slots)
        self.world = World(self.scenario, n_worlds=n_worlds, seed=seed, threads=threads)
        self.n_worlds = n_worlds
        self.n_agents = self.scenario.uav.count
        self.obs_dim = self.spec.obs_dim
        self.n_actions = N_ACTIONS
        self.max_steps = self.scenario.episode.max_steps
        self._init_episode()

    @property
    def _compiled_mdp(self) -> bool:
        """Whether the MDP around a step runs compiled (policies.mdp_fused, the same numbers): the letter's MDP on
        a world whose compiled paths are on."""
        return (self.world.compiled and not self.energy_level_weight
                and mdp_fused.applies(self.spec, self.reward_kind))

    def _init_episode(self) -> None:
        w = self.world
        self._served_prev = w.link.served_count.copy()
        self._energy_prev = w.uav_energy_j.copy()
        served = w.link.served_count
        self._neighbourhood_prev = neighbourhood_totals(self.spec, w.uav_pos_m, served, served, served, w.alive)[0]
        self.episode = EpisodeMetrics(self.n_worlds, w.n_users, w.compiled)
        self._obs = fleet_observation(self.spec, w.uav_pos_m, served, w.uav_energy_j, w.alive)

    @property
    def steps(self) -> int:
        return self.world.steps

    def reset(self, seed: int | None = None) -> np.ndarray:
        """Start new episodes; returns ``obs [B, N, 5]`` float32."""
        self.world.reset(seed)
        self._init_episode()
        return self._obs

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Apply ``actions [B, N]`` (0..6); returns ``obs, reward, terminated, truncated, info``.

        ``terminated [B, N]`` is true for UAVs whose battery is empty (their reward is 0 from then on),
        ``truncated [B, N]`` for every UAV once ``max_steps`` steps have run. ``info["metrics"]`` holds the
        step's :class:`~sim_bridge.world.StepMetrics`; the episode's running totals are in :attr:`episode`.
        """
        actions = np.asarray(actions)
        if actions.shape != (self.n_worlds, self.n_agents):
            raise ValueError(f"actions must have shape {(self.n_worlds, self.n_agents)}, got {actions.shape}")
        if self._compiled_mdp and actions.dtype.kind in "iu":
            spec, pos = self.spec, self.world.uav_pos_m
            target = np.empty(pos.shape)
            if mdp_fused.targets(pos, actions, spec.action_moves_m, spec.bounds_lo_m, spec.bounds_hi_m, target):
                return self.step_to(target)
        return self.step_to(action_targets(self.spec, self.world.uav_pos_m, actions))  # (or its error)

    def step_to(self, target_pos_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                                          dict[str, Any]]:
        """:meth:`step` with position targets ``[B, N, 3]`` instead of the seven moves (continuous policies such
        as MADDPG's); the world clamps them to the bounds."""
        w = self.world
        was_alive = w.alive
        metrics: StepMetrics = w.step(target_pos_m)
        served, energy = w.link.served_count, w.uav_energy_j
        if self._compiled_mdp:
            return self._after_step_compiled(metrics, was_alive)
        neighbourhood, before = neighbourhood_totals(self.spec, w.uav_pos_m, served, self._served_prev,
                                                     self._neighbourhood_prev, w.alive)
        if self.reward_kind == "letter":
            rew = reward(served, self._served_prev, neighbourhood, before, energy, self._energy_prev,
                         self.spec.coop_tie)
        else:
            active = w.alive if w.transmitting.all() else w.alive & w.transmitting
            rew = fleet_ee_difference(w.radio, w.uav_pos_m, w.user_xy_m, active, energy, w.dt_s)
            rew /= self.reward_scale_bpj
        if self.energy_level_weight:
            hover_j = w.propulsion.hover_power_w * w.dt_s
            rew = rew - self.energy_level_weight * (energy - hover_j) / hover_j
        rew *= was_alive
        self._served_prev, self._energy_prev, self._neighbourhood_prev = served, energy, neighbourhood
        self._obs = fleet_observation(self.spec, w.uav_pos_m, served, energy, w.alive)
        return self._finish_step(metrics, rew)

    def _after_step_compiled(self, metrics: StepMetrics, was_alive: np.ndarray):
        """:meth:`step_to`'s neighbourhoods, rewards and observations in one compiled pass (letter MDP)."""
        w, spec = self.world, self.spec
        served, energy = w.link.served_count, w.uav_energy_j
        neighbourhood, rew = np.empty(served.shape), np.empty(served.shape)
        obs = np.empty(served.shape + (spec.obs_dim,), dtype=np.float32)
        mdp_fused.letter_step(w.uav_pos_m, served, self._served_prev, self._neighbourhood_prev, energy,
                              self._energy_prev, w.alive, was_alive, spec.broadcast_range_m**2, spec.coop_tie,
                              spec.obs_offset, spec.obs_scale, OBS_CEILING, neighbourhood, rew, obs)
        self._served_prev, self._energy_prev, self._neighbourhood_prev = served, energy, neighbourhood
        self._obs = obs
        return self._finish_step(metrics, rew)

    def _finish_step(self, metrics: StepMetrics, rew: np.ndarray):
        w = self.world
        self.episode.add(metrics, w.link.rate_bps, w.dt_s)
        terminated = ~w.alive
        truncated = np.full(terminated.shape, w.steps >= self.max_steps)
        return self._obs, rew, terminated, truncated, {"metrics": metrics}


class FleetParallelEnv(ParallelEnv):
    """PettingZoo ``ParallelEnv`` of one world; build it with :func:`parallel_env`."""

    metadata = {"name": "mad_ddqn_fleet_v0", "render_modes": [], "is_parallelizable": True}
    render_mode = None

    def __init__(self, scenario: Scenario | str | Mapping[str, Any] | None = None, **overrides: Any):
        self._batched = BatchedFleetEnv(scenario, n_worlds=1, **overrides)
        self.scenario = self._batched.scenario
        self.possible_agents = [f"uav_{j}" for j in range(self._batched.n_agents)]
        self.agents: list[str] = []
        self._index = {agent: j for j, agent in enumerate(self.possible_agents)}
        dim = self._batched.obs_dim
        low = np.concatenate([np.zeros(5), np.tile([-1.0, -1.0, -1.0, 0.0, 0.0], (dim - 5) // 5)]).astype(np.float32)
        high = np.concatenate([[1.0, 1.0, 1.0, 1.0, np.inf], np.ones(dim - 5)]).astype(np.float32)
        self._obs_space = {a: spaces.Box(low, high, dtype=np.float32) for a in self.possible_agents}
        self._act_space = {a: spaces.Discrete(N_ACTIONS) for a in self.possible_agents}
        self._actions = np.full((1, len(self.possible_agents)), N_ACTIONS - 1)

    @property
    def world(self) -> World:
        return self._batched.world

    def observation_space(self, agent: str):
        return self._obs_space[agent]

    def action_space(self, agent: str):
        return self._act_space[agent]

    def _infos(self) -> dict[str, dict[str, Any]]:
        # tolist() makes the Python ints and floats in one call instead of one conversion per agent.
        served, energy = self.world.link.served_count[0].tolist(), self.world.uav_energy_j[0].tolist()
        index = self._index
        return {a: {"served_users": served[index[a]], "energy_j": energy[index[a]]} for a in self.agents}

    def reset(self, seed: int | None = None, options: dict | None = None):
        obs = self._batched.reset(seed)[0]
        self.agents = self.possible_agents[:]
        return {a: obs[j] for j, a in enumerate(self.agents)}, self._infos()

    def step(self, actions: Mapping[str, int]):
        acts = self._actions
        acts[:] = N_ACTIONS - 1  # agents without an action (none should be missing) hover
        for agent, action in actions.items():
            acts[0, self._index[agent]] = action
        obs, rew, terminated, truncated, _ = self._batched.step(acts)
        live, index = self.agents, self._index
        rew, terminated, truncated = rew[0].tolist(), terminated[0].tolist(), truncated[0].tolist()
        o = {a: obs[0, index[a]] for a in live}
        r = {a: rew[index[a]] for a in live}
        te = {a: terminated[index[a]] for a in live}
        tr = {a: truncated[index[a]] for a in live}
        infos = self._infos()
        self.agents = [a for a in live if not (te[a] or tr[a])]
        return o, r, te, tr, infos

    def state(self) -> np.ndarray:
        """Every agent's observation, concatenated (for centralised critics such as MADDPG's)."""
        return self._batched._obs[0].reshape(-1).copy()

    def render(self) -> None:
        return None

    def close(self) -> None:
        return None


def parallel_env(scenario: Scenario | str | Mapping[str, Any] | None = None, **overrides: Any) -> FleetParallelEnv:
    """A PettingZoo ParallelEnv of the MAD-DDQN fleet; ``overrides`` as in :func:`make_scenario`."""
    return FleetParallelEnv(scenario, **overrides)
