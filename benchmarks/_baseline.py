"""Side-by-side timing against a baseline checkout: the same benchmark script served by two long-lived processes,
one with ``PYTHONPATH=<baseline tree>`` and one with ``PYTHONPATH=<this tree>``, asked for one figure at a time.

A script that compares against the baseline gives itself a serving mode (``--serve``: read an item name per line
on stdin, measure it, answer one JSON line of figures) with :func:`serve`, and calls :func:`interleaved` from its
main mode. Every item is measured by both processes back to back, the baseline first in one round and this tree
first in the next (and alternating from item to item), so the two measurements of a pair are seconds apart and a
load that drifts over the run weighs on both alike; :func:`paired` reports per figure both medians and the median of
the per-pair ratios (this tree / baseline), which is what the committed JSON quotes. Each figure comes as a wall
clock rate and a CPU-time rate (the process's own CPU seconds, which the other work on a shared machine does not
inflate).
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

HERE_TREE = Path(__file__).resolve().parents[1]
BASELINE_COMMIT = "0e55c1f"
# The baseline's checkout, beside this one: git worktree add --detach ../base-0e55c1f 0e55c1f
BASELINE_TREE = Path(os.environ.get("MAD_BASELINE_TREE", HERE_TREE.parent / f"base-{BASELINE_COMMIT}"))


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


def rates(run: Callable[[], int], repeats: int = 3) -> dict[str, float]:
    """Items per second of ``run`` (which returns how many it did): the best of ``repeats`` by the wall clock and
    by the process's CPU time."""
    wall = cpu = 0.0
    for _ in range(repeats):
        w0, c0 = time.perf_counter(), time.process_time()
        items = run()
        w1, c1 = time.perf_counter(), time.process_time()
        wall, cpu = max(wall, items / (w1 - w0)), max(cpu, items / max(c1 - c0, 1e-9))
    return {"wall": wall, "cpu": cpu}


def serve(measure: Callable[[str], dict[str, Any]]) -> None:
    """The serving mode: one JSON line of ``measure(item)`` per item line on stdin, until stdin closes."""
    import sim_bridge

    print(json.dumps({"tree": str(Path(sim_bridge.__file__).resolve().parents[1])}), flush=True)
    for line in sys.stdin:
        print(json.dumps(measure(line.strip())), flush=True)


class _Server:
    def __init__(self, script: Path, tree: Path, args: list[str]):
        env = {**os.environ, "PYTHONPATH": str(tree)}
        self.proc = subprocess.Popen([sys.executable, str(script), "--serve", *args], env=env, text=True,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        self.tree = self._read()["tree"]
        if Path(self.tree) != tree.resolve():
            self.close()
            raise RuntimeError(f"{script.name} under PYTHONPATH={tree} imported the world from {self.tree}")

    def _read(self) -> dict[str, Any]:
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"the benchmark process under {self.tree if hasattr(self, 'tree') else '?'} ended "
                               f"(exit {self.proc.wait()})")
        return json.loads(line)

    def measure(self, item: str) -> dict[str, Any]:
        self.proc.stdin.write(item + "\n")
        self.proc.stdin.flush()
        return self._read()

    def close(self) -> None:
        if self.proc.stdin:
            self.proc.stdin.close()
        try:
            self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def interleaved(script: Path, args: list[str], items: list[str], rounds: int, baseline: Path = BASELINE_TREE,
                verbose: bool = True) -> dict[str, dict[str, list[dict[str, Any]]]]:
    """``{"baseline": {item: [figures per round]}, "current": {...}}``, each item measured by both trees back to
    back in every round, in alternating order."""
    servers = {"baseline": _Server(script, baseline, args), "current": _Server(script, HERE_TREE, args)}
    out: dict[str, dict[str, list[dict[str, Any]]]] = {name: {item: [] for item in items} for name in servers}
    try:
        for r in range(rounds):
            for i, item in enumerate(items):
                for name in ("baseline", "current") if (r + i) % 2 == 0 else ("current", "baseline"):
                    out[name][item].append(servers[name].measure(item))
            if verbose:
                print(f"  round {r + 1}/{rounds} done", file=sys.stderr, flush=True)
    finally:
        for server in servers.values():
            server.close()
    return out


def paired(runs: dict[str, dict[str, list[dict[str, Any]]]]) -> dict[str, dict[str, Any]]:
    """Per item and clock (``wall``, ``cpu``): both medians, the median of the paired ratios (current / baseline,
    pair by pair) and the ratios."""
    result: dict[str, dict[str, Any]] = {}
    for item, current in runs["current"].items():
        result[item] = {}
        for clock in current[0]:
            cur = [r[clock] for r in current]
            base = [r[clock] for r in runs["baseline"][item]]
            ratios = [c / b for c, b in zip(cur, base, strict=True)]
            result[item][clock] = {"baseline_median": statistics.median(base), "current_median": statistics.median(cur),
                                   "median_paired_ratio": statistics.median(ratios), "paired_ratios": ratios}
    return result


def load_average() -> list[float]:
    """The 1, 5 and 15 minute load averages (others' work on a shared machine), or [] where unknown."""
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return []
