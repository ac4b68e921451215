"""The live view of a flying fleet: per vehicle and per agent, and the fleet's figures so far.

:class:`FleetStatus` is fed what the run's files say (the simulator's record rows, the agents' decision-log lines
and their periodic summaries) and renders either a rich table for a terminal or one plain line for a log.
Vehicle state comes from the record when there is one (the simulator's truth), else from the agents' decisions
(flying vehicles that are already running: no record).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from rich import box
from rich.console import Group
from rich.table import Table
from rich.text import Text

__all__ = ["FleetStatus"]

# Columns: header, justification, minimum width (characters); the whole table fits an 80-column terminal.
_COLUMNS = (("UAV", "right", 3), ("mode", "left", 9), ("x m", "right", 5), ("y m", "right", 5), ("h m", "right", 5),
            ("served", "right", 6), ("power W", "right", 7), ("decided", "right", 7), ("missed", "right", 6),
            ("late", "right", 4), ("last event", "left", 10))


@dataclass
class _Agent:
    sysid: int | None
    decisions: int = 0
    missed: int | None = None
    last_event: str = ""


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

    def __post_init__(self) -> None:
        ids = list(self.sysids) + [None] * (self.n_agents - len(self.sysids))
        self.agents = [_Agent(sysid=s) for s in ids[:self.n_agents]]
        self.vehicles: dict[int, _Vehicle] = {}
        self.has_record = False

    # -- feeding -----------------------------------------------------------------------------------------
    def add_record_rows(self, rows: list[dict[str, Any]]) -> None:
        for row in rows:
            step = row.get("step")
            if not isinstance(step, int) or not 0 <= step <= self.target_steps:
                continue
            self.has_record = True
            self.step = step if self.step is None else max(self.step, step)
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
            if isinstance(line.get("sysid"), int):
                agent.sysid = line["sysid"]
            if not self.has_record and agent.sysid is not None and isinstance(line.get("pos_m"), list):
                self.vehicles[agent.sysid] = _Vehicle(mode=str(line.get("mode", "?")), pos_m=tuple(line["pos_m"]),
                                                      served=line.get("served"), power_w=line.get("power_w"))

    def set_agent_summary(self, index: int, summary: dict[str, Any]) -> None:
        if isinstance(summary.get("missed"), int):
            self.agents[index].missed = summary["missed"]
        if isinstance(summary.get("sysid"), int):
            self.agents[index].sysid = summary["sysid"]

    # -- figures -----------------------------------------------------------------------------------------
    @property
    def ee_bpj(self) -> float | None:
        return self.bits / self.energy_j if self.energy_j > 0 else None

    @property
    def outage(self) -> float | None:
        return self.outage_sum / self.counted_steps if self.counted_steps else None

    def headline(self) -> str:
        if self.step is None:
            if self.has_record or not any(a.decisions for a in self.agents):
                return "waiting for the fleet to deploy (step 0 is the release)"
            step = min(a.decisions for a in self.agents)
            return f"decisions {step}/{self.target_steps} (no simulator record: EE and outage unknown)"
        ee = "-" if self.ee_bpj is None else f"{self.ee_bpj / 1e6:.3f} Mbit/J"
        outage = "-" if self.outage is None else f"{self.outage:.1%}"
        return (f"step {self.step}/{self.target_steps}  t {self.step * self.dt_s:.0f}/"
                f"{self.target_steps * self.dt_s:.0f} s  EE so far {ee}  outage {outage}")

    # -- rendering ---------------------------------------------------------------------------------------
    def line(self) -> str:
        """One plain line for logs and pipes."""
        decisions = ",".join(str(a.decisions) for a in self.agents)
        missed = ",".join("-" if a.missed is None else str(a.missed) for a in self.agents)
        late = [self._vehicle(a).late_targets for a in self.agents]
        shown = "" if all(n is None for n in late) else \
            " | late " + ",".join("-" if n is None else str(n) for n in late)
        return f"{self.headline()} | decisions {decisions} | missed {missed}{shown}"

    def _vehicle(self, agent: _Agent) -> _Vehicle:
        return self.vehicles.get(agent.sysid, _Vehicle()) if agent.sysid is not None else _Vehicle()

    def table(self) -> Group:
        """The rich renderable: a headline and one row per agent and its vehicle."""
        table = Table(box=box.SIMPLE_HEAD, padding=0, show_edge=False, header_style="bold")
        for name, justify, width in _COLUMNS:
            table.add_column(name, justify=justify, min_width=width, no_wrap=True, overflow="ellipsis")
        for agent in self.agents:
            v = self._vehicle(agent)
            x, y, h = ("-", "-", "-") if v.pos_m is None else (f"{c:.1f}" for c in v.pos_m)
            table.add_row(
                "?" if agent.sysid is None else str(agent.sysid), v.mode, x, y, h,
                "-" if v.served is None else str(v.served), "-" if v.power_w is None else f"{v.power_w:.1f}",
                str(agent.decisions), "-" if agent.missed is None else str(agent.missed),
                "-" if v.late_targets is None else str(v.late_targets), agent.last_event)
        return Group(Text(self.headline(), style="bold"), table)
