"""What the live map shows, read from a run folder only: the same code follows a flying run and replays a finished one.

:class:`RunFeed` is polled; each poll reads what the run's processes wrote since (as the status table does, with
:class:`~.jsonl.JsonlTail`): the world (``scenario.yaml``), the simulator's record (one *frame* per world step), the
agents' summaries (each vehicle as its agent sees it, before the release too) and, once the launcher is done,
``summary.json``. It computes what the page draws, so that the geometry has one definition, here:

- a UAV's **cell**: the footprint of its antenna's main-lobe cone on the ground, radius ``h * tan(half-angle)``
  (:attr:`sim_bridge.world.RadioModel.footprint_ratio`); none with the omni pattern, which has no cone;
- **neighbour links**: pairs of UAVs within ``agent.broadcast_range_m`` of each other, 3-D distance (as the agents'
  bus and :mod:`policies.mdp` count neighbours);
- **static users**: those that never moved in the rows read so far (the record rounds positions to 0.1 m), as the
  run folder's plots split them;
- the fleet's **EE so far** (total bits / total joules) and mean outage over the episode's steps 1 .. the run's
  ``steps``, as ``summary.json`` counts them.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

from .jsonl import JsonlTail, read_json

__all__ = ["RunFeed", "cell_radius_m", "neighbour_links"]

_STATIC_TOLERANCE_M = 0.05 + 1e-9  # positions are rounded to 0.1 m: a user that moves less never moved


def cell_radius_m(h_m: float | None, footprint_ratio: float | None) -> float | None:
    """Radius of the cell on the ground of a UAV at altitude ``h_m`` (None without a cone or an altitude)."""
    if footprint_ratio is None or h_m is None or not math.isfinite(h_m):
        return None
    return round(max(h_m, 0.0) * footprint_ratio, 1)


def neighbour_links(positions: dict[int, tuple[float, float, float]], range_m: float) -> list[list[float]]:
    """``[sysid_a, sysid_b, distance_m]`` of every pair within ``range_m`` (3-D), a < b."""
    ids = sorted(positions)
    links = []
    for i, a in enumerate(ids):
        for b in ids[i + 1:]:
            d = math.dist(positions[a], positions[b])
            if d <= range_m:
                links.append([a, b, round(d, 1)])
    return links


def _number(value: Any) -> float | None:
    return float(value) if isinstance(value, int | float) and math.isfinite(value) else None


class RunFeed:
    """A run folder as the map sees it; :meth:`poll` reads what is new and says whether anything changed.

    ``target_steps`` and ``uavs`` are the launcher's, when it serves its own run; otherwise they come from
    ``summary.json`` once it exists (before that every step counts and the vehicles are those the folder shows).
    """

    def __init__(self, run_dir: str | Path, *, target_steps: int | None = None, uavs: int | None = None):
        self.root = Path(run_dir)
        self.target_steps = target_steps
        self.uavs = uavs
        self.world: dict[str, Any] | None = None
        self.frames: list[dict[str, Any]] = []
        self.mobile: list[int] = []  # indices of the users that moved so far
        self.agents: list[dict[str, Any]] = []
        self.agent_links: list[list[float]] = []
        self.end: dict[str, Any] | None = None
        self.version = 0  # bumped by every change
        self.agents_version = 0
        self.users_version = 0
        self.world_version = 0
        self._record = JsonlTail(self.root / "record.jsonl")
        self._first_users: list[tuple[float, float]] | None = None
        self._moved: list[bool] = []
        self._ratio: float | None = None
        self._range_m = math.inf
        self._capacity_j: float | None = None
        self._bits = self._energy_j = self._outage_sum = 0.0
        self._counted = 0
        self._world_from_file = False
        self._agent_files: dict[int, dict[str, Any]] = {}

    # -- polling ---------------------------------------------------------------------------------------------
    def poll(self) -> bool:
        before = self.version
        summary = read_json(self.root / "summary.json") if self.end is None else None
        if summary is not None and isinstance(summary.get("run"), dict):
            run = summary["run"]
            if self.target_steps is None and isinstance(run.get("steps"), int):
                self.target_steps = run["steps"]
            if self.uavs is None and isinstance(run.get("uavs"), int):
                self.uavs = run["uavs"]
        self._poll_world()
        if self.world is not None:
            for row in self._record.read():
                self._add_row(row)
            self._poll_agents()
        if summary is not None and self.world is not None:
            self._set_end(summary)
        return self.version != before

    def close(self) -> None:
        self._record.close()

    def _changed(self) -> None:
        self.version += 1

    def _poll_world(self) -> None:
        """The world from ``scenario.yaml``; the defaults (said on the page) when the run has none, as a run of
        vehicles that were already running (``--vehicles``) has not: known once agents or a record show up."""
        if self._world_from_file:
            return
        path = self.root / "scenario.yaml"
        if path.is_file():
            self._set_world(path)
        elif self.world is None and (any((self.root / "agents").glob("agent-*.summary.json"))
                                     or (self.root / "record.jsonl").is_file()
                                     or (self.root / "summary.json").is_file()):
            self._set_world(None)

    def _set_world(self, path: Path | None) -> None:
        # The simulator's world numbers come from a process (python -m policies.fleet_queries.map_world): uav_ctrl
        # never imports sim_bridge.
        done = subprocess.run([sys.executable, "-m", "policies.fleet_queries.map_world",
                               *([str(path)] if path else [])], capture_output=True, text=True, timeout=60)
        w = json.loads(done.stdout)
        note = w["note"]
        if path is None:
            note = "the run folder has no scenario.yaml: the default world's area and antenna are shown"
        self._world_from_file = path is not None  # read once, even if refused: it will not get better
        self._ratio = w["footprint_ratio"]
        self._range_m = w["broadcast_range_m"]
        self._capacity_j = w["capacity_j"]
        self.world = {
            "run": self.root.resolve().name,
            "area": {"size_x_m": w["size_x_m"], "size_y_m": w["size_y_m"]},
            "antenna": {"pattern": w["pattern"], "cone_half_angle_deg": w["cone_half_angle_deg"],
                        "footprint_ratio": self._ratio},
            "broadcast_range_m": self._range_m,
            "dt_s": w["dt_s"],
            "users": {"static_count": w["static_count"], "mobile_count": w["mobile_count"]},
            "uavs": self.uavs,
            "target_steps": self.target_steps,
            "note": note,
        }
        self.world_version += 1
        self._changed()

    # -- the record: one frame per world step -----------------------------------------------------------------
    def _add_row(self, row: dict[str, Any]) -> None:
        step = row.get("step")
        if not isinstance(step, int) or step < 0 or not isinstance(row.get("vehicles"), list):
            return
        in_episode = step >= 1 and (self.target_steps is None or step <= self.target_steps)
        if in_episode:
            self._bits += float(row.get("bits") or 0.0)
            self._energy_j += float(row.get("energy_j") or 0.0)
            self._outage_sum += float(row.get("outage") or 0.0)
            self._counted += 1
        vehicles, positions = [], {}
        for v in row["vehicles"]:
            if not isinstance(v, dict) or not isinstance(v.get("sysid"), int):
                continue
            pos = tuple(_number(v.get(k)) for k in ("x_m", "y_m", "h_m"))
            battery_j = _number(v.get("battery_j"))
            vehicles.append({
                "sysid": v["sysid"], "x": pos[0], "y": pos[1], "h": pos[2], "mode": str(v.get("mode", "?")),
                "served": v.get("served"), "power_w": _number(v.get("power_w")),
                "battery_pct": None if battery_j is None or not self._capacity_j
                else round(100.0 * max(battery_j, 0.0) / self._capacity_j, 1),
                "r": cell_radius_m(pos[2], self._ratio)})
            if None not in pos:
                positions[v["sysid"]] = pos
        users = row.get("users") if isinstance(row.get("users"), dict) else {}
        xs, ys = users.get("x_m") or [], users.get("y_m") or []
        self._track_users(xs, ys)
        self.frames.append({
            "step": step, "t_s": _number(row.get("t_s")), "in_episode": in_episode,
            "ee_bpj": _number(row.get("ee_bpj")), "outage": _number(row.get("outage")),
            "ee_so_far": self._bits / self._energy_j if self._energy_j > 0 else None,
            "outage_so_far": self._outage_sum / self._counted if self._counted else None,
            "users": {"x": xs, "y": ys},
            "vehicles": vehicles,
            "links": neighbour_links(positions, self._range_m),
        })
        self._changed()

    def _track_users(self, xs: list[float], ys: list[float]) -> None:
        if len(xs) != len(ys) or not xs:
            return
        if self._first_users is None or len(self._first_users) != len(xs):
            self._first_users, self._moved = list(zip(xs, ys, strict=True)), [False] * len(xs)
            self.mobile = []
            self.users_version += 1
            return
        moved = False
        for i, (x, y) in enumerate(zip(xs, ys, strict=True)):
            if not self._moved[i]:
                x0, y0 = self._first_users[i]
                if abs(x - x0) > _STATIC_TOLERANCE_M or abs(y - y0) > _STATIC_TOLERANCE_M:
                    self._moved[i] = moved = True
        if moved:
            self.mobile = [i for i, m in enumerate(self._moved) if m]
            self.users_version += 1

    # -- the agents' own view (before the release too) --------------------------------------------------------
    def _poll_agents(self) -> None:
        changed = False
        for path in (self.root / "agents").glob("agent-*.summary.json"):
            number = path.name.removeprefix("agent-").removesuffix(".summary.json")
            if not number.isdigit():
                continue
            summary = read_json(path)
            if summary is None:
                continue
            vehicle = summary.get("vehicle") if isinstance(summary.get("vehicle"), dict) else {}
            pos = vehicle.get("pos_m")
            pos = [_number(c) for c in pos] if isinstance(pos, list) and len(pos) == 3 else [None] * 3
            entry = {
                "agent": int(number), "sysid": summary.get("sysid"), "control": summary.get("control"),
                "mode": vehicle.get("mode", summary.get("mode")), "armed": vehicle.get("armed"),
                "x": pos[0], "y": pos[1], "h": pos[2], "battery_pct": vehicle.get("battery_pct"),
                "power_w": _number(vehicle.get("power_w")), "decisions": summary.get("decisions"),
                "neighbours": summary.get("neighbours"), "r": cell_radius_m(pos[2], self._ratio)}
            if self._agent_files.get(entry["agent"]) != entry:
                self._agent_files[entry["agent"]] = entry
                changed = True
        if changed:
            self.agents = [self._agent_files[k] for k in sorted(self._agent_files)]
            positions = {a["sysid"]: (a["x"], a["y"], a["h"]) for a in self.agents
                         if isinstance(a["sysid"], int) and None not in (a["x"], a["y"], a["h"])}
            self.agent_links = neighbour_links(positions, self._range_m)
            self.agents_version += 1
            self._changed()

    def _set_end(self, summary: dict[str, Any]) -> None:
        run = summary.get("run") or {}
        fleet = summary.get("fleet") if isinstance(summary.get("fleet"), dict) else {}
        self.end = {
            "outcome": run.get("outcome"), "failure": run.get("failure"), "wall_s": run.get("wall_s"),
            "steps": run.get("steps"), "ee_bpj": fleet.get("ee_bpj"), "outage": fleet.get("outage"),
            "not_commanded": [{"sysid": c.get("sysid"), "steps": c.get("steps_not_commanded"),
                               "final_mode": c.get("final_mode")} for c in summary.get("not_commanded") or []],
        }
        if self.world is not None and (self.world["target_steps"], self.world["uavs"]) != (self.target_steps,
                                                                                          self.uavs):
            self.world = {**self.world, "target_steps": self.target_steps, "uavs": self.uavs}
            self.world_version += 1
        self._changed()
