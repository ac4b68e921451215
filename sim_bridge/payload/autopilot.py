"""One autopilot as the radio payload on its drone sees it: a MAVLink component on the drone's own link.

The payload is a MAVLink client of its autopilot (:class:`mavlink_common.link.MavLink`), with the autopilot's system
id and component ``MAV_COMP_ID_PERIPHERAL`` (158) once it has heard it. It reads:

- the position, from GLOBAL_POSITION_INT turned into the area's frame (x north, y east of the area's corner, the
  scenario's geodetic origin; h = ``relative_alt``, above home on flat ground);
- the power, from SYS_STATUS voltage x current, integrated on the autopilot's clock (``time_boot_ms``) into the
  battery's energy meter; and the project's rotary-wing model of the reported velocity, into a second meter, so that a
  run can show both energy figures;
- the mode, arming and landed state (HEARTBEAT, EXTENDED_SYS_STATE).

It asks for those streams at the physics rate (SET_MESSAGE_INTERVAL, again until they flow: a rebooted autopilot
forgets them) and sends, once per world step, NAMED_VALUE_INT ``STEP`` (the step's index) and ``SERVED`` stamped
with the step's time on the autopilot's clock. The messages have no target, so the autopilot forwards them to its
other links: the agent on the companion computer gets them there, as on a real drone whose radio payload and
companion computer both hang off the flight controller.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavlink_common.energy import EnergyMeter
from mavlink_common.geodesy import FlatEarth
from mavlink_common.link import MavLink
from sim_bridge.mavlink.modes import CopterMode

__all__ = ["Autopilot", "PAYLOAD_COMPONENT"]

log = logging.getLogger(__name__)

PAYLOAD_COMPONENT = mavlink.MAV_COMP_ID_PERIPHERAL
AUTOPILOT_COMPONENT = mavlink.MAV_COMP_ID_AUTOPILOT1
_READ = ("HEARTBEAT", "GLOBAL_POSITION_INT", "SYS_STATUS", "EXTENDED_SYS_STATE")
_STREAMS = ("GLOBAL_POSITION_INT", "SYS_STATUS")


class Autopilot:
    """Vehicle ``index`` of the fleet on its own link; ``on_position(autopilot)`` runs on every position report."""

    def __init__(self, index: int, address: str, area: FlatEarth, power_model: Callable[[float, float], float], *,
                 physics_rate_hz: float, signing_key: bytes | None = None):
        self.index = index
        self.address = address
        self.area = area
        self.power_model = power_model
        self.interval_s = 1.0 / physics_rate_hz
        self.link = MavLink(address, self._on_message, source_system=255, source_component=PAYLOAD_COMPONENT,
                            signing_key=signing_key)
        self.link.wanted = {getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in _READ} | {None}
        self.on_position: Callable[[Autopilot], None] | None = None
        self.on_reboot: Callable[[Autopilot], None] | None = None
        self.sysid: int | None = None
        self.custom_mode: int | None = None
        self.armed = False
        self.landed_state: int | None = None
        self.time_s = -math.inf  # the autopilot's clock (time_boot_ms), latest seen
        self.pos_m: tuple[float, float, float] | None = None  # area frame
        self.pos_t_s = -math.inf
        self.speed_h_mps = 0.0
        self.climb_mps = 0.0
        self.power_w = 0.0
        self.battery = EnergyMeter()  # J from the autopilot's voltage x current
        self.model = EnergyMeter()  # J of SPEC's rotary-wing model at the reported velocity
        self.last_rx_wall_s = -math.inf
        self._stream_seen_s = {name: -math.inf for name in _STREAMS}  # wall s of each stream's last message

    # -- link ------------------------------------------------------------------------------------------------
    async def open(self) -> None:
        await self.link.open()

    def close(self) -> None:
        self.link.close()

    @property
    def heard(self) -> bool:
        return self.sysid is not None

    def fresh(self, stale_s: float, now_wall_s: float | None = None) -> bool:
        now = time.monotonic() if now_wall_s is None else now_wall_s
        return now - self.last_rx_wall_s <= stale_s

    def housekeeping(self) -> None:
        """Our heartbeat (the autopilot routes to links it has heard) and the streams we need, until they flow."""
        link = self.link
        link.send(link.mav.heartbeat_encode(mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                            mavlink.MAV_STATE_ACTIVE))
        if self.sysid is None:
            return
        now = time.monotonic()
        for name in _STREAMS:
            if now - self._stream_seen_s[name] > 1.0:
                msg_id = getattr(mavlink, f"MAVLINK_MSG_ID_{name}")
                link.send(link.mav.command_long_encode(self.sysid, AUTOPILOT_COMPONENT,
                                                       mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id,
                                                       self.interval_s * 1e6, 0, 0, 0, 0, 0))

    def send_served(self, t_s: float, served: int, step: int) -> None:
        """NAMED_VALUE_INT ``STEP`` (the world's step index: the fleet's autopilots keep clocks of their own, so
        the agents compare steps by it on their bus), then ``SERVED``, which closes the step; both stamped
        ``t_s`` on this autopilot's clock."""
        link = self.link
        boot_ms = int(round(t_s * 1000)) & 0xFFFFFFFF
        link.send(link.mav.named_value_int_encode(boot_ms, b"STEP", int(step)))
        link.send(link.mav.named_value_int_encode(boot_ms, b"SERVED", int(served)))

    # -- state -----------------------------------------------------------------------------------------------
    @property
    def mode(self) -> str:
        m = self.custom_mode
        return "?" if m is None else CopterMode.NAMES.get(m, f"MODE{m}")

    @property
    def in_guided(self) -> bool:
        return self.custom_mode == CopterMode.GUIDED

    @property
    def airborne(self) -> bool:
        if self.landed_state is not None and self.landed_state != mavlink.MAV_LANDED_STATE_UNDEFINED:
            return self.landed_state != mavlink.MAV_LANDED_STATE_ON_GROUND
        return self.armed and self.pos_m is not None and self.pos_m[2] > 1.0

    def _on_message(self, msg: Any, rx_ns: int) -> None:
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        kind = msg.get_type()
        if comp != AUTOPILOT_COMPONENT:
            return  # the agent's heartbeats and commands, forwarded by the autopilot
        if kind == "HEARTBEAT":
            if msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
                return
            if self.sysid is None:
                self.sysid = src
                self.link.set_source(src, PAYLOAD_COMPONENT)  # a component of the drone it rides on
                log.info("vehicle %d: autopilot system %d on %s", self.index + 1, src, self.address)
            elif src != self.sysid:
                return
            self.custom_mode = msg.custom_mode
            self.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        elif src != self.sysid:
            return
        self.last_rx_wall_s = time.monotonic()
        boot_ms = getattr(msg, "time_boot_ms", None)
        if boot_ms is not None:
            now_s = boot_ms / 1000.0
            if now_s < self.time_s - 1.0:  # the clock went back: the autopilot rebooted
                self.time_s = now_s
                self.battery.reset()
                self.model.reset()
                self.pos_t_s = -math.inf
                self._stream_seen_s = dict.fromkeys(_STREAMS, -math.inf)
                if self.on_reboot is not None:
                    self.on_reboot(self)
            elif now_s > self.time_s:
                self.time_s = now_s
        if kind == "GLOBAL_POSITION_INT":
            self._stream_seen_s[kind] = self.last_rx_wall_s
            x, y = self.area.to_north_east(msg.lat / 1e7, msg.lon / 1e7)
            self.pos_m, self.pos_t_s = (x, y, msg.relative_alt / 1000.0), boot_ms / 1000.0
            self.speed_h_mps = math.hypot(msg.vx, msg.vy) / 100.0
            self.climb_mps = -msg.vz / 100.0  # vz is down positive
            self.model.add(self.pos_t_s, self.power_model(self.speed_h_mps, self.climb_mps) if self.airborne else 0.0)
            if self.on_position is not None:
                self.on_position(self)
        elif kind == "SYS_STATUS":
            self._stream_seen_s[kind] = self.last_rx_wall_s
            if msg.voltage_battery not in (0, 65535) and msg.current_battery >= 0:
                self.power_w = msg.voltage_battery / 1000.0 * msg.current_battery / 100.0
                self.battery.add(self.time_s, self.power_w)
        elif kind == "EXTENDED_SYS_STATE":
            self.landed_state = msg.landed_state
