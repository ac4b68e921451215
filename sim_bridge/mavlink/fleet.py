"""The simulated fleet: the world, N vehicles on UDP, one clock, and the per-step record.

Episode. With ``vehicle.episode_start: deployed`` the world is held (no user moves, no step, no SERVED, no record)
until the fleet stands where the training environment starts it (:mod:`.episode`); that tick is step 0: the radio
is evaluated with the vehicles where they are, SERVED and a record row follow. From then on a world step comes
every ``episode.dt_s`` of vehicle time counted from that tick: the mobile users move, the radio is evaluated with
the airborne vehicles, each vehicle sends the step's index as NAMED_VALUE_INT ``STEP`` and its served users as
``SERVED`` (``time_boot_ms`` = the step's time) and the record gets one JSON line. With ``boot`` the steps run
from boot (the first at ``dt_s``).

Order within a physics tick: physics of every vehicle, then each vehicle's telemetry of that tick, then (at a
step) SERVED, which closes the step: an agent that integrates SYS_STATUS voltage x current over the ticks up to
SERVED gets the step's energy.

Clocks. ``realtime``: vehicle time runs ``speedup`` times faster than the wall clock (``time_boot_ms`` too),
ticking the physics at ``kinematics.physics_rate_hz`` of vehicle time. ``lockstep``: after the episode starts,
each world step waits until every controlled vehicle (GUIDED, armed, airborne, with a controller) has accepted a
position target since the last SERVED (or ``vehicle.lockstep_timeout_s`` of wall time has passed), for fast and
deterministic runs through the real MAVLink path; before that (take-off) it runs like ``realtime``.

Port layout: vehicle ``i`` (0-based) listens on ``base_port + i * port_stride`` on ``host``, with system id
``sysids[i]`` and component 1. Ports and system ids are checked for collisions before anything binds. With ground
stations (``gcs``), one more socket on ``host`` (a port of the system's choosing) is the fleet's one endpoint for
them (:class:`.link.GcsLink`). :meth:`SimFleet.start` returns the lines ``uav-sim`` prints: ``vehicle J
udpout:HOST:PORT`` per vehicle (the address a client gives pymavlink, MAVProxy or MAVSDK to reach it), then ``gcs
udp:HOST:PORT from HOST:PORT`` per ground station.

Telemetry logs (``tlog_dir``): ``vehicle-J.tlog`` per vehicle, what it sent and what it accepted (:mod:`.tlog`),
opened before anything binds and flushed about once a second of wall time.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections import Counter
from pathlib import Path

import numpy as np

from mavlink_common.ports import DEFAULT_BASE_PORT, PORT_STRIDE
from mavlink_common.receive import fit_receive_size
from mavlink_common.signing import RecentSignatures
from sim_bridge.world import Scenario, StepMetrics, World

from .copter import CopterMode, SimCopter, physics_all
from .episode import EpisodeStart, Release
from .link import GcsLink, VehicleLink
from .record import StepRecord, copter_entries, step_row
from .tlog import Tlog, tlog_name

__all__ = ["FleetError", "SimFleet", "plan_ports"]


log = logging.getLogger(__name__)


class FleetError(ValueError):
    """A fleet that cannot start as asked (port or system id collisions, bad options)."""


def check_sysids(n: int, sysids: list[int]) -> list[int]:
    """``sysids``, one per vehicle, each in 1..255 and none twice; refuses, saying which, anything else."""
    if len(sysids) != n:
        raise FleetError(f"{n} vehicles need {n} system ids, got {len(sysids)}")
    bad = [s for s in sysids if not 1 <= s <= 255]
    if bad:
        raise FleetError(f"system ids must lie in 1..255, got {bad}")
    dup = sorted({s for s in sysids if sysids.count(s) > 1})
    if dup:
        raise FleetError(f"system id {dup[0]} is used by more than one vehicle: each vehicle needs its own")
    return sysids


def plan_ports(n: int, base_port: int, stride: int, sysids: list[int], gcs: list[tuple[str, int]],
               host: str) -> list[int]:
    """The listening port of each vehicle; refuses overlaps, out-of-range ports and duplicated system ids."""
    check_sysids(n, sysids)
    if stride < 1:
        raise FleetError(f"port stride must be at least 1, got {stride}")
    ports = [base_port + i * stride for i in range(n)]
    if ports[0] < 1024 or ports[-1] > 65535:
        raise FleetError(f"ports {ports[0]}..{ports[-1]} leave 1024..65535; choose another --base-port or stride")
    taken = {p for h, p in gcs if h in (host, "0.0.0.0", "localhost", "127.0.0.1")}
    clash = sorted(taken & set(ports))
    if clash:
        raise FleetError(f"--gcs port {clash[0]} is also a vehicle's port; move one of them")
    return ports


class SimFleet:
    def __init__(self, scenario: Scenario, *, host: str = "127.0.0.1", base_port: int = DEFAULT_BASE_PORT,
                 port_stride: int = PORT_STRIDE, sysids: list[int] | None = None, speedup: float = 1.0,
                 lockstep: bool = False, gcs: list[tuple[str, int]] | None = None,
                 signing_key: bytes | None = None, record: str | Path | None = None, seed: int = 0,
                 tlog_dir: str | Path | None = None):
        if not (math.isfinite(speedup) and speedup > 0):
            raise FleetError(f"speed-up must be a finite number above 0, got {speedup}")
        self.scenario = scenario
        n = scenario.uav.count
        self.sysids = list(range(1, n + 1)) if sysids is None else list(sysids)
        self.gcs_addresses = list(gcs or [])
        self.ports = plan_ports(n, base_port, port_stride, self.sysids, self.gcs_addresses, host)
        self.host, self.speedup, self.lockstep = host, speedup, lockstep
        self.signing_key = signing_key
        # The same construction as policies.env.BatchedFleetEnv(scenario, 1, seed): same users, same start x, y.
        self.world = World(scenario, n_worlds=1, seed=seed, compiled=False)  # real time: no need for numba
        self.world.transmitting[:] = False
        k = self.world.kinematics
        self.copters = [SimCopter(sysid, i, scenario, k, self.world.uav_pos_m[0, i, :2].copy())
                        for i, sysid in enumerate(self.sysids)]
        self.world.uav_pos_m[0] = np.stack([c.pos_m for c in self.copters])
        self.links: list[VehicleLink] = []
        self.gcs: GcsLink | None = None
        self.ticks = 0
        self.vehicle_s = 0.0  # ticks * tick_s, never a running sum, so a step's time is exact
        self.ticks_per_step = max(1, int(round(scenario.episode.dt_s / (1.0 / scenario.kinematics.physics_rate_hz))))
        self.tick_s = scenario.episode.dt_s / self.ticks_per_step
        self.episode = EpisodeStart(scenario)
        self._release_tick = 0  # the tick of step 0 (boot: the clock's start)
        self._tick_energy_j = np.zeros((self.ticks_per_step, n))  # the last dt_s of ticks, for step 0's energy
        self.steps = 0
        self.overruns = 0
        self.targets_on_time = 0
        self.targets_late = 0
        self._fresh: set[int] = set()  # vehicles that accepted a target since the last SERVED
        self._step_controlled: set[int] = set()  # controlled when the step's first tick ran ...
        self._step_on_time: set[int] = set()  # ... and which of them had their target by then
        self._fresh_event = asyncio.Event()
        self._stop = asyncio.Event()
        self._record = StepRecord.open_or_refuse(record, FleetError)
        self.tlogs = self._open_tlogs(tlog_dir)
        self._tlog_flush_wall_s = 0.0
        self._unwritten_row: tuple | None = None  # the last world step's record row (:meth:`_write_row`)

    def _open_tlogs(self, folder: str | Path | None) -> list[Tlog]:
        """One tlog per vehicle in ``folder`` (none: no tlogs); refused before anything binds if it cannot be."""
        if folder is None:
            return []
        tlogs: list[Tlog] = []
        try:
            Path(folder).mkdir(parents=True, exist_ok=True)
            for sysid in self.sysids:
                tlogs.append(Tlog(Path(folder) / tlog_name(sysid)))
        except OSError as exc:
            for t in tlogs:
                t.close()
            if self._record is not None:
                self._record.close()
            raise FleetError(f"cannot write the tlogs to {folder}: {exc.strerror or exc}") from exc
        return tlogs

    # -- lifecycle -------------------------------------------------------------------------------------------
    async def start(self) -> list[str]:
        loop = asyncio.get_running_loop()
        v = self.scenario.vehicle
        recent = RecentSignatures(v.signature_memory_frames)  # one for the fleet: a replay is refused everywhere
        tlogs = self.tlogs or [None] * len(self.copters)
        for copter, port, tlog in zip(self.copters, self.ports, tlogs, strict=True):
            link = VehicleLink(copter, lambda: self.vehicle_s, v.peer_timeout_s, self.signing_key,
                               max_peers=v.max_peers, recent_signatures=recent, tlog=tlog)
            link.on_control = self._control_received
            try:
                transport, _ = await loop.create_datagram_endpoint(lambda link=link: link,
                                                                   local_addr=(self.host, port))
                fit_receive_size(transport)
            except OSError as exc:
                await self.close()
                raise FleetError(f"cannot listen on udp:{self.host}:{port} for vehicle {copter.sysid}: "
                                 f"{exc.strerror}") from exc
            self.links.append(link)
        if self.gcs_addresses:  # after the vehicles: its port of the system's choosing cannot take one of theirs
            self.gcs = GcsLink(self.gcs_addresses, self.signing_key, recent_signatures=recent,
                               log_interval_s=v.log_interval_s)
            try:
                transport, _ = await loop.create_datagram_endpoint(lambda: self.gcs, local_addr=(self.host, 0))
                fit_receive_size(transport)
            except OSError as exc:
                await self.close()
                raise FleetError(f"cannot open the ground-station endpoint on {self.host}: {exc.strerror}") from exc
            for link in self.links:
                self.gcs.add(link)
        client_host = "127.0.0.1" if self.host in ("0.0.0.0", "") else self.host  # where a client on this host sends
        lines = [f"vehicle {c.sysid} udpout:{client_host}:{p}" for c, p in zip(self.copters, self.ports, strict=True)]
        if self.gcs is not None and self.gcs.transport is not None:
            port = self.gcs.transport.get_extra_info("sockname")[1]
            lines += [f"gcs udp:{h}:{p} from {client_host}:{port}" for h, p in self.gcs_addresses]
        return lines

    def stop(self) -> None:
        self._stop.set()
        self._fresh_event.set()

    async def close(self) -> None:
        for link in [*self.links, *([self.gcs] if self.gcs is not None else [])]:
            if link.transport is not None:
                link.transport.close()
        self.links = []
        if self._record is not None:
            self._write_row()
            self._record.close()
            self._record = None
        for tlog in self.tlogs:
            tlog.close()
        self.tlogs = []

    def counters(self) -> Counter[str]:
        total: Counter[str] = Counter()
        for link in [*self.links, *([self.gcs] if self.gcs is not None else [])]:
            total.update(link.counters)
            if link.guard is not None:
                total.update({f"refused_{reason}": n for reason, n in link.guard.refusals.items()})
        return total

    @property
    def started(self) -> bool:
        """Whether the episode has started (always, with ``episode_start: boot``)."""
        return self.episode.released

    # -- clock -----------------------------------------------------------------------------------------------
    async def run(self, duration_s: float | None = None) -> None:
        """Run until :meth:`stop` or ``duration_s`` of vehicle time."""
        if self.lockstep:
            await self._run_lockstep(duration_s)
        else:
            await self._run_realtime(duration_s)

    def _running(self, duration_s: float | None) -> bool:
        return not self._stop.is_set() and (duration_s is None or self.vehicle_s < duration_s - 1e-9)

    async def _run_realtime(self, duration_s: float | None) -> None:
        start_wall = time.monotonic() - self.vehicle_s / self.speedup
        while self._running(duration_s):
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

        Until the episode starts, or while no vehicle is controlled (a ground station alone), the clock runs in
        real time times ``speedup``, so that vehicles can take off and be watched before agents take over.
        """
        timeout = self.scenario.vehicle.lockstep_timeout_s
        start_wall = time.monotonic() - self.vehicle_s / self.speedup
        while self._running(duration_s):
            controlled = self._controlled()
            if not (self.started and controlled):
                self._tick()
                await self._keep_pace(start_wall)
                continue
            if self._first_tick_of_step():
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
            self._tick()
            await asyncio.sleep(0)
            start_wall = time.monotonic() - self.vehicle_s / self.speedup  # real-time pacing resumes from here

    def _controlled(self) -> set[int]:
        return {c.index for c in self.copters if c.mode == CopterMode.GUIDED and c.armed and c.airborne
                and c.target_since_takeoff and np.isfinite(c.last_controller_s)}

    def _control_received(self, copter: SimCopter) -> None:
        self._fresh.add(copter.index)
        self._fresh_event.set()

    def _first_tick_of_step(self) -> bool:
        """Whether the next tick is the first of a world step (the last one ran a step, or the episode starts)."""
        return self.started and (self.ticks - self._release_tick) % self.ticks_per_step == 0

    def _tick(self) -> None:
        if self._first_tick_of_step():
            self._step_controlled = self._controlled()
            self._step_on_time = self._step_controlled & self._fresh
        self.ticks += 1
        self.vehicle_s = now = self.ticks * self.tick_s
        energy = self._tick_energy_j[self.ticks % self.ticks_per_step]
        physics_all(self.copters, self.tick_s, now)
        for i, copter in enumerate(self.copters):
            energy[i] = copter.power_w * self.tick_s
        for copter, link in zip(self.copters, self.links, strict=True):
            targets = link.stream_targets()
            packets = copter.telemetry(link.mav, now, None if targets is None else link.pack)
            if packets:
                link.send_stream(packets, targets)
        self._write_row()
        if self.tlogs and time.monotonic() - self._tlog_flush_wall_s >= 1.0:
            self._tlog_flush_wall_s = time.monotonic()
            for tlog in self.tlogs:
                tlog.flush()
        if not self.started:
            release = self.episode.check(self.copters, now)
            if release is not None:
                self._start_episode(release)
        elif (self.ticks - self._release_tick) % self.ticks_per_step == 0:
            self._world_step()

    def _write_row(self) -> None:
        """The last world step's record row, if it is still to be written."""
        row, self._unwritten_row = self._unwritten_row, None
        if row is not None and self._record is not None:
            self._record.write(step_row(*row))

    # -- world -----------------------------------------------------------------------------------------------
    def _start_episode(self, release: Release) -> None:
        """Step 0: the radio with the vehicles where they are, users unmoved; its energy is the last ``dt_s``."""
        self._release_tick = self.ticks
        names = [str(self.copters[i].sysid) for i in release.deployed]
        if release.timed_out:
            missing = [str(c.sysid) for c in self.copters if c.index not in release.deployed]
            log.warning("episode start at t=%.1f s, %g s after the first vehicle was deployed: vehicle %s not "
                        "deployed; starting with %s", release.t_s, self.episode.timeout_s, ", ".join(missing),
                        ", ".join(names))
        else:
            log.info("episode start at t=%.1f s: all %d vehicles deployed and controlled", release.t_s, len(names))
        self._world_step(self._tick_energy_j.sum(axis=0))

    def _world_step(self, start_energy_j: np.ndarray | None = None) -> None:
        w = self.world
        starting = start_energy_j is not None
        energy = start_energy_j if starting else np.array([c.energy_step_j for c in self.copters])
        w.uav_pos_m[0] = np.stack([c.pos_m for c in self.copters])
        w.transmitting[0] = [c.airborne for c in self.copters]
        w.alive[0] = [c.battery_j > 0 for c in self.copters]
        w.uav_energy_j[0] = energy
        w.battery_j[0] = [c.battery_j for c in self.copters]
        if starting:
            link = w.refresh_link()
            late = [False] * len(self.copters)
        else:
            link = w.move_users()
            self.steps += 1
            late = [c.index in self._step_controlled and c.index not in self._step_on_time for c in self.copters]
            self.targets_late += sum(late)
            self.targets_on_time += len(self._step_on_time)
        metrics = StepMetrics.compute(link.rate_bps, energy[None], link.served_count, w.dt_s)
        self._fresh.clear()  # only targets sent in reply to this SERVED count for the next step
        # Every vehicle's STEP + SERVED packed first, then sent as one datagram each, back to back: the fleet's
        # agents decide at once on SERVED, and each waits for its neighbours' messages of the step (one wake-up
        # per agent, and the last SERVED out as early as it can be).
        outgoing = []
        for copter, served, vlink in zip(self.copters, link.served_count[0], self.links, strict=True):
            copter.served_users = int(served)
            copter.energy_step_j = 0.0
            targets = vlink.stream_targets()
            if targets is not None:
                packets = [vlink.pack(m) for m in copter.out.step_messages(vlink.mav, self.vehicle_s, self.steps)]
                outgoing.append((vlink, packets, targets))
        for vlink, packets, targets in outgoing:
            vlink.send_stream(packets, targets)
        if self._record is not None:
            # The vehicles' entries now (they move at the next tick); the row, with every user's position, is
            # made and written after the next tick's telemetry, not while the agents decide.
            self._unwritten_row = (self.vehicle_s, self.steps, metrics, copter_entries(self.copters, energy, late),
                                   w.user_xy_m[0].T.copy())
