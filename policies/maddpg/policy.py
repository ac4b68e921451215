"""The MADDPG actor with numpy alone: its policy file, and stepping a batched environment with continuous moves.

A policy file holds, for N agents, stacked actor weights ``layer{i}.weight [N, in, out]`` and ``layer{i}.bias
[N, out]`` (float32), and in the safetensors metadata (key ``mad_ddqn``, as MAD-DDQN's files, so one header reader
serves both) a JSON document whose ``format`` and ``kind`` are ``maddpg-actor``: the agent spec the observations are
normalised with, the fixed altitude, the largest move, the training configuration and budget. :func:`policy_kind`
tells the two kinds apart without loading the weights. A ``.json`` copy sits beside the file.

Action of agent j: ``tanh`` outputs times ``max_move_m``, then scaled down to a length of at most ``max_move_m``;
the position target is the current x, y plus that move, at ``altitude_m`` (climbing there at the vehicle's vertical
speed from the start altitude).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..checkpoint import CheckpointError, network_sizes, read_metadata, read_stacked, stacked_layers, write_stacked
from ..mdp import AgentSpec
from ..stacked import fleet_batch, from_fleet_batch, stacked_forward

__all__ = ["KIND", "MaddpgPolicy", "actor_forward", "load_maddpg", "policy_kind", "save_maddpg", "step_moves"]

KIND = "maddpg-actor"
FORMAT_VERSION = 1


def actor_forward(layers: list[tuple[np.ndarray, np.ndarray]], obs: np.ndarray, max_move_m: float) -> np.ndarray:
    """Moves ``[..., N, 2]`` in metres for observations ``[..., N, in]`` through stacked layers ``[N, in, out]``."""
    x, lead = fleet_batch(obs, layers[0][0].shape[0])
    move = from_fleet_batch(stacked_forward(layers, x, np.tanh), lead) * np.float32(max_move_m)
    return clip_length(move, max_move_m)


def clip_length(move_m: np.ndarray, max_move_m: float) -> np.ndarray:
    """Scale each 2-D move down to a length of at most ``max_move_m`` (direction kept)."""
    length = np.sqrt(np.sum(np.square(move_m), axis=-1, keepdims=True))
    return move_m * np.minimum(1.0, max_move_m / np.maximum(length, 1e-9))


class MaddpgPolicy:
    """Decentralised MADDPG actors: ``moves_m(obs [..., N, 5]) -> [..., N, 2]``; :meth:`targets_m` for a world."""

    name = "maddpg"
    continuous = True  # the evaluation steps it with step_moves, not with the seven discrete actions

    def __init__(self, layers: list[tuple[np.ndarray, np.ndarray]], metadata: dict[str, Any]):
        self.layers = layers
        self.metadata = metadata
        self.n_agents = layers[0][0].shape[0]
        self.spec = AgentSpec.from_dict(metadata["agent_spec"])
        self.altitude_m = float(metadata["altitude_m"])
        self.max_move_m = float(metadata["max_move_m"])

    def moves_m(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs)
        if obs.shape[-2:] != (self.n_agents, self.spec.obs_dim):
            raise ValueError(f"observations must end in ({self.n_agents}, {self.spec.obs_dim}), got {obs.shape}")
        return actor_forward(self.layers, obs, self.max_move_m)

    def act(self, obs: np.ndarray, env: Any = None) -> np.ndarray:
        raise TypeError("maddpg moves continuously: step it with policies.maddpg.step_moves(env, policy.moves_m(obs), "
                        "policy.altitude_m), as policies.evaluation.grid does")


def step_moves(env: Any, moves_m: np.ndarray, altitude_m: float) -> np.ndarray:
    """Step a :class:`~policies.env.BatchedFleetEnv` with continuous moves ``[B, N, 2]`` at ``altitude_m``.

    Through :meth:`~policies.env.BatchedFleetEnv.step_to`, so the world, the episode metrics and the observations
    advance exactly as for a discrete policy; returns the new observations. A target is clamped to the bounds.
    """
    return env.step_to(move_targets(env.world.uav_pos_m, moves_m, altitude_m))[0]


def move_targets(pos_m: np.ndarray, moves_m: np.ndarray, altitude_m: float) -> np.ndarray:
    """Position targets ``[B, N, 3]``: positions ``pos_m`` moved by ``moves_m [B, N, 2]``, at ``altitude_m``."""
    target = pos_m.copy()
    target[..., :2] += moves_m
    target[..., 2] = altitude_m
    return target


def save_maddpg(path: str | Path, layers: list[tuple[np.ndarray, np.ndarray]], metadata: dict[str, Any]) -> Path:
    """Write actor ``layers`` and ``metadata`` (``agent_spec``, ``altitude_m``, ``max_move_m``, ...) to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = {"format": KIND, "kind": KIND, "format_version": FORMAT_VERSION, "n_agents": int(layers[0][0].shape[0]),
            "layer_sizes": [int(layers[0][0].shape[1])] + [int(w.shape[2]) for w, _ in layers], **metadata}
    return write_stacked(path, layers, meta)


def policy_kind(path: str | Path) -> str:
    """``maddpg-actor`` or ``mad-ddqn-policy``: what a policy file holds, from its header alone."""
    meta = read_metadata(Path(path))
    return str(meta.get("kind", meta.get("format")))


def load_maddpg(path: str | Path, n_agents: int | None = None) -> MaddpgPolicy:
    """Load a ``maddpg-actor`` file; ``n_agents``, if given, must match. Refuses other kinds and bad tensors."""
    path = Path(path)
    tensors, meta = read_stacked(path)
    if meta.get("kind") != KIND or meta.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"{path}: kind {meta.get('kind', meta.get('format'))!r} version "
                              f"{meta.get('format_version')!r}; this loader reads {KIND!r} version {FORMAT_VERSION}")
    _, sizes = network_sizes(path, meta)
    if sizes[-1] != 2:
        raise CheckpointError(f"{path}: an actor ends in 2 outputs (dx, dy), this one in {sizes[-1]}")
    layers = stacked_layers(path, tensors, meta, n_agents)
    try:
        return MaddpgPolicy(layers, meta)
    except (KeyError, ValueError, TypeError) as exc:
        raise CheckpointError(f"{path}: bad metadata: {exc}") from exc
