"""The two set-ups of docs/model.md (section 6), selected with one option, ``--setup letter|authors``.

A set-up has a world part and a training part. The world part is a scenario overlay
(:data:`sim_bridge.world.scenario.SETUPS`: ``sim_bridge/scenarios/authors.yaml`` holds the fixed map, the fixed
starts, the users that do not move, the tie worth 0 and the 3 nearest UAVs as the neighbourhood, each with its
source); the training part is below. ``letter`` changes nothing: the defaults are the letter's set-up.

Precedence, lowest first: the recipe's values, the set-up's, then ``--config FIELD=VALUE``. The checkpoint records
the set-up's name, the scenario and every training value, so a file says which set-up made it.
"""

from __future__ import annotations

from typing import Any

from .config import SETUP_NAMES

__all__ = ["SETUP_TRAINING", "setup_training"]

SETUP_TRAINING: dict[str, dict[str, Any]] = {
    "letter": {},
    "authors": {
        "target_update_every": 1000,  # DDQAgent.py: replace_target_cnt = 1000
        "rmsprop_eps": 0.01,  # DeepQNetwork.py: optim.RMSprop(lr, alpha=0.99, eps=0.01)
        "rmsprop_alpha": 0.99,
        "epsilon_schedule": "per_episode",  # main loop: epsilon -= 1 / (n_games_exp + 1) after each episode
        "epsilon_end": 0.01,  # ... while epsilon > 0.01
    },
}
assert tuple(SETUP_TRAINING) == SETUP_NAMES


def setup_training(setup: str) -> dict[str, Any]:
    """The training values of set-up ``setup`` (with its name), or a ValueError naming the set-ups."""
    if setup not in SETUP_TRAINING:
        raise ValueError(f"unknown set-up {setup!r}; choose from {', '.join(SETUP_TRAINING)}")
    return {**SETUP_TRAINING[setup], "setup": setup}
