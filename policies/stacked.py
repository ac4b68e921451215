"""The one forward pass of a stacked network, in numpy: every policy file's networks run through it.

A fleet's N networks are stacked, ``weight [N, in, out]`` and ``bias [N, out]``, and observations arranged
``[N, batch, in]`` (agent j's rows through network j, one matmul per layer for the whole fleet). A single drone's
agent keeps its own network as 2-D ``[in, out]`` weights and feeds one observation ``[in]``: the same code serves
it. ReLU between layers; the last layer's output is linear (Q-values) or goes through ``out_activation`` (MADDPG's
actor: ``np.tanh``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

__all__ = ["stacked_forward", "fleet_batch", "from_fleet_batch"]


def stacked_forward(layers: Sequence[tuple[np.ndarray, np.ndarray]], x: np.ndarray,
                    out_activation: Callable[[np.ndarray], np.ndarray] | None = None) -> np.ndarray:
    """``x`` ``[N, batch, in]`` (stacked weights) or ``[in]`` / ``[batch, in]`` (2-D weights) through ``layers``."""
    last = len(layers) - 1
    for i, (w, b) in enumerate(layers):
        x = x @ w + (b[:, None, :] if w.ndim == 3 else b)
        if i < last:
            np.maximum(x, 0.0, out=x)
        elif out_activation is not None:
            x = out_activation(x)
    return x


def fleet_batch(obs: np.ndarray, n_agents: int) -> tuple[np.ndarray, tuple[int, ...]]:
    """Observations ``[..., N, in]`` as ``[N, batch, in]`` float32, and the leading shape to restore."""
    obs = np.asarray(obs, dtype=np.float32)
    return np.moveaxis(obs.reshape(-1, n_agents, obs.shape[-1]), 1, 0), obs.shape[:-2]


def from_fleet_batch(x: np.ndarray, lead: tuple[int, ...]) -> np.ndarray:
    """``[N, batch, out]`` back to ``[..., N, out]``."""
    return np.moveaxis(x, 0, 1).reshape(*lead, x.shape[0], x.shape[-1])
