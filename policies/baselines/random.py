"""Uniform random moves: the letter's random baseline."""

from __future__ import annotations

import numpy as np

from ..mdp import N_ACTIONS


class RandomPolicy:
    """Uniform over the seven moves, from its own seeded generator (an evaluation stays reproducible and does not
    disturb the world's random stream)."""

    name = "random"

    def __init__(self, seed: int | None = None):
        self.rng = np.random.default_rng(seed)

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.rng.integers(0, N_ACTIONS, size=obs.shape[:-1])
