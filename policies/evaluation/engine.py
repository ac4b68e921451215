"""The one Monte-Carlo engine: a policy on seeded batched worlds.

``uav-eval`` (:func:`policies.evaluation.evaluate.evaluate`), the grid's cells (:mod:`policies.evaluation.grid`),
training's validation and the fleet's same-world baselines (:mod:`policies.fleet_queries.same_world`) all run their
episodes here, so a policy meets the same worlds and the same stepping whoever asks.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from sim_bridge.world import EpisodeMetrics, Scenario

from ..env import BatchedFleetEnv
from ..maddpg.policy import move_targets
from ..protocol import FleetPolicy
from .judging import policy_spec

__all__ = ["apply_action", "policy_action", "policy_step", "run_episodes", "run_episodes_together"]

StepResult = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]
Action = tuple[str, np.ndarray]  # ("targets", positions [B, N, 3]) or ("moves", actions [B, N])


def policy_action(env: BatchedFleetEnv, policy: FleetPolicy, obs: np.ndarray) -> Action:
    """What ``policy`` does in ``env`` from observations ``obs``, whatever its kind (:mod:`policies.protocol`):
    position targets for a continuous policy, else one of the seven moves per UAV."""
    if getattr(policy, "continuous", False):
        return "targets", move_targets(env.world.uav_pos_m, policy.moves_m(obs), policy.altitude_m)
    return "moves", policy.act(obs, env) if getattr(policy, "needs_env", False) else policy.act(obs)


def apply_action(env: BatchedFleetEnv, action: Action) -> StepResult:
    """Step ``env`` with :func:`policy_action`'s action; returns the environment's ``obs, reward, terminated,
    truncated, info``."""
    kind, value = action
    return env.step_to(value) if kind == "targets" else env.step(value)


def policy_step(env: BatchedFleetEnv, policy: FleetPolicy, obs: np.ndarray) -> StepResult:
    """One step of ``policy`` in ``env`` from observations ``obs``."""
    return apply_action(env, policy_action(env, policy, obs))


def run_episodes(policy: FleetPolicy, scenario: Scenario, n_worlds: int, steps: int, world_seed: int,
                 advance: Callable[[int], None] | None = None,
                 on_step: Callable[[int, dict[str, Any]], None] | None = None, threads: int = 1) -> EpisodeMetrics:
    """``n_worlds`` episodes of ``steps`` steps under ``policy``, stepped together, in the worlds of ``world_seed``
    (a seed of the ``world`` stream, :mod:`policies.seeding`); the episodes' metrics.

    The policy observes and moves through its own spec if it has one (:func:`policy_spec`, which refuses a
    scenario outside its training bounds). ``advance(n_worlds)`` is called after every step (a progress bar);
    ``on_step(k, info)`` with step ``k`` (1-based) and the environment's ``info`` (its ``metrics``); the worlds
    step on ``threads`` threads (the same numbers on any count).
    """
    step_info = None if on_step is None else (lambda k, infos: on_step(k, infos[0]))
    return run_episodes_together([policy], scenario, n_worlds, steps, world_seed, advance, step_info, threads)[0][0]


def run_episodes_together(policies: list[FleetPolicy], scenario: Scenario, n_worlds: int, steps: int,
                          world_seed: int, advance: Callable[[int], None] | None = None,
                          on_step: Callable[[int, list[dict[str, Any]]], None] | None = None,
                          threads: int = 1) -> tuple[list[EpisodeMetrics], list[float]]:
    """:func:`run_episodes` of several policies on the same worlds at once: their metrics, each the same as alone,
    and the seconds each spent deciding and stepping.

    The worlds differ only in the UAVs, so the ground users move once, in the first policy's world, and the others
    read them (:meth:`sim_bridge.world.World.share_users`): every policy decides on the step's users before any
    world steps, then the first world steps (and moves the users), then the others. ``advance`` gets
    ``n_worlds`` per policy and step, ``on_step(k, infos)`` every environment's ``info``.
    """
    envs = [BatchedFleetEnv(scenario, n_worlds=n_worlds, seed=world_seed, spec=policy_spec(p, scenario),
                            threads=threads) for p in policies]
    obs = [env.reset(world_seed) for env in envs]
    for env in envs[1:]:
        env.world.share_users(envs[0].world)
    seconds = [0.0] * len(envs)
    for k in range(1, steps + 1):
        actions = []
        for i, (env, policy) in enumerate(zip(envs, policies, strict=True)):
            started = time.perf_counter()
            actions.append(policy_action(env, policy, obs[i]))
            seconds[i] += time.perf_counter() - started
        infos = []
        for i, (env, action) in enumerate(zip(envs, actions, strict=True)):
            started = time.perf_counter()
            obs[i], *_, info = apply_action(env, action)
            seconds[i] += time.perf_counter() - started
            infos.append(info)
        if on_step is not None:
            on_step(k, infos)
        if advance is not None:
            advance(n_worlds * len(envs))
    return [env.episode for env in envs], seconds
