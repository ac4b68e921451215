"""Named training recipes: a reward and the training values that go with it, selected with ``uav-train --recipe``.

- ``letter``: the letter's MAD-DDQN as published (eq. 10-11 reward, one world per step, table I values), kept
  unchanged to reproduce the paper.
- ``difference``: the project's recipe. The reward is the difference reward of the fleet's energy efficiency
  (:func:`policies.rewards.fleet_ee_difference`, computed by the simulator: centralised training, decentralised
  execution); each agent also observes its 3 nearest neighbours within broadcast range (offset and users served:
  the fields of their bus messages, spec version 2); discount 0.99 (a UAV needs tens of steps to reach a better
  place); exploration ends at 0.1; learning rate 5e-4; 16 worlds per step, so that the paper's budget of
  transitions per agent takes 16 times fewer learning steps, with a mini-batch of 256 and a replay memory of
  100,000 transitions per agent (10,000 would hold six batched steps of history); a validation snapshot every
  episode. The actions and the network's hidden layers are the letter's.
- ``neighbours``: the ``difference`` recipe's set-up with the letter's reward (eq. 10-11).
- ``batched``: the letter's recipe unchanged (reward, observation, table I values) but 16 worlds per step for 16
  episodes (the paper's transitions per agent in 24,000 learning steps instead of 375,000) and a validation
  snapshot every episode, the policy file holding the best one.

Why each value, and how each recipe fares against random placement and the grid (seeds, intervals):
``research/results.md``, sections 1 (the letter's reward), 3-4 (``difference``), 5 (``neighbours``) and 7
(``batched``).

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


# The difference recipe's set-up with the letter's reward (the ablation of research/results.md, section 5).
RECIPES["neighbours"] = {**RECIPES["difference"], "reward": "letter"}
# The letter's recipe, batched over 16 worlds and selected on validation (research/results.md, section 7).
RECIPES["batched"] = {"n_worlds": 16, "episodes": 16, "validate_every": 1}


def recipe_config(name: str, setup: str = "letter", **overrides: Any) -> TrainConfig:
    """The :class:`TrainConfig` of recipe ``name`` in set-up ``setup`` (:mod:`policies.training.setups`), then
    ``overrides``."""
    if name not in RECIPES:
        raise ValueError(f"unknown recipe {name!r}; choose from {', '.join(RECIPES)}")
    return TrainConfig.from_dict({**TrainConfig().to_dict(), **RECIPES[name], "recipe": name,
                                  **setup_training(setup), **overrides})
