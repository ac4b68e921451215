"""Monte-Carlo evaluation of a fleet policy through the batched environment, and the ``uav-eval`` command.

Every policy is run on the same seeded worlds, so policies can be compared episode for episode. Reported (means
over the episodes, with standard errors and the 95 % intervals of the mean, Student t, that it prints as +-):
episode energy efficiency (total bits / total joules, bit/J), the mean of per-step EE (eq. 6-7), outage, total
energy, Jain's fairness of the users' bits.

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

from mavlink_common.outputs import OutputError, check_output_file, check_output_folder
from mavlink_common.version import add_version_argument
from sim_bridge.world import (
    Scenario,
    ScenarioError,
    add_scenario_arguments,
    scenario_from_args,
)

from ..baselines import BASELINES
from ..checkpoint import CheckpointError
from ..mdp import AgentSpec
from ..progress import StepProgress
from ..seeding import derive_seed
from .engine import run_episodes
from .judging import policy_spec, t975
from .registry import GRID_ALTITUDE_M, SHIPPED_RECIPES, Unavailable, load_policy_file, make_policy, policy_path

__all__ = ["evaluate", "main"]

log = logging.getLogger(__name__)

def evaluate(
    policy: Any,
    scenario: Scenario,
    episodes: int = 100,
    steps: int | None = None,
    seed: int = 0,
    advance: Callable[[int], None] | None = None,
    threads: int = 1,
) -> dict[str, Any]:
    """Run ``episodes`` independent episodes (one batched world each) of ``steps`` steps under ``policy``;
    ``advance(k)`` is told every ``k`` world steps done (a progress bar).

    The worlds come from the world stream of ``seed``; a policy with a ``spec`` (a checkpoint) sees and moves
    through it (:func:`policy_spec`), others through the scenario's.
    """
    steps = scenario.episode.max_steps if steps is None else steps
    ep = run_episodes(policy, scenario, episodes, steps, derive_seed(seed, "world"), advance=advance, threads=threads)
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
        result[f"{key}_ci95"] = t975(episodes - 1) * result[f"{key}_sem"]  # half-width of the 95 % interval
    result["per_episode_ee_bpj"] = ep.ee_bpj.tolist()
    return result


def _spec_differences(own: AgentSpec, scenario_spec: AgentSpec) -> list[str]:
    # The observation's layout (version, neighbour slots) is the policy's own, not a property of the world.
    return [f"{name} {getattr(own, name):g} (scenario: {getattr(scenario_spec, name):g})"
            for name in own.to_dict()
            if name not in ("version", "neighbour_slots") and getattr(own, name) != getattr(scenario_spec, name)]


GRID_EPILOG = """\
grid mode (a Monte-Carlo grid of policies x fleet sizes, policies.evaluation.grid):
  uav-eval grid [OPTIONS]          the grid's own options: uav-eval grid --help
  uav-eval --policy A,B --uavs 2,4 ...   a comma in --policy or --uavs, --quick or --batch, or a policy that reads
                                   the world (kmeans, maddpg) runs the grid too
  Its table's +- is the same 95 % interval of the mean; uav-eval grid --out DIR writes DIR/cells/,
  DIR/results.csv and DIR/results.json.
"""


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="uav-eval",
        description="Evaluate a fleet policy over Monte-Carlo episodes and print its energy efficiency with the\n"
                    "95 % interval of the mean (+-).",
        epilog=GRID_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_version_argument(p)
    add_scenario_arguments(p)
    p.add_argument("--policy", default="random", choices=sorted(BASELINES) + list(SHIPPED_RECIPES),
                   help="a baseline, or mad-ddqn (the shipped policy of the project's recipe for the fleet size) or "
                        "mad-ddqn-letter (the letter's recipe); see --checkpoint [random]")
    p.add_argument("--grid-altitude", type=float, default=GRID_ALTITUDE_M, metavar="M",
                   help="altitude of the grid baseline's cells, m [%(default)g]")
    p.add_argument("--checkpoint", type=Path, metavar="FILE",
                   help="a policy file from uav-train (implies --policy mad-ddqn)")
    p.add_argument("--episodes", type=int, default=16, metavar="N", help="Monte-Carlo episodes, stepped together [16]")
    p.add_argument("--steps", type=int, metavar="N", help="steps per episode [the scenario's episode.max_steps]")
    p.add_argument("--seed", type=int, default=0, metavar="S",
                   help="seed of the worlds and (an independent stream of it) of a random baseline [0]")
    p.add_argument("--out", type=Path, metavar="DIR", help="folder for the result: DIR/result.json [none]")
    p.add_argument("--json", type=Path, metavar="FILE", help="also write the result as JSON to this file [none]")
    p.add_argument("--threads", type=int, default=1, metavar="N",
                   help="threads the episodes' worlds step on (the same numbers on any count) [1]")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (on stderr)")
    return p


def _scenario_from_args(args: argparse.Namespace) -> Scenario:
    return scenario_from_args(args)


def _policy_from_args(args: argparse.Namespace, scenario: Scenario) -> Any:
    n = scenario.uav.count
    if args.checkpoint is not None:
        path, policy = args.checkpoint, load_policy_file(args.checkpoint, n)
    else:
        path = policy_path(args.policy, n, args.setup)
        try:
            policy = make_policy(args.policy, n, scenario, derive_seed(args.seed, "baseline"), args.grid_altitude,
                                 args.setup)
        except Unavailable as exc:
            raise CheckpointError(str(exc)) from None
    if path is None:  # a baseline
        return policy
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
    if argv[:1] == ["grid"] or _wants_grid(argv):  # the Monte-Carlo grid of policies.evaluation.grid
        from .grid import main as sweep_main

        if argv[:1] == ["grid"]:
            return sweep_main(argv[1:], prog="uav-eval grid")
        return sweep_main((["--episodes", "16"] if "--episodes" not in argv else []) + argv, prog="uav-eval")
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    args = _parser().parse_args(argv)
    if args.episodes < 1 or (args.steps is not None and args.steps < 1):
        print("uav-eval: --episodes and --steps must be at least 1", file=sys.stderr)
        return 2
    if args.seed < 0:
        print(f"uav-eval: --seed must be a non-negative integer, got {args.seed}", file=sys.stderr)
        return 2
    if args.threads < 1:
        print(f"uav-eval: --threads must be at least 1, got {args.threads}", file=sys.stderr)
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
    try:  # now, not after the episodes
        if args.out is not None:
            check_output_file(check_output_folder(args.out, "--out") / "result.json", "--out")
        if args.json is not None:
            check_output_file(args.json, "--json")
    except OutputError as exc:
        print(f"uav-eval: {exc}", file=sys.stderr)
        return 2
    started = time.perf_counter()
    steps = scenario.episode.max_steps if args.steps is None else args.steps
    with StepProgress(args.episodes * steps, "eval", enabled=not args.no_progress) as bar:
        result = evaluate(policy, scenario, episodes=args.episodes, steps=steps, seed=args.seed, advance=bar.advance,
                          threads=args.threads)
    result["policy"] = str(args.checkpoint) if args.checkpoint else args.policy
    result["setup"] = args.setup
    result["wall_s"] = round(time.perf_counter() - started, 3)
    print(_format(result))
    text = json.dumps(result, indent=2) + "\n"
    if args.out is not None:
        (args.out / "result.json").write_text(text)
        print(f"wrote {args.out / 'result.json'}")
    if args.json is not None:
        args.json.write_text(text)
    return 0


def _wants_grid(argv: list[str]) -> bool:
    """A comma in --policy or --uavs, --quick or --batch (the grid's own), kmeans, maddpg or a maddpg checkpoint:
    policies.evaluation.grid's job. (An --out alone is the single policy's result folder.)"""
    values = {}
    for i, arg in enumerate(argv):
        name, eq, value = arg.partition("=")
        if name in ("--policy", "--uavs", "--checkpoint", "--quick", "--batch"):
            values[name] = value if eq else (argv[i + 1] if i + 1 < len(argv) else "")
    if {"--quick", "--batch"} & set(values) or "," in values.get("--policy", "") + values.get("--uavs", ""):
        return True
    if values.get("--policy") in ("kmeans", "maddpg"):
        return True
    checkpoint = values.get("--checkpoint")
    if checkpoint and Path(checkpoint).is_file():
        from ..maddpg.policy import KIND, policy_kind

        try:
            return policy_kind(checkpoint) == KIND
        except CheckpointError:
            return False
    return False


def _format(r: Mapping[str, Any]) -> str:
    return (
        f"policy {r['policy']}: {r['uavs']} UAVs, {r['episodes']} episodes x {r['steps']} steps "
        f"(seed {r['seed']}, {r['wall_s']} s)\n"
        f"  energy efficiency   {r['ee_bpj'] / 1e6:10.3f} Mbit/J +- {r['ee_bpj_ci95'] / 1e6:.3f}\n"
        f"  mean per-step EE    {r['mean_step_ee_bpj'] / 1e6:10.3f} Mbit/J +- {r['mean_step_ee_bpj_ci95'] / 1e6:.3f}\n"
        f"  outage              {100 * r['outage']:10.2f} %      +- {100 * r['outage_ci95']:.2f}\n"
        f"  energy per episode  {r['energy_j'] / 1e3:10.1f} kJ     +- {r['energy_j_ci95'] / 1e3:.1f}\n"
        f"  Jain fairness       {r['jain']:10.3f}        +- {r['jain_ci95']:.3f}\n"
        f"  (+-: 95 % interval of the mean over the episodes, Student t; the same as uav-eval grid's table)"
    )


if __name__ == "__main__":
    sys.exit(main())
