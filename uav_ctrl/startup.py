"""The STARTUP and TAKING_OFF phases: streams, GUIDED, arm, take off to the policy's start altitude, settle.

One try (:meth:`StartupSequence.attempt`) returns its outcome (:class:`Startup`); which phase that leads to is
the agent's to say (:mod:`uav_ctrl.agent`).
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections import Counter
from collections.abc import Callable
from enum import Enum

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .options import AgentOptions, pause
from .policy import AgentPolicy
from .vehicle import CommandRefused, CommandTimeout, Vehicle, result_name

__all__ = ["Startup", "StartupSequence"]

log = logging.getLogger("uav-agent")


class Startup(Enum):
    """How a try at the start-up ended."""

    AIRBORNE = "airborne"  # took off and hovered one step: command from the start altitude
    TAKEN_OVER = "taken-over"  # found flying in GUIDED: command from where it is
    WAITING_FOR_GUIDED = "waiting-for-guided"  # found flying in another mode: guest until GUIDED
    INTERRUPTED = "interrupted"  # the take-off left GUIDED: guest if still armed, else start-up again
    RETRY = "retry"  # a command refused or unanswered, the settle cut short, telemetry silent: try again


class StartupSequence:
    """Tries at the start-up of one vehicle. ``event(name, text)`` reports a step of it; ``on_climbing()`` is
    called once the take-off is accepted (the agent enters TAKING_OFF)."""

    def __init__(self, vehicle: Vehicle, opts: AgentOptions, counters: Counter, stopping: asyncio.Event,
                 event: Callable[[str, str], None], on_climbing: Callable[[], None]):
        self.vehicle, self.opts, self.counters, self.stopping = vehicle, opts, counters, stopping
        self._event, self._on_climbing = event, on_climbing
        self.takeoff_alt_m = math.nan  # the altitude the last take-off asked for
        self._origin_warned = False

    async def attempt(self, policy: AgentPolicy) -> Startup:
        """One try at the start-up (the commands may be refused or go unanswered: a retry after a pause)."""
        self.counters["startups"] += 1
        try:
            return await self._try(policy)
        except CommandRefused as exc:
            self.counters["refused_commands"] += 1
            log.warning("start-up: %s (MAV_RESULT %d %s); retrying in 2 s", exc, exc.result, result_name(exc.result))
            await pause(self.stopping, 2.0)
        except CommandTimeout as exc:
            log.warning("start-up: %s; retrying", exc)
            await pause(self.stopping, 1.0)
        return Startup.RETRY

    async def _try(self, p: AgentPolicy) -> Startup:
        v, t = self.vehicle, self.vehicle.t
        heartbeats = t.heartbeats
        await self._request_streams(p)
        # A fresh heartbeat first: after a reboot the one we hold may describe the vehicle before it.
        await v.wait_until(lambda: t.heartbeats > heartbeats, 3.0)
        if t.armed and not t.on_ground:
            await self._learn_local_origin()
            if not t.in_guided and self.opts.take_over:
                self._event("startup", f"vehicle flying in {t.mode}: --take-over switches it to GUIDED")
                await v.set_mode("GUIDED")
            return Startup.TAKEN_OVER if t.in_guided else Startup.WAITING_FOR_GUIDED
        alt = self.takeoff_alt_m = p.start_altitude_m
        self._event("startup", f"GUIDED, arm, take off to {alt:.1f} m")
        await v.set_mode("GUIDED")
        await v.arm()
        # Send NAV_TAKEOFF right after the arm is accepted, or ArduPilot disarms itself; the local origin (set
        # by the EKF before arming is allowed) is asked for once the climb is under way.
        await v.takeoff(alt)
        self._on_climbing()
        await self._learn_local_origin()
        reached = await self._wait_takeoff(alt)
        if reached is not Startup.AIRBORNE:
            return reached
        # Settle: hover one step at the start before taking control, so that the first observation's energy
        # is a hover step, as the training environment's episodes begin.
        reached_s = t.time_boot_s
        if not await v.wait_until(lambda: t.time_boot_s >= reached_s + p.dt_s or not t.in_guided, 30.0):
            return Startup.RETRY
        return Startup.AIRBORNE

    async def _learn_local_origin(self) -> None:
        """Ask for GPS_GLOBAL_ORIGIN, which places the vehicle's local frame in the area (see :mod:`.vehicle`)."""
        v = self.vehicle
        try:
            await v.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
            await v.wait_until(lambda: v.t.local_origin_deg is not None, 2.0)
        except (CommandRefused, CommandTimeout) as exc:
            log.debug("GPS_GLOBAL_ORIGIN: %s", exc)
        if v.t.local_origin_deg is None:
            if not self._origin_warned:
                self._origin_warned = True
                log.warning("the vehicle does not tell its local origin (GPS_GLOBAL_ORIGIN): its LOCAL_NED frame "
                            "is taken as the area's")
        else:
            ox, oy = v.local_origin_area_m
            log.info("vehicle's local origin at (%.1f, %.1f) m in the area", ox, oy)

    async def _request_streams(self, p: AgentPolicy) -> None:
        fast = 1.0 / p.physics_rate_hz
        wanted = [(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, fast), (mavlink.MAVLINK_MSG_ID_SYS_STATUS, fast),
                  (mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 1.0), (mavlink.MAVLINK_MSG_ID_HEARTBEAT, 1.0)]
        for msg_id, interval in wanted:
            try:
                await self.vehicle.set_message_interval(msg_id, interval)
            except CommandRefused as exc:
                log.warning("stream of message %d at %.3f s refused: %s", msg_id, interval, exc)

    async def _wait_takeoff(self, alt_m: float) -> Startup:
        """Until the vehicle is within the tolerance of ``alt_m`` (AIRBORNE), left GUIDED (INTERRUPTED), or telemetry
        went silent or we are stopping (RETRY)."""
        t = self.vehicle.t
        while not self.stopping.is_set():
            if t.pos_m is not None and t.pos_m[2] >= alt_m - self.opts.takeoff_tolerance_m:
                return Startup.AIRBORNE
            if not t.in_guided:
                return Startup.INTERRUPTED
            if time.monotonic() - t.last_rx_wall_s > self.opts.silence_s:
                return Startup.RETRY
            await self.vehicle.wait_change(0.5)
        return Startup.RETRY
