"""Climb to the top altitude, then hover: the widest footprint without moving sideways."""

from __future__ import annotations

import numpy as np

from ..mdp import ACTION_NAMES

UP, HOVER = ACTION_NAMES.index("+z"), ACTION_NAMES.index("hover")
# Normalised altitude counted as "at the top": the observation clips at 1, and the last move stops at the bound.
_TOP = 1.0 - 1e-6


class ClimbPolicy:
    name = "climb"

    def __init__(self, seed: int | None = None):
        del seed

    def act(self, obs: np.ndarray) -> np.ndarray:
        return np.where(np.asarray(obs)[..., 2] < _TOP, UP, HOVER)
