"""Shared by the SITL benchmarks: fly one ``uav-fleet up`` run as a user would and read what its run folder says."""

from __future__ import annotations

import json
import os
import random
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(REPO)}
DEFAULT_SITL = REPO.parent / "shared" / "sitl" / "arducopter"
HOVER_M = 1.0  # a vehicle that moved less than this in a step hovered


def find_sitl(given: str | None) -> Path | None:
    for candidate in (given, os.environ.get("ARDUCOPTER_SITL"), DEFAULT_SITL):
        if candidate and Path(candidate).is_file() and os.access(candidate, os.X_OK):
            return Path(candidate)
    return None


def fly(out: Path, *args: str, timeout_s: float = 1800) -> dict[str, Any]:
    """``uav-fleet up --out OUT ARGS``; returns the analysed run folder (see :func:`analyse`)."""
    bus = f"udp://239.255.{random.randrange(1, 250)}.{random.randrange(1, 250)}:{random.randrange(20000, 60000)}"
    argv = [sys.executable, "-m", "uav_ctrl.fleet", "up", "--out", str(out), "--bus", bus, "--no-status", *args]
    t0 = time.monotonic()
    done = subprocess.run(argv, cwd=REPO, env=ENV, capture_output=True, text=True, timeout=timeout_s)
    result = analyse(out)
    result |= {"exit_code": done.returncode, "wall_s": round(time.monotonic() - t0, 1),
               "command": " ".join(["uav-fleet", "up", *args])}
    if done.returncode != 0:
        result["error"] = (done.stdout + done.stderr)[-2000:]
    return result


def analyse(out: Path) -> dict[str, Any]:
    """Fleet figures, per-vehicle-step energy (hover / moving), the speed the vehicles kept and the decisions."""
    summary = json.loads((out / "summary.json").read_text())
    steps = summary["run"]["steps"]
    rows = sorted((r for r in _json_lines(out / "record.jsonl") if 0 <= r.get("step", -1) <= steps),
                  key=lambda r: r["step"])
    agents = summary["agents"]
    latencies = [d["latency_ms"] for j in range(len(agents))
                 for d in _json_lines(out / "agents" / f"agent-{j + 1}.jsonl") if d.get("type") == "decision"]
    speed = None
    if len(rows) > 2 and "wall_s" in rows[0]:
        speed = (rows[-1]["t_s"] - rows[1]["t_s"]) / (rows[-1]["wall_s"] - rows[1]["wall_s"])
    elif summary["run"]["speedup"]:
        speed = summary["run"]["speedup"]  # uav-sim keeps its speed-up (it counts its own overruns)
    fleet = summary["fleet"]
    decisions = [a["decisions"] for a in agents]
    return {
        "outcome": summary["run"]["outcome"],
        "steps": fleet["steps"],
        "ee_mbpj": None if fleet["ee_bpj"] is None else round(fleet["ee_bpj"] / 1e6, 4),
        "model_ee_mbpj": round(fleet["model_ee_bpj"] / 1e6, 4) if fleet.get("model_ee_bpj") else None,
        "outage": None if fleet["outage"] is None else round(fleet["outage"], 4),
        "energy_source": fleet.get("energy_source"),
        "energy_per_step_j": _step_energies(rows),
        "vehicle_speed_x": None if speed is None else round(speed, 3),
        "decisions": decisions,
        "missed": [a.get("missed") for a in agents],
        "slow_decisions": [a.get("slow_decisions") for a in agents],  # the agents' view: over one physics tick
        "decisions_on_time": all(d >= steps for d in decisions) and all(a.get("missed") == 0 for a in agents),
        "latency_ms": {"p50": _pct(latencies, 50), "p99": _pct(latencies, 99), "n": len(latencies)},
    }


def _json_lines(path: Path) -> list[dict[str, Any]]:
    """The JSON lines of ``path`` (a line cut short by a process killed mid-write is skipped)."""
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except ValueError:
            continue
    return rows


def _step_energies(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Mean energy of a vehicle-step, hovering (moved under HOVER_M) or moving, as measured and as modelled."""
    hover, moving, model_hover, model_moving = [], [], [], []
    for prev, row in zip(rows, rows[1:], strict=False):
        for a, b in zip(prev["vehicles"], row["vehicles"], strict=True):
            if None in (a["x_m"], b["x_m"]):
                continue
            moved = float(np.linalg.norm(np.subtract([b["x_m"], b["y_m"], b["h_m"]], [a["x_m"], a["y_m"], a["h_m"]])))
            (hover if moved < HOVER_M else moving).append(b["energy_j"])
            if "model_energy_j" in b:
                (model_hover if moved < HOVER_M else model_moving).append(b["model_energy_j"])
    return {"hover": _mean(hover), "moving": _mean(moving), "hover_steps": len(hover), "moving_steps": len(moving),
            "model_hover": _mean(model_hover), "model_moving": _mean(model_moving)}


def _mean(values: list[float]) -> float | None:
    return round(float(np.mean(values)), 1) if values else None


def _pct(values: list[float], q: float) -> float | None:
    return round(float(np.percentile(values, q)), 3) if values else None
