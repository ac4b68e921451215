"""Shared helpers of the benchmark scripts: their command line, timing and the JSON record with the machine it ran on.

Every script parses its options with :func:`parse_args`, which adds the two output options they share:

- ``--out DIR``: the folder its JSON goes to [a new run folder, ``runs/bench-NAME-YYYYmmdd-HHMMSS/``];
- ``--update``: write the committed ``benchmarks/results/NAME.json`` instead (the figures the docs quote).

Without ``--update`` nothing committed is overwritten.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

RESULTS = Path(__file__).resolve().parent / "results"

# What parse_args read: --out DIR, --update, and when the run started (its run folders' names).
_output: dict[str, Any] = {"out": None, "update": False, "started": datetime.now(UTC).strftime("%Y%m%d-%H%M%S")}


def parse_args(parser: argparse.ArgumentParser, argv: list[str] | None = None) -> argparse.Namespace:
    """``parser``'s command line with the shared output options (``--out DIR``, ``--update``), whose choice
    :func:`write` follows; ``--help`` prints them with the rest and exits."""
    group = parser.add_argument_group("output")
    group.add_argument("--out", type=Path, metavar="DIR",
                       help="folder for the JSON result [a new run folder, runs/bench-NAME-YYYYmmdd-HHMMSS]")
    group.add_argument("--update", action="store_true",
                       help="write the committed benchmarks/results/NAME.json instead (the figures the docs quote)")
    args = parser.parse_args(argv)
    if args.update and args.out is not None:
        parser.error("--update writes benchmarks/results/; give --out DIR or --update, not both")
    _output.update(out=args.out, update=args.update)
    return args


def machine() -> dict[str, Any]:
    import numpy

    cpu = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cores": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count(),
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "date": datetime.now(UTC).isoformat(timespec="seconds"),
    }


def best_rate(run: Callable[[], int], repeats: int = 3) -> float:
    """Highest items-per-second over ``repeats`` runs of ``run`` (which returns how many items it did)."""
    best = 0.0
    for _ in range(repeats):
        start = time.perf_counter()
        items = run()
        best = max(best, items / (time.perf_counter() - start))
    return best


def output_dir(name: str) -> Path:
    """Where :func:`write` puts ``NAME.json``: benchmarks/results with --update, --out DIR, or a run folder."""
    if _output["update"]:
        return RESULTS
    if _output["out"] is not None:
        return _output["out"]
    return Path("runs") / f"bench-{name}-{_output['started']}"


def write(name: str, figures: dict[str, Any]) -> Path:
    """``NAME.json`` with the machine's description, in :func:`output_dir`; its path."""
    folder = output_dir(name)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}.json"
    path.write_text(json.dumps({"machine": machine(), **figures}, indent=2) + "\n")
    return path
