"""Every policy by name, in one registry: what ``uav-eval``, the grid and the fleet's checks can run.

Names: the observing baselines (``random``, ``hover``, ``climb``, ``grid``), the world-reading one (``kmeans``),
the shipped MAD-DDQN checkpoints (``mad-ddqn``: the project's recipe; ``mad-ddqn-letter``: the letter's, in either
set-up), the shipped MADDPG actors (``maddpg``), or the path of a policy file of either kind. Each is built for
one fleet size; a name that has no policy at that size (no shipped file) raises :class:`Unavailable`.
"""

from __future__ import annotations

import hashlib
from importlib import resources
from pathlib import Path
from typing import Any

from sim_bridge.world import Scenario

from ..baselines import BASELINES, WORLD_BASELINES, make_baseline
from ..checkpoint import CheckpointError, load_policy, shipped_policy_path
from ..maddpg.policy import KIND as MADDPG_KIND
from ..maddpg.policy import load_maddpg, policy_kind
from ..mdp import AgentSpec
from ..protocol import FleetPolicy

__all__ = ["SHIPPED_RECIPES", "Unavailable", "load_policy_file", "make_policy", "policy_names", "policy_path",
           "policy_source", "shipped_prefix"]

# --policy names of the shipped checkpoints and their file prefix in policies/checkpoints/.
SHIPPED_RECIPES = {"mad-ddqn": "mad_ddqn", "mad-ddqn-letter": "mad_ddqn_letter"}
MADDPG = "maddpg"
GRID_ALTITUDE_M = 350.0  # the grid baseline's cells, m (uav-eval --grid-altitude's default)


class Unavailable(Exception):
    """A policy that does not exist for a fleet size (no checkpoint), or a policy file that cannot be read."""


def policy_names() -> list[str]:
    """Every name :func:`make_policy` knows (a policy file's path aside)."""
    return sorted(BASELINES) + list(WORLD_BASELINES) + list(SHIPPED_RECIPES) + [MADDPG]


def shipped_prefix(name: str, setup: str = "letter") -> str:
    """File prefix of shipped policy ``name`` in set-up ``setup``: the letter's recipe was trained in both set-ups
    (``mad_ddqn_letter_authors_nN`` in the authors'); the project's recipe in the letter's only."""
    prefix = SHIPPED_RECIPES[name]
    return f"{prefix}_authors" if setup == "authors" and name == "mad-ddqn-letter" else prefix


def maddpg_path(n_uavs: int) -> Path:
    return Path(str(resources.files("policies").joinpath("checkpoints"))) / f"maddpg_n{n_uavs}.safetensors"


def policy_path(name: str, n_uavs: int, setup: str = "letter") -> Path | None:
    """The policy file behind ``name`` at ``n_uavs`` (None for a baseline); raises
    :class:`~policies.checkpoint.CheckpointError` for a shipped name that has no file at that size."""
    if name in BASELINES or name in WORLD_BASELINES:
        return None
    if name in SHIPPED_RECIPES:
        return shipped_policy_path(n_uavs, shipped_prefix(name, setup))
    return maddpg_path(n_uavs) if name == MADDPG else Path(name)


def make_policy(name: str, n_uavs: int, scenario: Scenario, seed: int, grid_altitude_m: float = GRID_ALTITUDE_M,
                setup: str = "letter") -> FleetPolicy:
    """The policy ``name`` for ``n_uavs`` UAVs in ``scenario`` (shipped ones: of set-up ``setup``), a baseline seeded
    with ``seed``. Raises :class:`Unavailable` when there is none, :class:`ValueError` for an unknown name."""
    if name in BASELINES:
        options = {"altitude_m": grid_altitude_m} if name == "grid" else {}
        return make_baseline(name, seed=seed, spec=AgentSpec.from_scenario(scenario), **options)
    if name in WORLD_BASELINES:
        return WORLD_BASELINES[name](seed)
    if name not in SHIPPED_RECIPES and name != MADDPG and Path(name).suffix != ".safetensors" \
            and not Path(name).is_file():
        raise ValueError(f"unknown policy {name!r}; choose from {', '.join(policy_names())} or a policy file path")
    try:
        path = policy_path(name, n_uavs, setup)
        if name == MADDPG and not path.is_file():
            raise Unavailable(f"no shipped maddpg policy for {n_uavs} UAVs ({path.name})")
        return load_policy_file(path, n_uavs)
    except CheckpointError as exc:
        raise Unavailable(str(exc)) from None


def load_policy_file(path: Path, n_uavs: int) -> FleetPolicy:
    """The policy in file ``path``, of either kind (a MAD-DDQN checkpoint or a MADDPG actor), for ``n_uavs`` UAVs;
    raises :class:`~policies.checkpoint.CheckpointError` naming what is wrong with it."""
    if path.is_file() and policy_kind(path) == MADDPG_KIND:
        return load_maddpg(path, n_agents=n_uavs)
    return load_policy(path, n_agents=n_uavs)


def policy_source(name: str, n_uavs: int, setup: str = "letter") -> dict[str, Any] | None:
    """The policy file behind ``name`` at ``n_uavs`` and its SHA-256 (None for a baseline)."""
    path = policy_path(name, n_uavs, setup)
    if path is None:
        return None
    return {"path": str(path), "sha256": hashlib.sha256(path.read_bytes()).hexdigest()}
