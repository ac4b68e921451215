"""The scenario options every command shares (``uav-sim``, ``uav-train``, ``uav-eval``, the sweep): one definition.

    add_scenario_arguments(parser)          # --setup NAME, --scenario FILE, --set SECTION.KEY=VALUE, --uavs N
    scenario = scenario_from_args(args)     # the defaults, the set-up, then the file, then --set, then --uavs

``extra`` overrides (``{"episode.max_steps": 500}``) come last: the shortcuts a command offers for common keys.
Bad values raise :class:`~sim_bridge.world.scenario.ScenarioError` naming the key and what is allowed.

:func:`world_seed` and :func:`positive_seconds` are the argparse types of the world's ``--seed`` and a run's
``--duration`` in the commands that host the world (``uav-sim``, ``uav-payload``).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from .scenario import SETUPS, Scenario, ScenarioError, load_scenario, parse_override

__all__ = ["add_scenario_arguments", "positive_seconds", "scenario_from_args", "world_seed"]


def add_scenario_arguments(parser: argparse.ArgumentParser, uavs_help: str = "fleet size") -> None:
    parser.add_argument("--setup", default="letter", choices=list(SETUPS),
                        help="set-up (docs/model.md): letter (users and starts drawn anew each episode, mobile users) "
                             "[default] or authors (the authors' code: one fixed map of static users, fixed starts, "
                             "tie worth 0, the 3 nearest UAVs as neighbourhood; sim_bridge/scenarios/authors.yaml)")
    parser.add_argument("--scenario", type=Path, metavar="FILE",
                        help="scenario YAML [the defaults: sim_bridge/scenarios/default.yaml]")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help="override one scenario value, e.g. --set radio.tx_power_dbm=23 (repeatable)")
    parser.add_argument("--uavs", type=int, metavar="N",
                        help=f"{uavs_help} (same as --set uav.count=N) [the scenario's uav.count]")


def scenario_from_args(args: argparse.Namespace, extra: Mapping[str, Any] | None = None) -> Scenario:
    overrides: dict[str, Any] = dict(parse_override(text) for text in args.overrides)
    if args.uavs is not None:
        if args.uavs < 1:
            raise ScenarioError(f"--uavs must be at least 1, got {args.uavs}")
        overrides["uav.count"] = args.uavs
    overrides.update({k: v for k, v in (extra or {}).items() if v is not None})
    return load_scenario(args.scenario, overrides, setup=getattr(args, "setup", "letter"))


def world_seed(text: str) -> int:
    """A seed the world takes: numpy's SeedSequence takes any non-negative integer, and nothing else."""
    if not text.isdigit():
        raise argparse.ArgumentTypeError(f"{text!r}: allowed a non-negative integer (the world's seed)")
    return int(text)


def positive_seconds(text: str) -> float:
    """A finite number of seconds above 0."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{text!r}: allowed a finite number of seconds above 0")
    return value
