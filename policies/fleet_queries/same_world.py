"""Baselines in the very world a fleet flew: ``python -m policies.fleet_queries.same_world --scenario FILE --seed S
--steps N``.

``uav-sim --seed S`` builds its world as ``BatchedFleetEnv(scenario, 1, seed=S)`` does: the same users, the same
start positions, the same walks (the users' moves draw from the world's generator whatever the UAVs do). So the
random and grid baselines run here, step for step, on what the fleet's agents flew in, and ``uav-fleet up`` draws
their EE beside the fleet's (``plots/ee_outage.png``, ``summary.json``'s ``fleet.baselines``).

Output (``--json``): per baseline, one row per step 1 .. N with ``bits``, ``energy_j`` and ``outage``, and the
episode's ``ee_bpj`` (total bits over total joules, as the fleet's).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from sim_bridge.world import Scenario, ScenarioError, load_scenario

from ..evaluation.engine import run_episodes
from ..evaluation.registry import make_policy
from ..seeding import derive_seed

__all__ = ["SAME_WORLD_BASELINES", "baseline_rows", "main"]

SAME_WORLD_BASELINES = ("random", "grid")


def baseline_rows(name: str, scenario: Scenario, seed: int, steps: int) -> list[dict[str, Any]]:
    """Steps 1 .. ``steps`` of baseline ``name`` in the world of ``seed``: ``step``, ``bits``, ``energy_j``,
    ``outage``."""
    policy = make_policy(name, scenario.uav.count, scenario, derive_seed(seed, "baseline"))
    rows: list[dict[str, Any]] = []

    def record(k: int, info: dict[str, Any]) -> None:
        m = info["metrics"]
        rows.append({"step": k, "bits": float(m.bits[0]), "energy_j": float(m.energy_j[0]),
                     "outage": float(m.outage[0])})

    run_episodes(policy, scenario, 1, steps, seed, on_step=record)
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m policies.fleet_queries.same_world",
                                description="The random and grid baselines in the world of a fleet run.")
    p.add_argument("--scenario", type=Path, help="the run's scenario file (scenario.yaml) [the defaults]")
    p.add_argument("--seed", type=int, default=0, help="the run's world seed (uav-sim --seed) [0]")
    p.add_argument("--steps", type=int, required=True, help="world steps of the episode")
    p.add_argument("--json", type=Path, required=True, help="where the rows go")
    args = p.parse_args(argv)
    if args.steps < 1 or args.seed < 0:
        print("same_world: --steps must be at least 1 and --seed a non-negative integer", file=sys.stderr)
        return 2
    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as exc:
        print(f"same_world: --scenario {args.scenario}: {exc}", file=sys.stderr)
        return 2
    out = {}
    for name in SAME_WORLD_BASELINES:
        rows = baseline_rows(name, scenario, args.seed, args.steps)
        bits, energy_j = sum(r["bits"] for r in rows), sum(r["energy_j"] for r in rows)
        out[name] = {"ee_bpj": bits / energy_j if energy_j > 0 else None, "steps": rows}
    args.json.write_text(json.dumps(out) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
