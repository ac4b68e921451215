"""One vehicle seen over MAVLink, in the spirit of MAVSDK's ``System``: connect, commands that wait for their ACK
and raise with the result code, position targets, and the latest telemetry.

Frames, one code path for every vehicle: positions come from LOCAL_POSITION_NED (x north, y east, z down, from the
vehicle's local origin) and are turned into the area frame of the agent (x north, y east, h up, from the area's
corner) at this edge, ``pos_m = (x + ox, y + oy, -z)``. ``(ox, oy)`` is where the vehicle's local origin lies in the
area: the vehicle tells its origin as GPS_GLOBAL_ORIGIN (latitude, longitude), and the area's corner
(``area_origin_deg``: the scenario's, or the agent's ``--origin``) places it by a flat-earth conversion.
ArduPilot's local origin is its EKF origin, where it booted (its home); ``uav-sim``'s is the area's corner, so
there the offset is 0. Position targets go out as SET_POSITION_TARGET_LOCAL_NED in the vehicle's own local frame.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavlink_common.energy import EnergyMeter
from mavlink_common.geodesy import FlatEarth
from mavlink_common.link import LinkAddress, MavLink
from mavlink_common.modes import COPTER_MODES, mode_name

__all__ = ["CommandRefused", "CommandTimeout", "EnergyMeter", "Telemetry", "Vehicle", "mode_name", "result_name",
           "COPTER_MODES", "POSITION_ONLY_MASK"]

log = logging.getLogger(__name__)

# SET_POSITION_TARGET type_mask: ignore velocity, acceleration, yaw and yaw rate (position only) = 0x0DF8.
POSITION_ONLY_MASK = 3576
AUTOPILOT_COMPONENT = mavlink.MAV_COMP_ID_AUTOPILOT1  # its clock is the vehicle's; other components only talk


def result_name(result: int) -> str:
    entry = mavlink.enums["MAV_RESULT"].get(result)
    return entry.name if entry is not None else str(result)


def command_name(command: int) -> str:
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else str(command)


class CommandRefused(RuntimeError):
    """A COMMAND_ACK other than ACCEPTED, with the vehicle's STATUSTEXT lines that came with it."""

    def __init__(self, command: int, result: int, text: str = ""):
        self.command, self.result, self.text = command, result, text
        why = f": {text}" if text else ""
        super().__init__(f"{command_name(command)} refused with {result_name(result)}{why}")


class CommandTimeout(TimeoutError):
    def __init__(self, command: int, tries: int):
        self.command = command
        super().__init__(f"no COMMAND_ACK for {command_name(command)} after {tries} tries")


@dataclass
class Telemetry:
    """What the agent knows of its vehicle: from the vehicle's own messages (mode and arming also from ACKs)."""

    sysid: int | None = None
    mav_type: int | None = None
    autopilot: int | None = None
    custom_mode: int | None = None
    armed: bool = False
    heartbeats: int = 0  # autopilot heartbeats heard
    landed_state: int | None = None
    time_boot_s: float = -math.inf  # latest time_boot_ms seen, in seconds
    pos_m: tuple[float, float, float] | None = None  # area frame (x north, y east, h up)
    pos_t_s: float = -math.inf
    local_ned_m: tuple[float, float, float] | None = None
    local_origin_deg: tuple[float, float] | None = None  # GPS_GLOBAL_ORIGIN: where LOCAL_NED's origin lies
    served: int | None = None
    served_t_s: float = -math.inf
    # The world's step index, where the payload tells it (NAMED_VALUE_INT STEP before SERVED: the payload world,
    # whose autopilots each keep their own clock); None from a vehicle whose clock is the fleet's (uav-sim).
    step_index: int | None = None
    step_t_s: float = -math.inf
    power_w: float = 0.0
    battery_pct: int | None = None  # SYS_STATUS battery_remaining, where the autopilot tells it
    last_rx_wall_s: float = -math.inf  # time.monotonic() of the last message from the vehicle
    statustext: deque[tuple[float, str]] = field(default_factory=lambda: deque(maxlen=16))

    @property
    def mode(self) -> str:
        return mode_name(self.custom_mode)

    @property
    def in_guided(self) -> bool:
        return self.custom_mode == COPTER_MODES["GUIDED"]

    @property
    def on_ground(self) -> bool:
        return self.landed_state in (None, mavlink.MAV_LANDED_STATE_ON_GROUND) and not self.armed


class Vehicle:
    """A MAVLink vehicle on one link. Callbacks (set by the agent) run synchronously on the receive path:

    - ``on_served(t_s, rx_ns)``: the radio payload's NAMED_VALUE_INT ``SERVED``, which closes a world step;
    - ``on_position(t_s, rx_ns)``: a new position report;
    - ``on_reboot(old_t_s, new_t_s)``: ``time_boot_ms`` jumped back.
    """

    def __init__(self, address: LinkAddress | str, *, signing_key: bytes | None = None,
                 area_origin_deg: tuple[float, float] | None = None, sysid: int | None = None):
        self.link = MavLink(address, self._on_message, signing_key=signing_key)
        self.link.wanted = {getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in _READ} | {None}
        self.t = Telemetry()
        self.energy = EnergyMeter()
        self.expected_sysid = sysid
        self.area: FlatEarth | None = None
        self.set_area_origin(area_origin_deg)
        self._acks: dict[int, asyncio.Future] = {}
        self._changed = asyncio.Event()
        self.on_served: Callable[[float, int], None] | None = None
        self.on_position: Callable[[float, int], None] | None = None
        self.on_reboot: Callable[[float, float], None] | None = None

    def set_area_origin(self, origin_deg: tuple[float, float] | None) -> None:
        """The area's corner (latitude, longitude), which places the vehicle's local origin in the area frame."""
        self.area = FlatEarth(*origin_deg) if origin_deg is not None else None
        self._place_local_origin()

    @property
    def local_origin_area_m(self) -> tuple[float, float]:
        """Where the vehicle's LOCAL_NED origin lies in the area frame (0, 0 until the vehicle tells its origin)."""
        return self._origin_area_m

    def _place_local_origin(self) -> None:
        o = self.t.local_origin_deg
        self._origin_area_m = (0.0, 0.0) if o is None or self.area is None else self.area.to_north_east(*o)

    # -- connection ------------------------------------------------------------------------------------------
    async def open(self) -> None:
        await self.link.open()
        self.send_heartbeat()  # over udpout the vehicle learns our address from it

    def close(self) -> None:
        self.link.close()

    def send_heartbeat(self) -> None:
        self.link.send(self.link.mav.heartbeat_encode(mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                                      mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE))

    async def wait_heartbeat(self, timeout_s: float) -> bool:
        """True once a new autopilot heartbeat has been heard (sending ours every second meanwhile)."""
        deadline = time.monotonic() + timeout_s
        heard = self.t.heartbeats
        while self.t.heartbeats == heard:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            self.send_heartbeat()
            await self.wait_change(min(1.0, remaining))
        return True

    async def wait_change(self, timeout_s: float) -> None:
        self._changed.clear()
        try:
            await asyncio.wait_for(self._changed.wait(), timeout_s)
        except TimeoutError:
            pass

    async def wait_until(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while not predicate():
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            await self.wait_change(min(0.5, remaining))
        return True

    # -- commands --------------------------------------------------------------------------------------------
    async def command(self, command: int, *params: float, timeout_s: float = 1.0, tries: int = 3) -> None:
        """COMMAND_LONG, resent with confirmation 1, 2, ... until its ACK; raises CommandRefused/CommandTimeout."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        loop = asyncio.get_running_loop()
        since = time.monotonic()
        for attempt in range(tries):
            future = self._acks[command] = loop.create_future()
            self.link.send(self.link.mav.command_long_encode(self.t.sysid or 1, 1, command, attempt, *p))
            try:
                result = await asyncio.wait_for(asyncio.shield(future), timeout_s)
            except TimeoutError:
                continue
            finally:
                self._acks.pop(command, None)
            if result == mavlink.MAV_RESULT_ACCEPTED:
                return
            if result == mavlink.MAV_RESULT_IN_PROGRESS:
                continue
            await asyncio.sleep(0.05)  # the STATUSTEXT that explains a refusal may follow the ACK
            text = "; ".join(t for wall, t in self.t.statustext if wall >= since)
            raise CommandRefused(command, result, text)
        raise CommandTimeout(command, tries)

    # The ACK confirms the change before the next heartbeat (1 Hz) shows it: take it as the state until then.
    async def set_mode(self, mode: str) -> None:
        await self.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, COPTER_MODES[mode])
        self.t.custom_mode = COPTER_MODES[mode]

    async def arm(self) -> None:
        await self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        self.t.armed = True

    async def takeoff(self, alt_m: float) -> None:
        await self.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, alt_m)

    async def set_message_interval(self, message_id: int, interval_s: float) -> None:
        await self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, message_id, interval_s * 1e6)

    def send_position_target(self, target_m: Any, t_s: float) -> int:
        """One SET_POSITION_TARGET_LOCAL_NED (position only) to an area-frame target; returns the send time (ns)."""
        ox, oy = self._origin_area_m
        msg = self.link.mav.set_position_target_local_ned_encode(
            int(t_s * 1000) & 0xFFFFFFFF, self.t.sysid or 1, 1, mavlink.MAV_FRAME_LOCAL_NED, POSITION_ONLY_MASK,
            float(target_m[0]) - ox, float(target_m[1]) - oy, -float(target_m[2]), 0, 0, 0, 0, 0, 0, 0, 0)
        return self.link.send(msg)

    # -- telemetry -------------------------------------------------------------------------------------------
    def _on_message(self, msg: Any, rx_ns: int) -> None:
        """Every decoded message: the autopilot's own (after its first heartbeat) move the clock and go to the
        handler of their type (:data:`_HANDLERS`); other systems' and components' are dropped."""
        kind = msg.get_type()
        t = self.t
        if kind == "HEARTBEAT":
            if not self._heartbeat(msg):
                return
        elif t.sysid is None or msg.get_srcSystem() != t.sysid:
            return
        t.last_rx_wall_s = time.monotonic()
        boot_ms = getattr(msg, "time_boot_ms", None)
        # The clock is the autopilot's: another component (the radio payload) stamps its messages with a time of
        # the autopilot's that reaches us late, and must neither move the clock nor look like a reboot.
        if boot_ms is not None and msg.get_srcComponent() == AUTOPILOT_COMPONENT:
            self._advance_clock(boot_ms / 1000.0)
        handler = _HANDLERS.get(kind)
        if handler is not None:
            handler(self, msg, rx_ns)
        self._changed.set()

    def _heartbeat(self, msg: Any) -> bool:
        """An autopilot's HEARTBEAT (the first one names our vehicle); False for anyone else's."""
        t, src = self.t, msg.get_srcSystem()
        if msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID or msg.get_srcComponent() != 1:
            return False  # a ground station or companion on the same link, not the autopilot
        if t.sysid is None:
            if self.expected_sysid is not None and src != self.expected_sysid:
                return False
            t.sysid = src
            self.link.set_source(src, mavlink.MAV_COMP_ID_ONBOARD_COMPUTER)
        elif src != t.sysid:
            return False
        t.mav_type, t.autopilot, t.custom_mode = msg.type, msg.autopilot, msg.custom_mode
        t.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        t.heartbeats += 1
        return True

    def _advance_clock(self, now_s: float) -> None:
        t = self.t
        if now_s < t.time_boot_s - 1.0:  # the clock went back: the vehicle rebooted
            old, t.time_boot_s = t.time_boot_s, now_s
            self.energy.reset()
            if self.on_reboot is not None:
                self.on_reboot(old, now_s)
        elif now_s > t.time_boot_s:
            t.time_boot_s = now_s

    def _local_position(self, msg: Any, rx_ns: int) -> None:
        t = self.t
        t.local_ned_m = (msg.x, msg.y, msg.z)
        ox, oy = self._origin_area_m
        t.pos_m, t.pos_t_s = (msg.x + ox, msg.y + oy, -msg.z), msg.time_boot_ms / 1000.0
        if self.on_position is not None:
            self.on_position(t.pos_t_s, rx_ns)

    def _global_origin(self, msg: Any, rx_ns: int) -> None:
        t = self.t
        origin = (msg.latitude / 1e7, msg.longitude / 1e7)
        if origin != t.local_origin_deg and -90 < origin[0] < 90 and -180 <= origin[1] <= 180:
            t.local_origin_deg = origin
            self._place_local_origin()
            log.debug("vehicle %s: local origin at %.7f, %.7f = (%.1f, %.1f) m in the area", t.sysid, *origin,
                      *self._origin_area_m)

    def _sys_status(self, msg: Any, rx_ns: int) -> None:
        t = self.t
        if msg.voltage_battery not in (0, 65535) and msg.current_battery >= 0:
            t.power_w = msg.voltage_battery / 1000.0 * msg.current_battery / 100.0
            self.energy.add(t.time_boot_s, t.power_w)
        t.battery_pct = msg.battery_remaining if 0 <= msg.battery_remaining <= 100 else None  # -1: unknown

    def _named_value_int(self, msg: Any, rx_ns: int) -> None:
        t, name = self.t, _text(msg.name)
        if name == "STEP":
            t.step_index, t.step_t_s = int(msg.value), msg.time_boot_ms / 1000.0
        elif name == "SERVED":
            t.served, t.served_t_s = int(msg.value), msg.time_boot_ms / 1000.0
            if self.on_served is not None:
                self.on_served(t.served_t_s, rx_ns)

    def _extended_sys_state(self, msg: Any, rx_ns: int) -> None:
        self.t.landed_state = msg.landed_state

    def _command_ack(self, msg: Any, rx_ns: int) -> None:
        future = self._acks.get(msg.command)
        if future is not None and not future.done():
            future.set_result(msg.result)

    def _statustext(self, msg: Any, rx_ns: int) -> None:
        text = _text(msg.text)
        self.t.statustext.append((time.monotonic(), text))
        log.debug("vehicle %s says: %s", self.t.sysid, text)


# What this facade reads, by message type (HEARTBEAT is read before: it names the vehicle); the link decodes
# nothing else.
_HANDLERS: dict[str, Callable[[Vehicle, Any, int], None]] = {
    "LOCAL_POSITION_NED": Vehicle._local_position,
    "GPS_GLOBAL_ORIGIN": Vehicle._global_origin,
    "SYS_STATUS": Vehicle._sys_status,
    "NAMED_VALUE_INT": Vehicle._named_value_int,
    "EXTENDED_SYS_STATE": Vehicle._extended_sys_state,
    "COMMAND_ACK": Vehicle._command_ack,
    "STATUSTEXT": Vehicle._statustext,
}
_READ = ("HEARTBEAT", *_HANDLERS)

def _text(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]
