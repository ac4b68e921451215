"""Copy a training run into ``policies/checkpoints/`` as a shipped policy, with its metrics and learning curve.

    python -m research.ship RUN_DIR NAME     # e.g. runs/recipe/difference_n6_s0 mad_ddqn_n6

Writes ``NAME.safetensors`` (+ ``.json``) from the run's ``policy.safetensors`` (the snapshot chosen on the
validation worlds), ``NAME_metrics.csv``, ``NAME_validation.csv`` and ``NAME_curve.svg``. It refuses a file whose
metadata names no recipe.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

from policies.checkpoint import load_policy
from policies.training.curves import learning_curve_svg

CHECKPOINTS = Path(__file__).resolve().parents[1] / "policies" / "checkpoints"  # the repository's, not an install


def ship(run: Path, name: str) -> Path:
    policy = load_policy(run / "policy.safetensors")
    recipe = policy.metadata.get("recipe")
    if recipe is None:
        raise ValueError(f"{run}/policy.safetensors names no recipe")
    target = CHECKPOINTS / f"{name}.safetensors"
    shutil.copyfile(run / "policy.safetensors", target)
    shutil.copyfile(run / "policy.json", target.with_suffix(".json"))
    shutil.copyfile(run / "metrics.csv", CHECKPOINTS / f"{name}_metrics.csv")
    if (run / "validation.csv").is_file():
        shutil.copyfile(run / "validation.csv", CHECKPOINTS / f"{name}_validation.csv")
    sel = policy.metadata.get("selection", {})
    title = (f"{name}: recipe {recipe}, {policy.n_agents} UAVs, seed {policy.metadata.get('seed')}, "
             f"snapshot of episode {sel.get('chosen_episode', 'last')}")
    (CHECKPOINTS / f"{name}_curve.svg").write_text(learning_curve_svg(run / "metrics.csv", title))
    return target


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m research.ship", description=__doc__.splitlines()[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("run", type=Path, metavar="RUN_DIR",
                   help="a uav-train --out folder (policy.safetensors, policy.json, metrics.csv)")
    p.add_argument("name", metavar="NAME", help="the shipped policy's file name, e.g. mad_ddqn_n6")
    args = p.parse_args(argv)
    missing = [f for f in ("policy.safetensors", "policy.json", "metrics.csv") if not (args.run / f).is_file()]
    if missing:
        print(f"ship: {args.run} is not a training run folder: no {', '.join(missing)}", file=sys.stderr)
        return 2
    try:
        print(ship(args.run, args.name))
    except (ValueError, OSError) as exc:
        print(f"ship: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
