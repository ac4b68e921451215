"""The Monte-Carlo grid of the letter's Fig. 3: policies x fleet sizes on the same seeded worlds.

    python -m policies.evaluation.grid --policy mad-ddqn,random,hover,grid,kmeans,maddpg --uavs 2,4,6 \\
        --episodes 200 --steps 1500 --seed 0 --out runs/grid        # uav-eval --policy a,b ... --out DIR too

Every (policy, size) cell runs ``--episodes`` episodes, stepped in batches of ``--batch`` worlds; batch c's worlds
come from stream ``world`` index c of ``--seed`` (:mod:`policies.seeding`), so every policy meets the same worlds,
episode for episode, and a baseline's own draws (``baseline`` index c) are independent of them. A fleet size's
cells run together (:func:`run_cells`): its policies step the same worlds at once and the ground users move once for
all of them, with the numbers of each cell run alone. Each finished cell is written to
``--out/cells/<policy>_n<N>.json`` (per-episode EE, outage, energy); a rerun skips cells already there with the
same episodes, steps, seed, batch and scenario, so a stopped grid resumes by cell (by the sizes it finished). A
policy that does not exist for a size (no shipped checkpoint) is skipped with a note.

From the cells: per policy and size the mean and the 95 % interval of the mean (Student t) of episode EE (total
bits / total joules), outage and total energy, and the ratio of each mean to MAD-DDQN's with a paired 95 % interval
(delta method on the same worlds: ``se(R) = sd(x - R m) / (sqrt(E) mean(m))``), in ``results.csv`` and
``results.json`` (with the git commit, package versions and seeds).

Policies: the baselines (``random``, ``hover``, ``climb``, ``grid``, ``kmeans``), ``mad-ddqn`` and
``mad-ddqn-letter`` (shipped checkpoints), ``maddpg`` (``policies/checkpoints/maddpg_nN.safetensors``), or a path
to a policy file of either kind.
"""

from __future__ import annotations

import argparse
import csv
import ctypes
import json
import logging
import math
import platform
import subprocess
import sys
import time
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from mavlink_common.outputs import check_output_file, check_output_folder
from mavlink_common.version import add_version_argument
from sim_bridge.world import Scenario, ScenarioError, load_scenario, parse_override
from sim_bridge.world.scenario import SETUPS

from ..checkpoint import CheckpointError
from ..progress import StepProgress
from ..seeding import derive_seed
from .engine import run_episodes_together
from .judging import t975
from .registry import GRID_ALTITUDE_M, Unavailable, make_policy, policy_names, policy_source

__all__ = ["METRICS", "limit_blas_threads", "main", "run_cell", "run_cells", "summarise"]

log = logging.getLogger(__name__)

METRICS = ("ee_bpj", "outage", "energy_j", "mean_step_ee_bpj")
REFERENCE = "mad-ddqn"
QUICK = {"episodes": 16, "steps": 200}


def run_cell(name: str, scenario: Scenario, episodes: int, steps: int, seed: int, batch: int,
             grid_altitude_m: float = GRID_ALTITUDE_M, progress: Any = None, setup: str = "letter") -> dict[str, Any]:
    """Per-episode metrics of policy ``name`` on the grid's worlds (see the module docstring)."""
    return run_cells([name], scenario, episodes, steps, seed, batch, grid_altitude_m, progress, setup)[0]


def run_cells(names: list[str], scenario: Scenario, episodes: int, steps: int, seed: int, batch: int,
              grid_altitude_m: float = GRID_ALTITUDE_M, progress: Any = None,
              setup: str = "letter") -> list[dict[str, Any]]:
    """:func:`run_cell` of several policies of one fleet size at once, batch by batch on the same worlds, whose
    users move once for all of them (:func:`policies.evaluation.engine.run_episodes_together`): the same numbers
    as one cell at a time. A cell's ``wall_s`` is the time its policy spent deciding and stepping."""
    n = scenario.uav.count
    scenario = scenario.with_overrides({"episode.max_steps": steps})
    per_episode: list[dict[str, list[float]]] = [{m: [] for m in METRICS} for _ in names]
    wall_s = [0.0] * len(names)
    for c, lo in enumerate(range(0, episodes, batch)):
        size = min(batch, episodes - lo)
        policies = [make_policy(name, n, scenario, derive_seed(seed, "baseline", c), grid_altitude_m, setup)
                    for name in names]
        episodes_c, seconds = run_episodes_together(policies, scenario, size, steps, derive_seed(seed, "world", c),
                                                    advance=progress)
        for i, episode in enumerate(episodes_c):
            wall_s[i] += seconds[i]
            for m in METRICS:
                per_episode[i][m].extend(np.asarray(getattr(episode, m), dtype=float).tolist())
    return [{"policy": name, "uavs": n, "episodes": episodes, "steps": steps, "seed": seed, "batch": batch,
             "source": policy_source(name, n, setup), "wall_s": round(wall_s[i], 2), "per_episode": per_episode[i]}
            for i, name in enumerate(names)]


def _interval(x: np.ndarray) -> float:
    return float(t975(len(x) - 1) * x.std(ddof=1) / math.sqrt(len(x))) if len(x) > 1 else 0.0


def summarise(cells: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per cell: means, 95 % intervals, and paired ratios to MAD-DDQN's cell of the same size."""
    reference = {c["uavs"]: c for c in cells if c["policy"] == REFERENCE}
    rows = []
    for cell in cells:
        row: dict[str, Any] = {k: cell[k] for k in ("policy", "uavs", "episodes", "steps", "seed")}
        ref = reference.get(cell["uavs"])
        for m in METRICS:
            x = np.asarray(cell["per_episode"][m])
            row[f"{m}_mean"], row[f"{m}_ci95"] = float(x.mean()), _interval(x)
            row[f"{m}_ratio"] = row[f"{m}_ratio_ci95"] = None
            if ref is not None and len(ref["per_episode"][m]) == len(x):
                y = np.asarray(ref["per_episode"][m])
                if y.mean() != 0:
                    ratio = float(x.mean() / y.mean())
                    row[f"{m}_ratio"], row[f"{m}_ratio_ci95"] = ratio, _interval(x - ratio * y) / abs(y.mean())
        rows.append(row)
    return rows


def limit_blas_threads(n: int = 1) -> bool:
    """Cap the OpenBLAS threads numpy loaded (the stacked networks' small matmuls): on a shared 2-core machine its
    spinning threads made MAD-DDQN's evaluation 5x slower (benchmarks/bench_sweep.py). True if a library took it."""
    try:
        maps = Path("/proc/self/maps").read_text().splitlines()
    except OSError:
        return False
    paths = sorted({line.split()[-1] for line in maps if "openblas" in line.lower() and line.split()[-1][0] == "/"})
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for symbol in ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads",
                       "openblas_set_num_threads64_", "openblas_set_num_threads"):
            if hasattr(lib, symbol):
                getattr(lib, symbol)(ctypes.c_int(n))
                return True
    return False


def _git_commit() -> dict[str, Any]:
    root = Path(__file__).resolve().parent.parent
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, timeout=10)
        return {"commit": commit.stdout.strip() or None, "dirty": bool(dirty.stdout.strip())}
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}


def _versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for package in ("mad-ddqn-fleet", "numpy", "safetensors", "pettingzoo", "torch", "scipy"):
        try:
            out[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            out[package] = "absent"
    return out


def _parser(prog: str = "python -m policies.evaluation.grid") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog, description="The Monte-Carlo grid of Fig. 3: policies x fleet sizes on "
                                "the same seeded worlds; +- is the 95 % interval of the mean (Student t).")
    add_version_argument(p)
    p.add_argument("--policy", metavar="NAME,...",
                   help="comma-separated policies: baselines, mad-ddqn, mad-ddqn-letter, maddpg, or files "
                        "[mad-ddqn,random,hover,grid,kmeans,maddpg, or only --checkpoint's]")
    p.add_argument("--checkpoint", type=Path, metavar="FILE", help="a policy file, added to --policy (as uav-eval's "
                   "option)")
    p.add_argument("--uavs", metavar="N,...", help="comma-separated fleet sizes [the scenario's uav.count]")
    p.add_argument("--episodes", type=int, metavar="N", help="Monte-Carlo episodes per cell [200; --quick 16]")
    p.add_argument("--steps", type=int, metavar="N", help="steps per episode [the scenario's; --quick 200]")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="seed of the worlds and the baselines [0]")
    p.add_argument("--batch", type=int, default=500, metavar="N", help="worlds stepped together [500]")
    p.add_argument("--out", type=Path, metavar="DIR",
                   help="folder of cells/, results.csv and results.json [none: print only]")
    p.add_argument("--quick", action="store_true", help=f"a small grid: {QUICK['episodes']} episodes of "
                                                        f"{QUICK['steps']} steps unless given")
    p.add_argument("--setup", default="letter", choices=list(SETUPS),
                   help="set-up (docs/model.md): letter [default] or authors (their fixed map, static users, fixed "
                        "starts; mad-ddqn-letter is then the letter recipe trained in that set-up)")
    p.add_argument("--scenario", type=Path, metavar="FILE",
                   help="scenario YAML [sim_bridge/scenarios/default.yaml]")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override one scenario value, e.g. --set radio.tx_power_dbm=23 (repeatable)")
    p.add_argument("--grid-altitude", type=float, default=GRID_ALTITUDE_M, metavar="M",
                   help="altitude of the grid baseline's cells, m [%(default)g]")
    p.add_argument("--json", type=Path, metavar="FILE", help="also write results.json to this file")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (on stderr)")
    return p


def _int_list(text: str, option: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ValueError(f"{option} takes comma-separated integers, got {text!r}") from None
    if not values or min(values) < 1:
        raise ValueError(f"{option} takes fleet sizes of at least 1, got {text!r}")
    return values


def _cell_path(out: Path, name: str, n: int) -> Path:
    safe = Path(name).stem if ("/" in name or name.endswith(".safetensors")) else name
    return out / "cells" / f"{safe}_n{n}.json"


@dataclass
class GridRequest:
    """What a grid command line asks for, checked: the policies, fleet sizes, episodes and steps of every cell, the
    base scenario, and the key a finished cell must carry to be reused."""

    policies: list[str]
    sizes: list[int]
    episodes: int
    steps: int
    base: Scenario
    key: dict[str, Any]


def _request(args: argparse.Namespace) -> GridRequest:
    """The checked request of ``args``; raises ValueError or ScenarioError naming the option."""
    default = "" if args.checkpoint else "mad-ddqn,random,hover,grid,kmeans,maddpg"
    policies = [p.strip() for p in (args.policy or default).split(",") if p.strip()]
    if args.checkpoint:
        policies.append(str(args.checkpoint))
    episodes = args.episodes if args.episodes is not None else (QUICK["episodes"] if args.quick else 200)
    if episodes < 1 or args.batch < 1 or (args.steps is not None and args.steps < 1) or args.seed < 0:
        raise ValueError("--episodes, --steps and --batch must be at least 1 and --seed non-negative")
    overrides: dict[str, Any] = dict(parse_override(t) for t in args.overrides)
    base = load_scenario(args.scenario, overrides, setup=args.setup)
    sizes = _int_list(args.uavs, "--uavs") if args.uavs else [base.uav.count]
    steps = args.steps or (QUICK["steps"] if args.quick else base.episode.max_steps)
    for name in policies:  # an unknown name is refused before anything runs
        if name not in policy_names() and not Path(name).exists():
            make_policy(name, sizes[0], base, 0, setup=args.setup)
    if args.out is not None:  # the outputs last, before the first cell: a grid runs for hours
        check_output_folder(args.out, "--out")
    if args.json is not None:
        check_output_file(args.json, "--json")
    key = {"episodes": episodes, "steps": steps, "seed": args.seed, "batch": args.batch, "setup": args.setup,
           "scenario": str(args.scenario) if args.scenario else None, "overrides": args.overrides}
    return GridRequest(policies, sizes, episodes, steps, base, key)


def _finished_cell(path: Path | None, name: str, n: int, req: GridRequest) -> dict[str, Any] | None:
    """The cell already in ``path`` if it was made with the same key and the same policy file, else None."""
    if path is None or not path.is_file():
        return None
    cell = json.loads(path.read_text())
    made = {"setup": "letter", **cell.get("key", {})}  # cells from before --setup ran the letter's
    same_key = all(made.get(k) == v for k, v in req.key.items())
    try:
        same_policy = cell.get("source") == policy_source(name, n, req.key["setup"])
    except (CheckpointError, OSError):
        same_policy = False
    if same_key and same_policy:
        return cell
    log.info("note: %s was made with other settings or another policy file; running it again", path)
    return None


def _plan(req: GridRequest, args: argparse.Namespace) -> tuple[list[tuple], list[dict], list[dict]]:
    """The cells still to run ``(name, n, scenario, path)``, the finished ones reused, and the skipped ones."""
    plan, cells, skipped = [], [], []
    for n in req.sizes:
        scenario = req.base.with_overrides({"uav.count": n})
        for name in req.policies:
            path = _cell_path(args.out, name, n) if args.out else None
            cell = _finished_cell(path, name, n, req)
            if cell is not None:
                cells.append(cell)
                continue
            try:
                make_policy(name, n, scenario, 0, args.grid_altitude, args.setup)
            except Unavailable as exc:
                log.info("note: skipping %s at %d UAVs: %s", name, n, exc)
                skipped.append({"policy": name, "uavs": n, "reason": str(exc)})
                continue
            plan.append((name, n, scenario, path))
    return plan, cells, skipped


def _run(plan: list[tuple], req: GridRequest, args: argparse.Namespace) -> list[dict[str, Any]]:
    """Run the planned cells, a fleet size's together (:func:`run_cells`), writing each to its file as its size
    finishes (so a stopped grid resumes by cell)."""
    cells = []
    by_size: dict[int, list[tuple]] = {}
    for entry in plan:
        by_size.setdefault(entry[1], []).append(entry)
    with StepProgress(len(plan) * req.episodes * req.steps, "grid", enabled=not args.no_progress and bool(plan)) as bar:
        for group in by_size.values():
            names, scenario, paths = [e[0] for e in group], group[0][2], [e[3] for e in group]
            for cell, path in zip(run_cells(names, scenario, req.episodes, req.steps, args.seed, args.batch,
                                            args.grid_altitude, bar.advance, args.setup), paths, strict=True):
                cell["key"] = req.key
                cells.append(cell)
                if path is not None:
                    path.parent.mkdir(parents=True, exist_ok=True)
                    tmp = path.with_suffix(".tmp")
                    tmp.write_text(json.dumps(cell) + "\n")
                    tmp.replace(path)
    return cells


def _write_results(result: dict[str, Any], rows: list[dict[str, Any]], args: argparse.Namespace) -> None:
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "results.json").write_text(json.dumps(result, indent=2) + "\n")
        with open(args.out / "results.csv", "w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=list(rows[0]) if rows else ["policy", "uavs"])
            writer.writeheader()
            writer.writerows(rows)
    if args.json:
        args.json.write_text(json.dumps(result, indent=2) + "\n")


def main(argv: list[str] | None = None, prog: str = "python -m policies.evaluation.grid") -> int:
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    args = _parser(prog).parse_args(argv)
    limit_blas_threads(1)
    try:
        req = _request(args)
    except (ValueError, ScenarioError) as exc:
        print(f"sweep: {exc}", file=sys.stderr)
        return 2
    plan, cells, skipped = _plan(req, args)
    log.info("grid: %d cells to run (%d already done, %d skipped), %d episodes x %d steps each: %.2g world steps",
             len(plan), len(cells), len(skipped), req.episodes, req.steps, len(plan) * req.episodes * req.steps)
    started = time.perf_counter()
    cells += _run(plan, req, args)
    order = {(p, n): i for i, (n, p) in enumerate((n, p) for n in req.sizes for p in req.policies)}
    cells.sort(key=lambda c: order.get((c["policy"], c["uavs"]), 1 << 30))
    rows = summarise(cells)
    print(_table(rows))
    batches = range(-(-req.episodes // args.batch))
    meta = {**_git_commit(), "versions": _versions(), "argv": sys.argv[1:] if argv is None else argv,
            "created": time.strftime("%Y-%m-%dT%H:%M:%S+00:00", time.gmtime()),
            "wall_s_this_run": round(time.perf_counter() - started, 1),
            "wall_s_cells": round(sum(c["wall_s"] for c in cells), 1), **req.key, "policies": req.policies,
            "uavs": req.sizes, "world_seeds": [derive_seed(args.seed, "world", c) for c in batches],
            "baseline_seeds": [derive_seed(args.seed, "baseline", c) for c in batches]}
    _write_results({"meta": meta, "rows": rows, "skipped": skipped}, rows, args)
    return 0


def _table(rows: list[dict[str, Any]]) -> str:
    lines = [f"{'policy':<18} {'N':>3} {'EE Mbit/J':>17} {'x MAD-DDQN':>15} {'outage %':>13} {'energy kJ':>15}"]
    for r in rows:
        ratio = "" if r["ee_bpj_ratio"] is None else f"{r['ee_bpj_ratio']:.3f} +- {r['ee_bpj_ratio_ci95']:.3f}"
        lines.append(f"{Path(r['policy']).stem if '/' in r['policy'] else r['policy']:<18} {r['uavs']:>3} "
                     f"{r['ee_bpj_mean'] / 1e6:>8.3f} +- {r['ee_bpj_ci95'] / 1e6:<6.3f}{ratio:>15} "
                     f"{100 * r['outage_mean']:>6.2f} +- {100 * r['outage_ci95']:<4.2f}"
                     f"{r['energy_j_mean'] / 1e3:>8.1f} +- {r['energy_j_ci95'] / 1e3:<5.1f}")
    lines.append("(+-: 95 % interval of the mean, Student t; x MAD-DDQN: the ratio of means with a paired 95 % "
                 "interval on the same worlds)")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
