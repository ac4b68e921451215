"""Monte-Carlo evaluation of a fleet policy through the batched environment, and the ``uav-eval`` command.

Every policy is run on the same seeded worlds, so policies can be compared episode for episode. Reported (means
over the episodes, with standard errors): episode energy efficiency (total bits / total joules, bit/J), the mean
of per-step EE (eq. 6-7), outage, total energy, Jain's fairness of the users' bits.

The worlds and a baseline's own draws come from independent streams of the one ``--seed``
(:mod:`policies.seeding`): seeded with the same integer, the random baseline would replay the world's draws.
A checkpoint observes and moves through the agent spec it was trained with (its normalisation, its step lengths),
as the flying agent does, whatever the scenario's; it is refused when the scenario lets UAVs reach positions
outside the bounds it was trained in, which its observation cannot represent.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from mavlink_common.outputs import OutputError, check_output_file
from mavlink_common.version import add_version_argument
from sim_bridge.world import (
    Scenario,
    ScenarioError,
    add_scenario_arguments,
    scenario_from_args,
)

from .baselines import BASELINES, make_baseline
from .checkpoint import CheckpointError, load_policy, shipped_policy_path
from .env import BatchedFleetEnv
from .mdp import AgentSpec
from .progress import StepProgress
from .seeding import derive_seed

__all__ = ["SHIPPED_RECIPES", "evaluate", "main", "policy_spec", "shipped_prefix"]

# --policy names of the shipped checkpoints and their file prefix in policies/checkpoints/.
SHIPPED_RECIPES = {"mad-ddqn": "mad_ddqn", "mad-ddqn-letter": "mad_ddqn_letter"}


def shipped_prefix(name: str, setup: str = "letter") -> str:
    """File prefix of shipped policy ``name`` in set-up ``setup``: the letter's recipe was trained in both set-ups
    (``mad_ddqn_letter_authors_nN`` in the authors'); the project's recipe in the letter's only."""
    prefix = SHIPPED_RECIPES[name]
    return f"{prefix}_authors" if setup == "authors" and name == "mad-ddqn-letter" else prefix

log = logging.getLogger(__name__)


def evaluate(
    policy: Any,
    scenario: Scenario,
    episodes: int = 100,
    steps: int | None = None,
    seed: int = 0,
    advance: Callable[[int], None] | None = None,
) -> dict[str, Any]:
    """Run ``episodes`` independent episodes (one batched world each) of ``steps`` steps under ``policy``;
    ``advance(k)`` is told every ``k`` world steps done (a progress bar).

    The worlds come from the world stream of ``seed``; a policy with a ``spec`` (a checkpoint) sees and moves
    through it (:func:`policy_spec`), others through the scenario's.
    """
    steps = scenario.episode.max_steps if steps is None else steps
    world_seed = derive_seed(seed, "world")
    env = BatchedFleetEnv(scenario, n_worlds=episodes, seed=world_seed)
    env.spec = policy_spec(policy, scenario)  # the environment encodes and moves with .spec at every reset and step
    obs = env.reset(world_seed)
    for _ in range(steps):
        obs, *_ = env.step(policy.act(obs))
        if advance is not None:
            advance(episodes)  # world steps
    ep = env.episode
    per_episode = {
        "ee_bpj": ep.ee_bpj,
        "mean_step_ee_bpj": ep.mean_step_ee_bpj,
        "outage": ep.outage,
        "energy_j": ep.energy_j,
        "jain": ep.jain,
    }
    result: dict[str, Any] = {"episodes": episodes, "steps": steps, "seed": seed, "uavs": scenario.uav.count}
    for key, values in per_episode.items():
        result[key] = float(values.mean())
        result[f"{key}_sem"] = float(values.std(ddof=1) / np.sqrt(episodes)) if episodes > 1 else 0.0
    result["per_episode_ee_bpj"] = ep.ee_bpj.tolist()
    return result


def policy_spec(policy: Any, scenario: Scenario) -> AgentSpec:
    """The spec ``policy`` observes and acts through in ``scenario``: its own if it has one, else the scenario's.

    Raises :class:`CheckpointError` when the scenario's UAV bounds reach outside the policy's, naming each side and
    the ``--set`` that would fit it.
    """
    spec = getattr(policy, "spec", None)
    if spec is None:
        return AgentSpec.from_scenario(scenario)
    u, outside, fixes = scenario.uav, [], []
    for axis in ("x", "y", "h"):
        lo, hi = getattr(u, f"{axis}_min_m"), getattr(u, f"{axis}_max_m")
        own_lo, own_hi = getattr(spec, f"{axis}_min_m"), getattr(spec, f"{axis}_max_m")
        if lo < own_lo:
            fixes.append(f"--set uav.{axis}_min_m={own_lo:g}")
        if hi > own_hi:
            fixes.append(f"--set uav.{axis}_max_m={own_hi:g}")
        if lo < own_lo or hi > own_hi:
            outside.append(f"{axis} {lo:g}..{hi:g} m (policy: {own_lo:g}..{own_hi:g} m)")
    if outside:
        raise CheckpointError(
            f"the scenario lets UAVs reach positions outside the bounds the policy was trained in: "
            f"{'; '.join(outside)}; its observations cannot represent them. Evaluate it in bounds within its own, "
            f"e.g. {' '.join(fixes)}")
    return spec


def _spec_differences(own: AgentSpec, scenario_spec: AgentSpec) -> list[str]:
    # The observation's layout (version, neighbour slots) is the policy's own, not a property of the world.
    return [f"{name} {getattr(own, name):g} (scenario: {getattr(scenario_spec, name):g})"
            for name in own.to_dict()
            if name not in ("version", "neighbour_slots") and getattr(own, name) != getattr(scenario_spec, name)]


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="uav-eval",
        description="Evaluate a fleet policy over Monte-Carlo episodes and print its energy efficiency.",
    )
    add_version_argument(p)
    add_scenario_arguments(p)
    p.add_argument("--policy", default="random", choices=sorted(BASELINES) + list(SHIPPED_RECIPES),
                   help="a baseline, or mad-ddqn (the shipped policy of the project's recipe for the fleet size) or "
                        "mad-ddqn-letter (the letter's recipe); see --checkpoint")
    p.add_argument("--grid-altitude", type=float, default=350.0, help="altitude of the grid baseline's cells, m")
    p.add_argument("--checkpoint", type=Path, help="a policy file from uav-train (implies --policy mad-ddqn)")
    p.add_argument("--episodes", type=int, default=16, help="Monte-Carlo episodes, stepped together")
    p.add_argument("--steps", type=int, help="steps per episode (default: the scenario's episode.max_steps)")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the worlds and (an independent stream of it) of a random baseline")
    p.add_argument("--json", type=Path, help="also write the result as JSON to this file")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (on stderr)")
    return p


def _scenario_from_args(args: argparse.Namespace) -> Scenario:
    return scenario_from_args(args)


def _policy_from_args(args: argparse.Namespace, scenario: Scenario) -> Any:
    if args.checkpoint is None and args.policy not in SHIPPED_RECIPES:
        options = {"altitude_m": args.grid_altitude} if args.policy == "grid" else {}
        return make_baseline(args.policy, seed=derive_seed(args.seed, "baseline"),
                             spec=AgentSpec.from_scenario(scenario), **options)
    path = args.checkpoint or shipped_policy_path(
        scenario.uav.count, shipped_prefix(args.policy, args.setup) if args.policy in SHIPPED_RECIPES else "mad_ddqn")
    policy = load_policy(path, n_agents=scenario.uav.count)
    try:
        policy_spec(policy, scenario)
    except CheckpointError as exc:
        raise CheckpointError(f"{path}: {exc}") from None
    differences = _spec_differences(policy.spec, AgentSpec.from_scenario(scenario))
    if differences:
        log.info("note: %s observes and moves with the spec it was trained with: %s", path, ", ".join(differences))
    return policy


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if _wants_grid(argv):  # lists, --out, or a policy that reads the world: the Monte-Carlo grid of policies.sweep
        from .sweep import main as sweep_main

        return sweep_main((["--episodes", "16"] if "--episodes" not in argv else []) + argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    args = _parser().parse_args(argv)
    if args.episodes < 1 or (args.steps is not None and args.steps < 1):
        print("uav-eval: --episodes and --steps must be at least 1", file=sys.stderr)
        return 2
    if args.seed < 0:
        print(f"uav-eval: --seed must be a non-negative integer, got {args.seed}", file=sys.stderr)
        return 2
    try:
        scenario = _scenario_from_args(args)
    except ScenarioError as exc:
        print(f"uav-eval: {exc}", file=sys.stderr)
        return 2
    try:
        policy = _policy_from_args(args, scenario)
    except (CheckpointError, ValueError) as exc:
        print(f"uav-eval: {exc}", file=sys.stderr)
        return 2
    if args.json is not None:
        try:
            check_output_file(args.json, "--json")  # now, not after the episodes
        except OutputError as exc:
            print(f"uav-eval: {exc}", file=sys.stderr)
            return 2
    started = time.perf_counter()
    steps = scenario.episode.max_steps if args.steps is None else args.steps
    with StepProgress(args.episodes * steps, "eval", enabled=not args.no_progress) as bar:
        result = evaluate(policy, scenario, episodes=args.episodes, steps=steps, seed=args.seed, advance=bar.advance)
    result["policy"] = str(args.checkpoint) if args.checkpoint else args.policy
    result["setup"] = args.setup
    result["wall_s"] = round(time.perf_counter() - started, 3)
    print(_format(result))
    if args.json:
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    return 0


def _wants_grid(argv: list[str]) -> bool:
    """A comma in --policy or --uavs, an --out, kmeans, maddpg or a maddpg checkpoint: policies.sweep's job."""
    values = {}
    for i, arg in enumerate(argv):
        name, eq, value = arg.partition("=")
        if name in ("--policy", "--uavs", "--checkpoint", "--out"):
            values[name] = value if eq else (argv[i + 1] if i + 1 < len(argv) else "")
    if "--out" in values or "," in values.get("--policy", "") + values.get("--uavs", ""):
        return True
    if values.get("--policy") in ("kmeans", "maddpg"):
        return True
    checkpoint = values.get("--checkpoint")
    if checkpoint and Path(checkpoint).is_file():
        from .maddpg.policy import KIND, policy_kind

        try:
            return policy_kind(checkpoint) == KIND
        except CheckpointError:
            return False
    return False


def _format(r: Mapping[str, Any]) -> str:
    return (
        f"policy {r['policy']}: {r['uavs']} UAVs, {r['episodes']} episodes x {r['steps']} steps "
        f"(seed {r['seed']}, {r['wall_s']} s)\n"
        f"  energy efficiency   {r['ee_bpj'] / 1e6:10.3f} Mbit/J  (+- {r['ee_bpj_sem'] / 1e6:.3f}, standard error)\n"
        f"  mean per-step EE    {r['mean_step_ee_bpj'] / 1e6:10.3f} Mbit/J\n"
        f"  outage              {100 * r['outage']:10.2f} %\n"
        f"  energy per episode  {r['energy_j'] / 1e3:10.1f} kJ\n"
        f"  Jain fairness       {r['jain']:10.3f}"
    )


if __name__ == "__main__":
    sys.exit(main())
