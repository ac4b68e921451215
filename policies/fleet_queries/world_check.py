"""The world ``uav-fleet up`` flies (``--scenario FILE --set KEY=VALUE --setup NAME``), resolved and checked.

    python -m policies.fleet_queries.world_check --policy FILE [--setup authors] [--scenario FILE] [--set
    SECTION.KEY=VALUE ...]

Prints the scenario as JSON on stdout: the policy's stored scenario (over the defaults), then the set-up's
overlay, then the file, then each ``--set``; the world's own checks apply (a bad value is refused naming its key).
Refused too, with exit status 2 and one line on stderr, is a world the policy cannot fly: another ``uav.count`` than
its fleet, UAV bounds outside the ones it was trained in (:func:`policies.evaluation.judging.policy_spec`), or
another step
length, physics rate or start altitude than its own, which its agents keep whatever the world says.

The launcher (:mod:`uav_ctrl.fleet.option_checks`) runs this as a process: ``uav_ctrl`` does not import the world's code
(``sim_bridge.world``), and this is where the scenario's checks and the policy's bounds are defined once.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import yaml

from sim_bridge.world.scenario import (
    SETUPS,
    ScenarioError,
    _build,
    _merge,
    _nest,
    default_scenario_text,
    parse_override,
    setup_scenario_text,
)

from ..checkpoint import CheckpointError, load_policy
from ..evaluation.judging import policy_spec

__all__ = ["fleet_world", "main"]

# What each agent takes from its policy's stored scenario, whatever the world's: they must agree.
AGENT_KEYS = (("episode", "dt_s"), ("kinematics", "physics_rate_hz"), ("uav", "initial_altitude_m"))


def fleet_world(policy_path: Path, setup: str | None = None, scenario: Path | None = None,
                overrides: list[str] | None = None) -> dict[str, Any]:
    """The scenario of the run as a plain dict; raises :class:`ScenarioError` or :class:`CheckpointError`."""
    policy = load_policy(policy_path)
    stored = policy.metadata.get("scenario") or {}
    base = _merge(yaml.safe_load(default_scenario_text()), stored, "the policy's scenario")
    if setup is not None:
        overlay = setup_scenario_text(setup)
        if overlay is not None:
            base = _merge(base, yaml.safe_load(overlay), f"set-up {setup}")
    if scenario is not None:
        try:
            user = yaml.safe_load(scenario.read_text(encoding="utf-8")) or {}
        except OSError as exc:
            raise ScenarioError(f"--scenario {scenario}: {exc.strerror or exc}") from None
        except yaml.YAMLError as exc:
            raise ScenarioError(f"--scenario {scenario}: not valid YAML ({exc})") from None
        if not isinstance(user, dict):
            raise ScenarioError(f"--scenario {scenario}: a scenario must be a mapping of sections")
        base = _merge(base, user, f"--scenario {scenario}")
    if overrides:
        base = _merge(base, _nest(dict(parse_override(t) for t in overrides)), "--set")
    world = _build(base)
    n = policy.n_agents
    if world.uav.count != n:
        raise CheckpointError(f"the world has uav.count {world.uav.count} but the policy {policy_path} flies {n} "
                              f"UAVs; leave uav.count out or give --set uav.count={n} (or --uavs and a policy for "
                              f"{world.uav.count})")
    try:
        policy_spec(policy, world)
    except CheckpointError as exc:
        raise CheckpointError(f"{policy_path}: {str(exc).replace('Evaluate it', 'Fly it')}") from None
    for section, key in AGENT_KEYS:
        own = (stored.get(section) or {}).get(key)
        flown = getattr(getattr(world, section), key)
        if own is not None and float(own) != float(flown):
            raise CheckpointError(f"{section}.{key} {flown:g} differs from the policy's {float(own):g}, which its "
                                  f"agents keep: leave it out or give --set {section}.{key}={float(own):g}")
    return world.to_dict()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m policies.fleet_queries.world_check",
                                description=__doc__.splitlines()[0])
    p.add_argument("--policy", type=Path, required=True, metavar="FILE", help="the policy the fleet flies")
    p.add_argument("--setup", choices=list(SETUPS), help="set-up whose overlay applies [none: the policy's world]")
    p.add_argument("--scenario", type=Path, metavar="FILE", help="scenario YAML applied over it [none]")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="one scenario value (repeatable)")
    args = p.parse_args(argv)
    try:
        world = fleet_world(args.policy, args.setup, args.scenario, args.overrides)
    except (ScenarioError, CheckpointError, ValueError) as exc:
        print(str(exc), file=sys.stderr)
        return 2
    print(json.dumps(world))
    return 0


if __name__ == "__main__":
    sys.exit(main())
