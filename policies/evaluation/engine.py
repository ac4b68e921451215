"""The one Monte-Carlo engine: a policy on seeded batched worlds.

``uav-eval`` (:func:`policies.evaluation.evaluate.evaluate`), the grid's cells (:mod:`policies.evaluation.grid`),
training's validation and the fleet's same-world baselines (:mod:`policies.fleet_queries.same_world`) all run their
episodes here, so a policy meets the same worlds and the same stepping whoever asks.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from sim_bridge.world import EpisodeMetrics, Scenario

from ..env import BatchedFleetEnv
from ..maddpg.policy import move_targets
from ..protocol import FleetPolicy
from .judging import policy_spec

__all__ = ["policy_step", "run_episodes"]

StepResult = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]


def policy_step(env: BatchedFleetEnv, policy: FleetPolicy, obs: np.ndarray) -> StepResult:
    """One step of ``policy`` in ``env`` from observations ``obs``, whatever its kind (:mod:`policies.protocol`);
    returns the environment's ``obs, reward, terminated, truncated, info``."""
    if getattr(policy, "continuous", False):
        return env.step_to(move_targets(env.world.uav_pos_m, policy.moves_m(obs), policy.altitude_m))
    return env.step(policy.act(obs, env) if getattr(policy, "needs_env", False) else policy.act(obs))


def run_episodes(policy: FleetPolicy, scenario: Scenario, n_worlds: int, steps: int, world_seed: int,
                 advance: Callable[[int], None] | None = None,
                 on_step: Callable[[int, dict[str, Any]], None] | None = None) -> EpisodeMetrics:
    """``n_worlds`` episodes of ``steps`` steps under ``policy``, stepped together, in the worlds of ``world_seed``
    (a seed of the ``world`` stream, :mod:`policies.seeding`); the episodes' metrics.

    The policy observes and moves through its own spec if it has one (:func:`policy_spec`, which refuses a
    scenario outside its training bounds). ``advance(n_worlds)`` is called after every step (a progress bar);
    ``on_step(k, info)`` with step ``k`` (1-based) and the environment's ``info`` (its ``metrics``).
    """
    env = BatchedFleetEnv(scenario, n_worlds=n_worlds, seed=world_seed, spec=policy_spec(policy, scenario))
    obs = env.reset(world_seed)
    for k in range(1, steps + 1):
        obs, *_, info = policy_step(env, policy, obs)
        if on_step is not None:
            on_step(k, info)
        if advance is not None:
            advance(n_worlds)
    return env.episode
