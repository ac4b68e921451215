"""Hover where the episode started: a lower bound on energy, a reference for coverage."""

from __future__ import annotations

import numpy as np

from ..mdp import ACTION_NAMES

HOVER = ACTION_NAMES.index("hover")


class HoverPolicy:
    name = "hover"
    _HOVER = HOVER

    def __init__(self, seed: int | None = None):
        del seed

    def act(self, obs: np.ndarray) -> np.ndarray:
        return np.full(obs.shape[:-1], self._HOVER)
