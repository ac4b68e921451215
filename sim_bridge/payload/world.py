"""The world as a payload: users, radio and metrics flown by autopilots whose physics runs elsewhere.

``uav-sim`` runs the world *and* the vehicles. Here the vehicles are real autopilots (ArduPilot SITL, a real
drone): the payload world reads each one's position and power over its own MAVLink link (:mod:`.autopilot`) and
runs the rest of the world around them, the same code as the training environment (:class:`~sim_bridge.world.World`
with one world, seeded as ``BatchedFleetEnv(scenario, n_worlds=1, seed)``: the same users and start positions).

Episode. As in ``uav-sim``, the world is held until every vehicle is deployed: armed, airborne, in GUIDED, within
``vehicle.start_tolerance_m`` of its start (x, y of the environment's start at ``uav.initial_altitude_m``; with
``hold_at_starts=False``, for vehicles whose homes are not ours to set, of the start altitude only) and standing
still there for two steps (the payload cannot see whether an agent commands the vehicle, as ``uav-sim`` can; an
agent holds its start until the first SERVED), or ``vehicle.episode_start_timeout_s`` of vehicle time after the
first one was. That position report is step 0.

Clocks. Each autopilot has its own clock (``time_boot_ms``): vehicle ``j``'s step ``k`` is at ``a_j + k dt`` of its
clock, ``a_j`` its time at step 0. A world step runs once every vehicle still talking has reported a position at
or after its step time, so the world keeps the pace of the slowest autopilot and never runs ahead of one. The step
then evaluates the radio with the vehicles where they are, moves the users, and sends each vehicle NAMED_VALUE_INT
``SERVED`` stamped ``a_j + k dt``: the agent closes the step on it, as with ``uav-sim``. A vehicle silent for
``stale_s`` of wall time is left out (not radiating) until it talks again; a rebooted one rejoins at the next step.

Energy of vehicle ``j`` in step ``k``: its SYS_STATUS voltage x current integrated over ``[a_j + (k-1) dt, a_j + k
dt]`` (the record's ``energy_j``, which the fleet's EE uses), and beside it the rotary-wing model of its reported
velocity over the same interval (``model_energy_j``).
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mavlink_common.geodesy import FlatEarth
from sim_bridge.mavlink.record import StepRecord, step_row
from sim_bridge.world import Scenario, StepMetrics, World

from .autopilot import Autopilot

__all__ = ["PayloadError", "PayloadWorld"]

log = logging.getLogger(__name__)

HOUSEKEEPING_S = 0.5  # wall s between heartbeats and stream requests
TCP_RETRY_S = 2.0  # wall s between two tries to open a refused or dropped TCP link (or a udpout one, unrouted)
SETTLED_SPEED_MPS = 0.3  # a vehicle slower than this, horizontally and vertically, stands still
SETTLE_STEPS = 2  # steps of standing still at its start before a vehicle counts as deployed


class PayloadError(ValueError):
    """A payload world that cannot start as asked (addresses, record file)."""


class PayloadWorld:
    def __init__(self, scenario: Scenario, addresses: Sequence[str], *, seed: int = 0,
                 record: str | Path | None = None, signing_key: bytes | None = None, hold_at_starts: bool = True,
                 stale_s: float = 2.0):
        n = scenario.uav.count
        if len(addresses) != n:
            raise PayloadError(f"{n} UAVs need {n} vehicle addresses, got {len(addresses)}")
        self.scenario = scenario
        self.world = World(scenario, n_worlds=1, seed=seed, compiled=False)  # real time: no need for numba
        self.world.transmitting[:] = False
        self.starts_m = self.world.uav_pos_m[0].copy()  # x, y of the environment's start, h = initial altitude
        v = scenario.vehicle
        self.area = FlatEarth(v.home_lat_deg, v.home_lon_deg)
        self.home_amsl_m = v.home_amsl_m
        self.dt_s = scenario.episode.dt_s
        self.tolerance_m = v.start_tolerance_m
        self.start_timeout_s = v.episode_start_timeout_s
        self.hold_at_starts = hold_at_starts
        self.stale_s = stale_s
        propulsion = self.world.propulsion
        self.autopilots = [Autopilot(i, a, self.area, lambda vh, vz: float(propulsion.power_w(vh, vz)),
                                     physics_rate_hz=scenario.kinematics.physics_rate_hz, signing_key=signing_key)
                           for i, a in enumerate(addresses)]
        for ap in self.autopilots:
            ap.on_position = self._on_position
            ap.on_reboot = self._on_reboot
        self.anchors_s: list[float | None] = [None] * n  # a_j: vehicle j's clock at step 0 (None: not stepping)
        self.released = False
        self.steps = -1  # the last world step run (0 is the release)
        self._first_deployed: tuple[Autopilot, float] | None = None  # the first vehicle deployed, and its clock then
        self._settled_since_s: list[float | None] = [None] * n
        self._last_step: int | None = None  # the step after which run() ends (duration_s)
        self.counters: Counter[str] = Counter()
        self._stop = asyncio.Event()
        self._record = StepRecord.open_or_refuse(record, PayloadError)

    # -- what the launcher needs to know ---------------------------------------------------------------------
    def homes(self) -> list[tuple[float, float, float]]:
        """Latitude, longitude (deg) and AMSL altitude (m) of each vehicle's start on the ground: its home."""
        return [(*self.area.to_lat_lon(float(x), float(y)), self.home_amsl_m) for x, y in self.starts_m[:, :2]]

    # -- lifecycle -------------------------------------------------------------------------------------------
    async def start(self) -> None:
        for ap in self.autopilots:
            if not await self._open(ap):
                if ap.link.address.kind == "udpin":  # an address we cannot bind: final
                    self.close()
                    raise PayloadError(f"vehicle {ap.index + 1}: cannot open {ap.address}")

    async def _open(self, ap: Autopilot) -> bool:
        """Open one link; a TCP autopilot that is not listening (yet, or again after a restart), or a udpout one
        without a route yet (its socket is connected), is tried again every ``TCP_RETRY_S`` by :meth:`run`, one log
        line per try."""
        try:
            await ap.open()
            return True
        except OSError as exc:
            ap.close()
            self.counters["connect_refused"] += 1
            log.warning("vehicle %d: cannot open %s: %s%s", ap.index + 1, ap.address, exc.strerror or exc,
                        f"; trying again in {TCP_RETRY_S:g} s" if ap.link.address.kind != "udpin" else "")
            return False

    def stop(self) -> None:
        self._stop.set()

    def close(self) -> None:
        for ap in self.autopilots:
            ap.close()
        if self._record is not None:
            self._record.close()
            self._record = None

    async def run(self, duration_s: float | None = None, on_heard: Any = None) -> None:
        """Until :meth:`stop`, or ``duration_s`` of vehicle time after the release. ``on_heard(autopilot)`` is
        called once per vehicle when its autopilot is first heard (the launcher's sign that it is up)."""
        told: set[int] = set()
        self._last_step = None if duration_s is None else max(0, round(duration_s / self.dt_s))
        retry_at = [0.0] * len(self.autopilots)
        while not self._stop.is_set():
            for ap in self.autopilots:
                if not ap.link.is_open:  # a TCP link refused or dropped, a udpout one without a route
                    if time.monotonic() >= retry_at[ap.index]:
                        retry_at[ap.index] = time.monotonic() + TCP_RETRY_S
                        await self._open(ap)
                    continue
                if not ap.fresh(self.stale_s):
                    # udpin locks onto its autopilot's source address; a restarted SITL's udpclient comes back from
                    # another port, so a silent vehicle's lock is let go (the agent reopens its link for the same).
                    ap.link.release_source()
                ap.housekeeping()
                if ap.heard and ap.index not in told:
                    told.add(ap.index)
                    if on_heard is not None:
                        on_heard(ap)
            if self.released:
                self._advance()  # a vehicle that went silent no longer holds the world
                if self._last_step is not None and self.steps >= self._last_step:
                    return
            try:
                await asyncio.wait_for(self._stop.wait(), HOUSEKEEPING_S)
            except TimeoutError:
                pass

    # -- the episode -----------------------------------------------------------------------------------------
    def _deployed(self, ap: Autopilot) -> bool:
        """At its start and settled there for ``SETTLE_STEPS`` steps of its clock. The payload cannot see whether
        an agent commands the vehicle (``uav-sim`` can); an agent takes control one step after its climb ends, so a
        vehicle that has stood still at its start for two steps is flown by its agent, not still climbing."""
        at_start = ap.armed and ap.airborne and ap.in_guided and ap.pos_m is not None \
            and abs(ap.climb_mps) <= SETTLED_SPEED_MPS and ap.speed_h_mps <= SETTLED_SPEED_MPS
        if at_start:
            start = self.starts_m[ap.index]
            pos = np.array(ap.pos_m)
            off = float(np.linalg.norm(pos - start)) if self.hold_at_starts else abs(pos[2] - start[2])
            at_start = off <= self.tolerance_m
        if not at_start:
            self._settled_since_s[ap.index] = None
            return False
        since = self._settled_since_s[ap.index]
        if since is None:
            self._settled_since_s[ap.index] = since = ap.pos_t_s
        return ap.pos_t_s - since >= SETTLE_STEPS * self.dt_s - 1e-9

    def _on_position(self, ap: Autopilot) -> None:
        if self.released:
            self._advance()
            return
        ready = [a for a in self.autopilots if self._deployed(a)]
        if not ready:
            return
        if self._first_deployed is None:
            self._first_deployed = (ready[0], ready[0].pos_t_s)
            log.info("vehicle %s deployed; the episode starts when all %d are (or %g s of vehicle time from now)",
                     ", ".join(str(a.index + 1) for a in ready), len(self.autopilots), self.start_timeout_s)
        first, t0 = self._first_deployed
        timed_out = first.pos_t_s - t0 >= self.start_timeout_s - 1e-9
        if len(ready) < len(self.autopilots) and not timed_out:
            return
        self.released = True
        for a in ready:
            self.anchors_s[a.index] = a.pos_t_s
        if timed_out and len(ready) < len(self.autopilots):
            log.warning("episode start without vehicle %s (not deployed %g s after the first one)",
                        ", ".join(str(a.index + 1) for a in self.autopilots if a not in ready), self.start_timeout_s)
        else:
            log.info("episode start: all %d vehicles deployed", len(ready))
        self._world_step(0)

    def _on_reboot(self, ap: Autopilot) -> None:
        if self.anchors_s[ap.index] is not None:
            log.warning("vehicle %d: the autopilot's clock went back (a reboot): it rejoins the world's steps when "
                        "it flies again", ap.index + 1)
            self.counters["reboots"] += 1
        self.anchors_s[ap.index] = None

    def _stepping(self) -> list[Autopilot]:
        """Vehicles the next step waits for: anchored and talking. A returning or rebooted vehicle that is airborne
        again is anchored so that its next report is the next step's."""
        now = time.monotonic()
        k = self.steps + 1
        out = []
        for ap in self.autopilots:
            if not ap.fresh(self.stale_s, now) or ap.pos_m is None:
                continue
            if self.anchors_s[ap.index] is None:
                if not (ap.armed and ap.airborne):
                    continue
                self.anchors_s[ap.index] = ap.pos_t_s - k * self.dt_s
                log.info("vehicle %d rejoins the world at step %d", ap.index + 1, k)
            out.append(ap)
        return out

    def _advance(self) -> None:
        while not self._stop.is_set():
            k = self.steps + 1
            if self._last_step is not None and k > self._last_step:
                return
            stepping = self._stepping()
            if not stepping:
                return
            if any(ap.pos_t_s < self.anchors_s[ap.index] + k * self.dt_s - 1e-6 for ap in stepping):
                return
            self._world_step(k, stepping)

    def _energy(self, meter: Any, t_s: float, power_w: float) -> float:
        e = meter.energy_between(t_s - self.dt_s, t_s)
        if e is None:
            self.counters["energy_estimated"] += 1
            return power_w * self.dt_s
        return e

    def _world_step(self, k: int, stepping: Sequence[Autopilot] | None = None) -> None:
        w = self.world
        if stepping is None:
            stepping = [ap for ap in self.autopilots if self.anchors_s[ap.index] is not None]
        on = {ap.index for ap in stepping}
        n = len(self.autopilots)
        energy, model = np.zeros(n), np.zeros(n)
        for ap in self.autopilots:
            j = ap.index
            if ap.pos_m is not None:
                w.uav_pos_m[0, j] = ap.pos_m
            w.transmitting[0, j] = j in on and ap.airborne
            if j in on:
                t_s = self.anchors_s[j] + k * self.dt_s
                energy[j] = self._energy(ap.battery, t_s, ap.power_w)
                model[j] = self._energy(ap.model, t_s, ap.power_model(ap.speed_h_mps, ap.climb_mps))
        w.uav_energy_j[0] = energy
        link = w.refresh_link() if k == 0 else w.move_users()
        self.steps = k
        metrics = StepMetrics.compute(link.rate_bps, energy[None], link.served_count, w.dt_s)
        served = link.served_count[0]
        for ap in stepping:
            ap.send_served(self.anchors_s[ap.index] + k * self.dt_s, int(served[ap.index]), k)
        if self._record is not None:
            ref = stepping[0] if stepping else self.autopilots[0]
            anchor = self.anchors_s[ref.index]
            t_s = anchor + k * self.dt_s if anchor is not None else ref.time_s
            row = step_row(t_s, k, metrics, self._entries(on, served, energy, model, k), w.user_xy_m[0].T)
            row["model_energy_j"] = round(float(model.sum()), 3)
            row["energy_source"] = "battery"
            row["wall_s"] = round(time.time(), 4)  # the autopilots' clocks against the wall: the speed they kept
            self._record.write(row)

    def _entries(self, on: set[int], served: np.ndarray, energy: np.ndarray, model: np.ndarray,
                 k: int) -> list[dict[str, Any]]:
        rows = []
        for ap in self.autopilots:
            j = ap.index
            pos = ap.pos_m if ap.pos_m is not None else (math.nan,) * 3
            anchor = self.anchors_s[j]
            rows.append({
                "sysid": ap.sysid, "x_m": _r(pos[0]), "y_m": _r(pos[1]), "h_m": _r(pos[2]),
                "mode": ap.mode if j in on else "LOST", "armed": ap.armed, "served": int(served[j]),
                "power_w": round(ap.power_w, 3), "energy_j": round(float(energy[j]), 3),
                "model_energy_j": round(float(model[j]), 3), "battery_j": None, "target_late": None,
                "vehicle_t_s": None if anchor is None else round(anchor + k * self.dt_s, 3)})
        return rows


def _r(x: float) -> float | None:
    return round(float(x), 3) if math.isfinite(x) else None
