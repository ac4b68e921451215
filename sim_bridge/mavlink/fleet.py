"""The simulated fleet: the world, N vehicles on UDP, one clock, and the per-step record.

Clocks. ``realtime``: vehicle time runs ``speedup`` times faster than the wall clock (``time_boot_ms`` too),
ticking the physics at ``kinematics.physics_rate_hz`` of vehicle time. ``lockstep``: the world advances one step of
``episode.dt_s`` as soon as every vehicle that has a controller has received a position target since the last step
(or ``vehicle.lockstep_timeout_s`` of wall time has passed), for fast and deterministic runs through the real
MAVLink path; until some vehicle has a controller it runs like ``realtime``.

Every ``dt_s`` of vehicle time the mobile users move and the radio is evaluated with the airborne vehicles; each
vehicle then sends its served users as NAMED_VALUE_INT ``SERVED``, and the record gets one JSON line.

Port layout: vehicle ``i`` (0-based) listens on ``base_port + i * port_stride`` on ``host``, with system id
``sysids[i]`` and component 1. Ports and system ids are checked for collisions before anything binds.
"""

from __future__ import annotations

import asyncio
import json
import logging
import time
from collections import Counter
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from sim_bridge.world import Scenario, StepMetrics, World

from .copter import MESSAGE_IDS, CopterMode, SimCopter
from .link import VehicleLink

__all__ = ["FleetError", "SimFleet", "plan_ports"]

MSG_NAMED_VALUE_INT = MESSAGE_IDS["NAMED_VALUE_INT"]

log = logging.getLogger(__name__)


class FleetError(ValueError):
    """A fleet that cannot start as asked (port or system id collisions, bad options)."""


def plan_ports(n: int, base_port: int, stride: int, sysids: list[int], outs: list[tuple[str, int]],
               host: str) -> list[int]:
    """The listening port of each vehicle; refuses overlaps, out-of-range ports and duplicated system ids."""
    if len(sysids) != n:
        raise FleetError(f"{n} vehicles need {n} system ids, got {len(sysids)}")
    bad = [s for s in sysids if not 1 <= s <= 255]
    if bad:
        raise FleetError(f"system ids must lie in 1..255, got {bad}")
    dup = sorted({s for s in sysids if sysids.count(s) > 1})
    if dup:
        raise FleetError(f"system id {dup[0]} is used by more than one vehicle: each vehicle needs its own")
    if stride < 1:
        raise FleetError(f"port stride must be at least 1, got {stride}")
    ports = [base_port + i * stride for i in range(n)]
    if ports[0] < 1024 or ports[-1] > 65535:
        raise FleetError(f"ports {ports[0]}..{ports[-1]} leave 1024..65535; choose another --base-port or stride")
    taken = {p for h, p in outs if h in (host, "0.0.0.0", "localhost", "127.0.0.1")}
    clash = sorted(taken & set(ports))
    if clash:
        raise FleetError(f"--out port {clash[0]} is also a vehicle's port; move one of them")
    return ports


class SimFleet:
    def __init__(self, scenario: Scenario, *, host: str = "127.0.0.1", base_port: int = 14560,
                 port_stride: int = 10, sysids: list[int] | None = None, speedup: float = 1.0,
                 lockstep: bool = False, outs: list[tuple[str, int]] | None = None,
                 signing_key: bytes | None = None, record: str | Path | None = None, seed: int = 0):
        if speedup <= 0:
            raise FleetError(f"speed-up must be positive, got {speedup}")
        self.scenario = scenario
        n = scenario.uav.count
        self.sysids = list(range(1, n + 1)) if sysids is None else list(sysids)
        self.outs = list(outs or [])
        self.ports = plan_ports(n, base_port, port_stride, self.sysids, self.outs, host)
        self.host, self.speedup, self.lockstep = host, speedup, lockstep
        self.signing_key = signing_key
        self.world = World(scenario, n_worlds=1, seed=seed)
        self.world.transmitting[:] = False
        k = self.world.kinematics
        self.copters = [SimCopter(sysid, i, scenario, k, self.world.uav_pos_m[0, i, :2].copy())
                        for i, sysid in enumerate(self.sysids)]
        self.world.uav_pos_m[0] = np.stack([c.pos_m for c in self.copters])
        self.links: list[VehicleLink] = []
        self.vehicle_s = 0.0
        self.tick_s = 1.0 / scenario.kinematics.physics_rate_hz
        self.ticks_per_step = max(1, int(round(scenario.episode.dt_s / self.tick_s)))
        self.tick_s = scenario.episode.dt_s / self.ticks_per_step
        self.steps = 0
        self.overruns = 0
        self.record_path = Path(record) if record else None
        self._record: TextIO | None = None
        self._fresh: set[int] = set()
        self._fresh_event = asyncio.Event()
        self._stop = asyncio.Event()

    # -- lifecycle -------------------------------------------------------------------------------------------
    async def start(self) -> list[str]:
        loop = asyncio.get_running_loop()
        for copter, port in zip(self.copters, self.ports, strict=True):
            link = VehicleLink(copter, lambda: self.vehicle_s, self.scenario.vehicle.peer_timeout_s, self.outs,
                               self.signing_key)
            link.on_control = self._control_received
            try:
                await loop.create_datagram_endpoint(lambda link=link: link, local_addr=(self.host, port))
            except OSError as exc:
                await self.close()
                raise FleetError(f"cannot listen on udp:{self.host}:{port} for vehicle {copter.sysid}: "
                                 f"{exc.strerror}") from exc
            self.links.append(link)
        if self.record_path is not None:
            self.record_path.parent.mkdir(parents=True, exist_ok=True)
            self._record = self.record_path.open("w")
        return [f"vehicle {c.sysid} udp:{self.host}:{p}" for c, p in zip(self.copters, self.ports, strict=True)]

    def stop(self) -> None:
        self._stop.set()
        self._fresh_event.set()

    async def close(self) -> None:
        for link in self.links:
            if link.transport is not None:
                link.transport.close()
        self.links = []
        if self._record is not None:
            self._record.close()
            self._record = None

    def counters(self) -> Counter[str]:
        total: Counter[str] = Counter()
        for link in self.links:
            total.update(link.counters)
        return total

    # -- clock -----------------------------------------------------------------------------------------------
    async def run(self, duration_s: float | None = None) -> None:
        """Run until :meth:`stop` or ``duration_s`` of vehicle time."""
        if self.lockstep:
            await self._run_lockstep(duration_s)
        else:
            await self._run_realtime(duration_s)

    async def _run_realtime(self, duration_s: float | None) -> None:
        start_wall = time.monotonic() - self.vehicle_s / self.speedup
        while not self._stop.is_set() and (duration_s is None or self.vehicle_s < duration_s - 1e-9):
            self._tick()
            await self._keep_pace(start_wall)

    async def _keep_pace(self, start_wall: float) -> None:
        """Sleep until the wall clock catches up with vehicle time / speed-up (counting the times it cannot)."""
        delay = start_wall + self.vehicle_s / self.speedup - time.monotonic()
        if delay > 0:
            await asyncio.sleep(delay)
        else:
            self.overruns += 1
            await asyncio.sleep(0)  # let the sockets in even when behind

    async def _run_lockstep(self, duration_s: float | None) -> None:
        """Per world step: wait for a target from every controlled vehicle (or the timeout), then run the step.

        While no vehicle has a controller (booting, a ground station alone), the clock runs in real time times
        ``speedup``, so that vehicles can be armed and watched before an agent takes over.
        """
        timeout = self.scenario.vehicle.lockstep_timeout_s
        tick = 0
        start_wall = time.monotonic() - self.vehicle_s / self.speedup
        while not self._stop.is_set() and (duration_s is None or self.vehicle_s < duration_s - 1e-9):
            controlled = {c.index for c in self.copters
                          if c.armed and c.airborne and np.isfinite(c.last_controller_s)}
            if not controlled:
                self._tick()
                tick += 1
                await self._keep_pace(start_wall)
                continue
            if tick % self.ticks_per_step == 0:
                deadline = time.monotonic() + timeout
                while controlled - self._fresh and not self._stop.is_set():
                    remaining = deadline - time.monotonic()
                    if remaining <= 0:
                        break
                    self._fresh_event.clear()
                    try:
                        await asyncio.wait_for(self._fresh_event.wait(), remaining)
                    except TimeoutError:
                        break
                self._fresh.clear()
            self._tick()
            tick += 1
            await asyncio.sleep(0)
            start_wall = time.monotonic() - self.vehicle_s / self.speedup  # real-time pacing resumes from here

    def _control_received(self, copter: SimCopter) -> None:
        self._fresh.add(copter.index)
        self._fresh_event.set()

    def _tick(self) -> None:
        self.vehicle_s += self.tick_s
        now = self.vehicle_s
        for copter in self.copters:
            copter.physics(self.tick_s, now)
        if round(self.vehicle_s / self.tick_s) % self.ticks_per_step == 0:
            self._world_step()
        for copter, link in zip(self.copters, self.links, strict=True):
            link.broadcast(copter.telemetry(link.mav, now))

    def _world_step(self) -> None:
        w = self.world
        energy = np.array([c.energy_step_j for c in self.copters])
        w.uav_pos_m[0] = np.stack([c.pos_m for c in self.copters])
        w.transmitting[0] = [c.airborne for c in self.copters]
        w.alive[0] = [c.battery_j > 0 for c in self.copters]
        w.uav_energy_j[0] = energy
        w.battery_j[0] = [c.battery_j for c in self.copters]
        link = w.move_users()
        self.steps += 1
        metrics = StepMetrics.compute(link.rate_bps, energy[None], link.served_count, w.dt_s)
        for copter, served, vlink in zip(self.copters, link.served_count[0], self.links, strict=True):
            copter.served_users = int(served)
            copter.energy_step_j = 0.0
            vlink.broadcast([copter.one_message(MSG_NAMED_VALUE_INT, vlink.mav, self.vehicle_s)])
        if self._record is not None:
            self._record.write(json.dumps(self._record_row(metrics, energy)) + "\n")

    def _record_row(self, metrics: StepMetrics, energy: np.ndarray) -> dict[str, Any]:
        return {
            "t_s": round(self.vehicle_s, 6),
            "step": self.steps,
            "ee_bpj": float(metrics.ee_bpj[0]),
            "outage": float(metrics.outage[0]),
            "bits": float(metrics.bits[0]),
            "energy_j": float(metrics.energy_j[0]),
            "vehicles": [
                {"sysid": c.sysid, "x_m": round(float(c.pos_m[0]), 3), "y_m": round(float(c.pos_m[1]), 3),
                 "h_m": round(float(c.pos_m[2]), 3), "mode": CopterMode.NAMES.get(c.mode, str(c.mode)),
                 "armed": c.armed, "served": c.served_users, "power_w": round(c.power_w, 3),
                 "energy_j": round(float(e), 3), "battery_j": round(c.battery_j, 1)}
                for c, e in zip(self.copters, energy, strict=True)
            ],
        }
