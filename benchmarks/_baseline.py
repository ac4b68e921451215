"""Side-by-side timing against a baseline checkout: the same benchmark script, run in alternating rounds under
``PYTHONPATH=<baseline tree>`` and ``PYTHONPATH=<this tree>``, each round in a fresh process.

A script that compares against the baseline gives itself a worker mode (``--worker``: measure once, print one JSON
object of figures on the last line of stdout) and calls :func:`interleaved` from its main mode. Round ``r`` runs
the baseline first when ``r`` is even and this tree first when it is odd, so a load that drifts over the run
weighs on both alike; :func:`paired` then reports per figure the medians and the median of the per-round ratios
(this tree / baseline), which is what the committed JSON quotes.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
from pathlib import Path
from typing import Any

HERE_TREE = Path(__file__).resolve().parents[1]
BASELINE_COMMIT = "0e55c1f"
BASELINE_TREE = Path(os.environ.get("MAD_BASELINE_TREE", f"/work/base-{BASELINE_COMMIT}"))


def tree_commit(tree: Path) -> str:
    """The commit checked out at ``tree`` (with ``-dirty`` when it has uncommitted changes), or "unknown"."""
    try:
        head = subprocess.run(["git", "-C", str(tree), "rev-parse", "HEAD"], capture_output=True, text=True,
                              timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(tree), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + ("-dirty" if dirty else "")


def run_worker(script: Path, tree: Path, args: list[str], timeout_s: float = 1800.0) -> dict[str, Any]:
    """Run ``script --worker ARGS`` with ``tree`` first on the import path; the figures it printed."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    done = subprocess.run([sys.executable, str(script), "--worker", *args], env=env, capture_output=True, text=True,
                          timeout=timeout_s)
    if done.returncode != 0:
        raise RuntimeError(f"{script.name} --worker under {tree} failed ({done.returncode}):\n{done.stderr[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def interleaved(script: Path, args: list[str], rounds: int, baseline: Path = BASELINE_TREE,
                verbose: bool = True) -> dict[str, list[dict[str, Any]]]:
    """``{"baseline": [figures per round], "current": [...]}`` from ``rounds`` alternating worker runs."""
    trees = {"baseline": baseline, "current": HERE_TREE}
    out: dict[str, list[dict[str, Any]]] = {"baseline": [], "current": []}
    for r in range(rounds):
        for name in ("baseline", "current") if r % 2 == 0 else ("current", "baseline"):
            out[name].append(run_worker(script, trees[name], args))
            if verbose:
                print(f"  round {r + 1}/{rounds} {name}: done", file=sys.stderr, flush=True)
    return out


def paired(runs: dict[str, list[dict[str, Any]]]) -> dict[str, dict[str, Any]]:
    """Per figure (numbers only): the baseline's and this tree's medians, the median of the paired ratios
    (current / baseline, round by round) and the ratios themselves."""
    result = {}
    for key, value in runs["current"][0].items():
        if not isinstance(value, int | float) or isinstance(value, bool):
            continue
        cur = [r[key] for r in runs["current"]]
        base = [r[key] for r in runs["baseline"]]
        ratios = [c / b for c, b in zip(cur, base, strict=True)]
        result[key] = {"baseline_median": statistics.median(base), "current_median": statistics.median(cur),
                       "median_paired_ratio": statistics.median(ratios), "paired_ratios": ratios}
    return result


def load_average() -> list[float]:
    """The 1, 5 and 15 minute load averages (others' work on a shared machine), or [] where unknown."""
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return []
