"""The training state file of ``uav-train`` (``train_state.pt``): its format, its atomic write, and the checks a
state must pass before a run resumes from it (same format version, scenario and configuration).

What the state holds is the trainer's to say (:meth:`policies.training.train.Trainer.state_dict`); this module only
frames, writes and vets it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from sim_bridge.world import Scenario, ScenarioError, load_scenario

from .config import TrainConfig

__all__ = ["STATE_FILE", "STATE_FORMAT", "STATE_VERSION", "read_state", "write_state"]

STATE_FILE = "train_state.pt"
STATE_FORMAT, STATE_VERSION = "mad-ddqn-train-state", 2


def write_state(folder: Path, state: dict[str, Any]) -> Path:
    """``state`` as ``folder/train_state.pt``, written whole or not at all (a temporary file, then renamed)."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / STATE_FILE
    tmp = path.with_suffix(".tmp")
    torch.save({"format": STATE_FORMAT, "version": STATE_VERSION, **state}, tmp)
    tmp.replace(path)
    return path


def read_state(path: Path, config: TrainConfig, scenario: Scenario) -> dict[str, Any]:
    """The state at ``path``, refused (``ValueError``) unless a run of ``config`` in ``scenario`` may resume it."""
    state = torch.load(path, weights_only=True)
    if state.get("format") != STATE_FORMAT:
        raise ValueError(f"{path} is not a MAD-DDQN training state")
    if state.get("version") != STATE_VERSION:
        # Version 1 had one random stream for exploration and replay, one replay count for the whole fleet and
        # the episode length in the configuration: it cannot be continued as the run it was.
        raise ValueError(f"{path} is a version-{state.get('version')} training state; this uav-train resumes "
                         f"version {STATE_VERSION} only: use --restart to start over, or another --out")
    # The number of episodes may grow on resume (train longer); everything else must match.
    mine = {**config.to_dict(), "episodes": None}
    # A state written before a configuration field existed ran with that field's default.
    saved_config = TrainConfig.from_dict({**TrainConfig().to_dict(), **state["config"]}).to_dict()
    # The saved scenario is read through load_scenario, so that keys added to the defaults since (with their
    # default values) do not count as a change.
    try:
        same_scenario = load_scenario(state["scenario"]) == scenario
    except ScenarioError:
        same_scenario = False
    if {**saved_config, "episodes": None} != mine or not same_scenario:
        raise ValueError(f"{path} was written for another scenario or configuration; use another --out or "
                         f"--restart to start over")
    return state
