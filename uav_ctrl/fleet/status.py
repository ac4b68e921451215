"""The live view of a flying fleet: per vehicle and per agent, and the fleet's figures so far.

:class:`FleetStatus` is fed what the run's files say (the simulator's record rows, the agents' decision-log lines
and their periodic summaries) and renders either a rich table for a terminal or one plain line for a log.
Vehicle state comes from the record when there is one (the simulator's truth), else (during the take-off, before the
release, and for vehicles that are already running: no record) from the agents' summaries. An agent's control
state (start-up, taking-off, holding, commanding, guest, silent) is its own word; "missed" counts the world steps
(seen over ``LOG_LAG_S`` ago) it sent no target at, so a vehicle taken from its agent shows as such.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from rich import box
from rich.console import Group
from rich.table import Table
from rich.text import Text

__all__ = ["FleetStatus"]

# Columns: header, justification, minimum width (characters).
_COLUMNS = (("UAV", "right", 3), ("mode", "left", 8), ("x m", "right", 5), ("y m", "right", 5), ("h m", "right", 5),
            ("served", "right", 6), ("batt", "right", 4), ("power W", "right", 7), ("decided", "right", 7),
            ("missed", "right", 6), ("late", "right", 4), ("bus", "right", 5), ("control", "left", 10))
# Bus counters that mean a message was refused (other_fleet is not: it was someone else's).
_REFUSED = ("rx_oversized", "rx_malformed", "rx_version", "rx_unsigned", "rx_forged", "rx_expired", "rx_replayed",
            "rx_out_of_order", "rx_implausible", "rx_table_full", "rx_internal_errors")
_LOST = {"guest", "silent", "idle"}  # control states in which a vehicle flies without its agent
RATE_WINDOW_S = 20.0  # wall s over which the step rate (and so the ETA) is measured
LOG_LAG_S = 2.5  # wall s a decision may take to reach the log file (agents flush it once a second)


@dataclass
class _Agent:
    sysid: int | None
    decisions: int = 0
    missed: int | None = None
    last_event: str = ""
    control: str = "starting"  # the agent's own word for it (its summary), "starting" before the first
    steps_decided: set[int] = field(default_factory=set)  # world steps it decided at (decision log)
    neighbours: int | None = None
    refused: int = 0  # bus messages refused so far
    vehicle: dict[str, Any] = field(default_factory=dict)  # the agent's view of its vehicle (its summary)


@dataclass
class _Vehicle:
    mode: str = "?"
    pos_m: tuple[float, float, float] | None = None
    served: int | None = None
    power_w: float | None = None
    late_targets: int | None = None  # as the vehicle saw them (uav-sim's target_late); None: not told


@dataclass
class FleetStatus:
    """What the status table shows; ``sysids`` are known ahead for the built-in vehicles, else learned."""

    n_agents: int
    target_steps: int
    dt_s: float
    sysids: list[int | None] = field(default_factory=list)
    step: int | None = None
    bits: float = 0.0
    energy_j: float = 0.0
    outage_sum: float = 0.0
    counted_steps: int = 0
    clock: Callable[[], float] = time.monotonic

    def __post_init__(self) -> None:
        ids = list(self.sysids) + [None] * (self.n_agents - len(self.sysids))
        self.agents = [_Agent(sysid=s) for s in ids[:self.n_agents]]
        self.vehicles: dict[int, _Vehicle] = {}
        self.has_record = False
        self.started_s = self.clock()
        self._progress: deque[tuple[float, int]] = deque()  # (wall s, step) when each new step was seen
        self._seen_s: dict[int, float] = {}  # wall s each world step's record row was read

    # -- feeding -----------------------------------------------------------------------------------------
    def add_record_rows(self, rows: list[dict[str, Any]]) -> None:
        for row in rows:
            step = row.get("step")
            if not isinstance(step, int) or not 0 <= step <= self.target_steps:
                continue
            self.has_record = True
            if self.step is None or step > self.step:
                self.step = step
                self._progress.append((self.clock(), step))
            self._seen_s.setdefault(step, self.clock())
            if step >= 1:
                self.bits += float(row.get("bits", 0.0))
                self.energy_j += float(row.get("energy_j", 0.0))
                self.outage_sum += float(row.get("outage", 0.0))
                self.counted_steps += 1
            for v in row.get("vehicles", []):
                sysid = int(v["sysid"])
                late = self.vehicles[sysid].late_targets if sysid in self.vehicles else None
                if "target_late" in v:
                    late = (late or 0) + (step >= 1 and bool(v["target_late"]))
                self.vehicles[sysid] = _Vehicle(
                    mode=str(v.get("mode", "?")), pos_m=(v["x_m"], v["y_m"], v["h_m"]),
                    served=v.get("served"), power_w=v.get("power_w"), late_targets=late)

    def add_agent_lines(self, index: int, lines: list[dict[str, Any]]) -> None:
        agent = self.agents[index]
        for line in lines:
            if line.get("type") == "event":
                agent.last_event = str(line.get("event", ""))
                continue
            if line.get("type") != "decision":
                continue
            agent.decisions += 1
            if isinstance(line.get("world_step"), int):
                agent.steps_decided.add(line["world_step"])
            if isinstance(line.get("sysid"), int):
                agent.sysid = line["sysid"]
            if not self.has_record and agent.sysid is not None and isinstance(line.get("pos_m"), list):
                self.vehicles[agent.sysid] = _Vehicle(mode=str(line.get("mode", "?")), pos_m=tuple(line["pos_m"]),
                                                      served=line.get("served"), power_w=line.get("power_w"))

    def set_agent_summary(self, index: int, summary: dict[str, Any]) -> None:
        agent = self.agents[index]
        if isinstance(summary.get("missed"), int):
            agent.missed = summary["missed"]
        if isinstance(summary.get("sysid"), int):
            agent.sysid = summary["sysid"]
        if isinstance(summary.get("control"), str):
            agent.control = summary["control"]
        if isinstance(summary.get("vehicle"), dict):
            agent.vehicle = summary["vehicle"]
        bus = summary.get("bus")
        if isinstance(bus, dict):
            agent.refused = sum(int(bus.get(k) or 0) for k in _REFUSED)
        if isinstance(summary.get("neighbours"), int):
            agent.neighbours = summary["neighbours"]

    # -- figures -----------------------------------------------------------------------------------------
    @property
    def ee_bpj(self) -> float | None:
        return self.bits / self.energy_j if self.energy_j > 0 else None

    @property
    def outage(self) -> float | None:
        return self.outage_sum / self.counted_steps if self.counted_steps else None

    def missed(self, agent: _Agent) -> int | None:
        """World steps so far at which the agent sent no target (from the record's step and its decision log, so
        that a vehicle taken from its agent counts), or the agent's own count without a record."""
        if self.step is None or (not agent.steps_decided and agent.decisions):
            return agent.missed  # no record, or a vehicle that does not tell the world's step
        due = self.clock() - LOG_LAG_S  # a step seen later may be decided already, its log line not yet written
        return sum(1 for k, seen_s in self._seen_s.items() if seen_s <= due and k not in agent.steps_decided)

    def eta_s(self) -> float | None:
        """Wall seconds to the last step at the rate of the last ``RATE_WINDOW_S`` (None before two steps)."""
        now = self.clock()
        while len(self._progress) > 2 and now - self._progress[0][0] > RATE_WINDOW_S:
            self._progress.popleft()
        if self.step is None or len(self._progress) < 2:
            return None
        (t0, s0), (t1, s1) = self._progress[0], self._progress[-1]
        if s1 <= s0 or t1 <= t0:
            return None
        return (self.target_steps - self.step) * (t1 - t0) / (s1 - s0)

    def headline(self) -> str:
        wall = f"wall {_clock(self.clock() - self.started_s)}"
        if self.step is None:
            if self.has_record or not any(a.decisions for a in self.agents):
                ready = sum(a.control in ("holding", "commanding") for a in self.agents)
                return (f"deploying: {ready} of {self.n_agents} vehicles at their start, holding  {wall}  "
                        "(step 0 is the release)")
            step = min(a.decisions for a in self.agents)
            return f"decisions {step}/{self.target_steps} (no simulator record: EE and outage unknown)  {wall}"
        ee = "-" if self.ee_bpj is None else f"{self.ee_bpj / 1e6:.3f} Mbit/J"
        outage = "-" if self.outage is None else f"{self.outage:.1%}"
        eta = self.eta_s()
        lost = [str(a.sysid) for a in self.agents if a.control in _LOST]
        return (f"step {self.step}/{self.target_steps} ({self.step * self.dt_s:.0f} s)  {wall}  "
                f"ETA {'-' if eta is None else _clock(eta)}  EE so far {ee}  outage {outage}"
                + (f"  NOT COMMANDED: vehicle {', '.join(lost)}" if lost else ""))

    # -- rendering ---------------------------------------------------------------------------------------
    def line(self) -> str:
        """One plain line for logs and pipes."""
        decisions = ",".join(str(a.decisions) for a in self.agents)
        missed = ",".join(_dash(self.missed(a)) for a in self.agents)
        late = [self._vehicle(a).late_targets for a in self.agents]
        shown = "" if all(n is None for n in late) else " | late " + ",".join(_dash(n) for n in late)
        control = ",".join(a.control for a in self.agents)
        return f"{self.headline()} | decisions {decisions} | missed {missed}{shown} | {control}"

    def _vehicle(self, agent: _Agent) -> _Vehicle:
        """The record's view of the agent's vehicle, or (before the release, or without a record) the agent's."""
        if agent.sysid is not None and agent.sysid in self.vehicles:
            return self.vehicles[agent.sysid]
        v = agent.vehicle
        pos = v.get("pos_m")
        return _Vehicle(mode=str(v.get("mode", "?")), pos_m=tuple(pos) if isinstance(pos, list) else None,
                        power_w=v.get("power_w"))

    def table(self) -> Group:
        """The rich renderable: a headline and one row per agent and its vehicle."""
        table = Table(box=box.SIMPLE_HEAD, padding=0, show_edge=False, header_style="bold")
        for name, justify, width in _COLUMNS:
            table.add_column(name, justify=justify, min_width=width, no_wrap=True, overflow="ellipsis")
        for agent in self.agents:
            v = self._vehicle(agent)
            x, y, h = ("-", "-", "-") if v.pos_m is None else (f"{c:.0f}" for c in v.pos_m)
            battery = agent.vehicle.get("battery_pct")
            bus = "-" if agent.neighbours is None else str(agent.neighbours)
            if agent.refused:
                bus += f" !{agent.refused}"
            lost = agent.control in _LOST
            said = agent.last_event if lost and agent.last_event not in ("", agent.control) else ""
            control = agent.control + (f" ({said})" if said else "")
            table.add_row(
                "?" if agent.sysid is None else str(agent.sysid), Text(v.mode, style="bold red" if lost else ""),
                x, y, h, _dash(v.served), "-" if battery is None else f"{battery}%",
                "-" if v.power_w is None else f"{v.power_w:.1f}", str(agent.decisions), _dash(self.missed(agent)),
                _dash(v.late_targets), bus, Text(control, style="bold red" if lost else ""))
        return Group(Text(self.headline(), style="bold"), table)


def _dash(value: Any) -> str:
    return "-" if value is None else str(value)


def _clock(seconds: float) -> str:
    seconds = max(0, int(round(seconds)))
    return f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}" if seconds >= 3600 else \
        f"{seconds // 60}:{seconds % 60:02d}"
