"""The world model of docs/model.md in numpy: scenario, users, radio, energy, kinematics, metrics, the batched World."""

from .energy import PropulsionModel
from .kinematics import Kinematics
from .metrics import EpisodeMetrics, StepMetrics, jain_index
from .radio import LinkState, RadioModel
from .scenario import Scenario, ScenarioError, load_scenario, parse_override
from .scenario_args import add_scenario_arguments, positive_seconds, scenario_from_args, world_seed
from .world import World

__all__ = [
    "EpisodeMetrics",
    "Kinematics",
    "LinkState",
    "PropulsionModel",
    "RadioModel",
    "Scenario",
    "ScenarioError",
    "StepMetrics",
    "World",
    "add_scenario_arguments",
    "jain_index",
    "load_scenario",
    "parse_override",
    "positive_seconds",
    "scenario_from_args",
    "world_seed",
]
