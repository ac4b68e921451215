"""What a fleet policy is: the three kinds the evaluation steps, as typed protocols.

Every policy acts for a whole batch of worlds at once, on the fleet observation ``obs [B, N, obs_dim]``
(:func:`policies.mdp.fleet_observation`):

- :class:`ObservingPolicy` picks one of the seven moves per UAV from the observation alone: MAD-DDQN checkpoints
  (:class:`policies.checkpoint.NumpyPolicy`) and the random, hover, climb and grid baselines.
- :class:`WorldReadingPolicy` (``needs_env = True``) also reads the world it is stepped in: k-means placement,
  which looks at the users' positions. It exists for evaluation only; a flying agent has no such view.
- :class:`MovingPolicy` (``continuous = True``) moves each UAV by a continuous 2-D step at one altitude: MADDPG's
  actor.

A policy may carry ``spec`` (:class:`policies.mdp.AgentSpec`), the observation and step lengths it was trained
with; it then observes and moves through that spec in any scenario (:func:`policies.evaluation.judging.policy_spec`).
:func:`policies.evaluation.engine.policy_step` is the one place that tells the kinds apart.
"""

from __future__ import annotations

from typing import Any, Literal, Protocol, runtime_checkable

import numpy as np

__all__ = ["FleetPolicy", "MovingPolicy", "ObservingPolicy", "WorldReadingPolicy"]


@runtime_checkable
class ObservingPolicy(Protocol):
    def act(self, obs: np.ndarray) -> np.ndarray:
        """Actions ``[B, N]`` (0..6, :data:`policies.mdp.ACTION_NAMES`) for observations ``[B, N, obs_dim]``."""
        ...


@runtime_checkable
class WorldReadingPolicy(Protocol):
    needs_env: Literal[True]

    def act(self, obs: np.ndarray, env: Any) -> np.ndarray:
        """Actions ``[B, N]`` for observations ``[B, N, obs_dim]`` in ``env`` (a
        :class:`policies.env.BatchedFleetEnv`), whose world it may read."""
        ...


@runtime_checkable
class MovingPolicy(Protocol):
    continuous: Literal[True]
    altitude_m: float

    def moves_m(self, obs: np.ndarray) -> np.ndarray:
        """Horizontal moves ``[B, N, 2]`` in metres (east, north) for observations ``[B, N, obs_dim]``."""
        ...


FleetPolicy = ObservingPolicy | WorldReadingPolicy | MovingPolicy
