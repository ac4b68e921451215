"""The agent's policy: one network of a stacked MAD-DDQN checkpoint, run with numpy, swapped safely in flight.

A checkpoint holds N agents' networks; a drone flies network ``agent_index``. Loading goes through
:func:`policies.checkpoint.load_policy` (format, spec version, shapes, finite weights) and then checks what a flying
agent needs on top: the index is inside the fleet, and the stored scenario gives the start altitude, the step
length and the physics rate. Numpy only: no torch, no simulator.
"""

from __future__ import annotations

import functools
import logging
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from policies.checkpoint import CheckpointError, NumpyPolicy, load_policy, shipped_policy_path
from policies.flight import FlightSpec, flight_spec
from policies.mdp import AgentSpec
from policies.stacked import stacked_forward

__all__ = ["AgentPolicy", "CheckpointError", "PolicyFile", "check_swap", "load_agent_policy", "resolve_policy_path"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class AgentPolicy:
    path: Path
    agent_index: int
    n_agents: int
    network: NumpyPolicy  # a fleet of one: agent_index's weights
    metadata: dict[str, Any]
    flight: FlightSpec  # what flying it needs from its training world, typed

    @property
    def spec(self) -> AgentSpec:
        return self.network.spec

    @property
    def scenario(self) -> dict[str, Any]:
        return self.metadata.get("scenario", {})

    @property
    def start_altitude_m(self) -> float:
        return self.flight.start_altitude_m

    @property
    def dt_s(self) -> float:
        return self.flight.dt_s

    @property
    def physics_rate_hz(self) -> float:
        return self.flight.physics_rate_hz

    @property
    def area_origin_deg(self) -> tuple[float, float] | None:
        """Latitude and longitude of the area's corner in the stored scenario (None in a scenario without one)."""
        return self.flight.area_origin_deg

    @functools.cached_property
    def _layers(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """This agent's weights as contiguous 2-D arrays: the per-decision path is three small matmuls."""
        return [(np.ascontiguousarray(w[0]), np.ascontiguousarray(b[0])) for w, b in self.network.layers]

    def q_values(self, obs: np.ndarray) -> np.ndarray:
        """``Q [7]`` of this agent's network for one observation ``[5]`` (the kernel of NumpyPolicy's, 2-D)."""
        return stacked_forward(self._layers, np.asarray(obs, dtype=np.float32))

    def describe(self) -> str:
        return f"{self.path.name} (agent {self.agent_index} of {self.n_agents})"


def resolve_policy_path(policy: str | Path | None, fleet_size: int) -> Path:
    """``policy`` as given, or the shipped checkpoint for ``fleet_size`` (refused, listing the sizes shipped)."""
    return Path(policy) if policy is not None else shipped_policy_path(fleet_size)


def load_agent_policy(path: str | Path, agent_index: int) -> AgentPolicy:
    """Load and validate the checkpoint for agent ``agent_index``; raises :class:`CheckpointError` saying why."""
    path = Path(path)
    fleet = load_policy(path)
    if not 0 <= agent_index < fleet.n_agents:
        raise CheckpointError(f"{path}: agent index {agent_index} is outside this {fleet.n_agents}-agent policy "
                              f"(allowed 0..{fleet.n_agents - 1})")
    meta = fleet.metadata
    return AgentPolicy(path, agent_index, fleet.n_agents, fleet.agent(agent_index), meta, flight_spec(meta, str(path)))


def check_swap(flying: AgentPolicy, new: AgentPolicy) -> None:
    """Refuse, saying why, a policy that cannot replace ``flying`` in flight: one for another fleet size (the
    agent's index and neighbours are the fleet's), or another step length or physics rate (the step loop and the
    streams asked for at start-up are timed by them)."""
    if new.n_agents != flying.n_agents:
        raise CheckpointError(f"{new.path} is a policy for {new.n_agents} UAVs, but this agent flies in a fleet of "
                              f"{flying.n_agents}: restart the fleet to change its size")
    for name, unit, old_value, new_value in (("step length dt_s", "s", flying.dt_s, new.dt_s),
                                             ("physics rate", "Hz", flying.physics_rate_hz, new.physics_rate_hz)):
        if not math.isclose(old_value, new_value, rel_tol=1e-9):
            raise CheckpointError(f"{new.path}: {name} {new_value:g} {unit}, but this agent flies with "
                                  f"{old_value:g} {unit}: restart the agent to change it")


class PolicyFile:
    """Tells when the checkpoint file changed on disk (modification time, size and inode)."""

    def __init__(self, path: Path):
        self.path = path
        self._stamp = self._read()

    def _read(self) -> tuple[int, int, int] | None:
        try:
            st = os.stat(self.path)
        except OSError:
            return None
        return st.st_mtime_ns, st.st_size, st.st_ino

    def changed(self) -> bool:
        stamp = self._read()
        if stamp is None or stamp == self._stamp:
            return False
        self._stamp = stamp
        return True
