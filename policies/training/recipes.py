"""Named training recipes: a reward and the training values that go with it, selected with ``uav-train --recipe``.

- ``letter``: the letter's MAD-DDQN as published (eq. 10-11 reward, one world per step, table I values). Kept
  unchanged to reproduce the paper; its reward does not rank policies by EE in this world (``research/results.md``).
- ``difference``: the project's recipe (measured in ``research/results.md``). The reward is the difference
  reward of the fleet's energy efficiency (:func:`policies.rewards.fleet_ee_difference`, computed by the
  simulator: centralised training, decentralised execution); each agent also observes its 3 nearest neighbours
  within broadcast range (offset and users served: the fields of their bus messages, spec version 2); discount
  0.99 (a UAV needs tens of steps to reach a better place, beyond the horizon of 0.95); exploration ends at 0.1
  (at 0.01 the greedy policy degraded once the memory held greedy data only); learning rate 5e-4 (it reaches the
  grid's EE in 3 instead of 5 episodes at 1e-4, same peak); 16 worlds per step, so that the
  paper's budget of transitions per agent costs 16 times fewer learning steps, with a mini-batch of 256 and a
  replay memory of 100,000 transitions per agent (10,000 would hold six batched steps of history). The actions
  and the network's hidden layers are the letter's.

- ``neighbours``: the ``difference`` recipe's set-up with the letter's reward (eq. 10-11).
- ``batched``: the letter's recipe unchanged (reward, observation, table I values) but 16 worlds per step for 16
  episodes (the paper's transitions per agent in 24,000 learning steps instead of 375,000) and a validation
  snapshot every episode: measured best at 6 UAVs (5 seeds: 2.49x random, sd 0.03; 1.13x the grid at 350 m) and at
  4 (3 seeds: 1.01x the grid on average, the best on validation 1.04x), against 1.2-1.3x random for the
  one-world, last-network run of the paper's budget. Training the letter's reward longer moves the greedy policy
  away from EE (``research/results.md``): fewer learning steps per transition and model selection are what it needs.

A recipe gives defaults; ``--config FIELD=VALUE`` still overrides any of them, and the checkpoint records both the
recipe's name and every value used.
"""

from __future__ import annotations

from typing import Any

from .config import TrainConfig
from .setups import setup_training

__all__ = ["RECIPES", "recipe_config"]

RECIPES: dict[str, dict[str, Any]] = {
    "letter": {},
    "difference": {
        "reward": "fleet_ee_difference",
        "neighbour_slots": 3,
        "gamma": 0.99,
        "epsilon_end": 0.1,
        "learning_rate": 5e-4,
        "n_worlds": 16,
        "batch_size": 256,
        "replay_capacity": 100_000,
        # 16 worlds x 1500 steps x 16 episodes = 384,000 transitions per agent: the paper's 375,000, in 24,000
        # learning steps instead of 375,000.
        "episodes": 16,
        "validate_every": 1,
    },
}


# Measured after the difference recipe (research/results.md, section 5): the letter's reward in the same
# set-up (neighbours in view, discount 0.99, lr 5e-4, 16 worlds per step) learns as well or better: 2.25x random
# at 6 UAVs over 2 seeds, 2.70x at 4. The neighbour information, not the reward, is what made the agents learn.
RECIPES["neighbours"] = {**RECIPES["difference"], "reward": "letter"}
# Measured last (research/results.md, section 7): the letter's recipe, batched over 16 worlds and selected.
RECIPES["batched"] = {"n_worlds": 16, "episodes": 16, "validate_every": 1}


def recipe_config(name: str, setup: str = "letter", **overrides: Any) -> TrainConfig:
    """The :class:`TrainConfig` of recipe ``name`` in set-up ``setup`` (:mod:`policies.training.setups`), then
    ``overrides``."""
    if name not in RECIPES:
        raise ValueError(f"unknown recipe {name!r}; choose from {', '.join(RECIPES)}")
    return TrainConfig.from_dict({**TrainConfig().to_dict(), **RECIPES[name], "recipe": name,
                                  **setup_training(setup), **overrides})
