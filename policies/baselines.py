"""Baseline policies over the batched interface: ``act(obs [B, N, 5]) -> actions [B, N]``.

A policy is any object with ``act(obs)``; the random one draws from its own seeded generator so that an
evaluation is reproducible and does not disturb the world's random stream.
"""

from __future__ import annotations

import numpy as np

from .mdp import ACTION_NAMES, N_ACTIONS

__all__ = ["HoverPolicy", "RandomPolicy", "make_baseline", "BASELINES"]


class RandomPolicy:
    """Uniform over the seven moves: the letter's random baseline."""

    name = "random"

    def __init__(self, seed: int | None = None):
        self.rng = np.random.default_rng(seed)

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.rng.integers(0, N_ACTIONS, size=obs.shape[:-1])


class HoverPolicy:
    """Stay where the episode started (a lower bound on energy, a reference for coverage)."""

    name = "hover"
    _HOVER = ACTION_NAMES.index("hover")

    def __init__(self, seed: int | None = None):
        del seed

    def act(self, obs: np.ndarray) -> np.ndarray:
        return np.full(obs.shape[:-1], self._HOVER)


BASELINES = {"random": RandomPolicy, "hover": HoverPolicy}


def make_baseline(name: str, seed: int | None = None):
    try:
        return BASELINES[name](seed)
    except KeyError:
        raise ValueError(f"unknown baseline {name!r}; choose from {', '.join(BASELINES)}") from None
