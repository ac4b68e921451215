"""Messages out of a simulated vehicle: each message's encoding from the vehicle's state, and the streams.

Default stream intervals come from the scenario's ``vehicle.*_interval_s`` (SPEC.md); SET_MESSAGE_INTERVAL changes
them per vehicle. Each stream keeps its own phase on its interval's grid; a clock that jumps (speed-up) sends no
burst. What is reported that the physics does not model (GPS quality, cell count, firmware) comes from the
scenario too.
"""

from __future__ import annotations

import functools
import inspect
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .modes import CopterMode
from .reported import ReportedState

__all__ = ["MESSAGE_IDS", "NAME_OF_ID", "Telemetry", "CAPABILITIES", "sensor_bits"]

# Stream -> the vehicle-section key of its default interval.
_STREAM_KEYS = {
    "HEARTBEAT": "heartbeat_interval_s",
    "GLOBAL_POSITION_INT": "position_interval_s",
    "LOCAL_POSITION_NED": "position_interval_s",
    "ATTITUDE": "attitude_interval_s",
    "VFR_HUD": "vfr_hud_interval_s",
    "SYS_STATUS": "sys_status_interval_s",
    "BATTERY_STATUS": "battery_status_interval_s",
    "GPS_RAW_INT": "gps_raw_interval_s",
    "EXTENDED_SYS_STATE": "extended_sys_state_interval_s",
}
_ON_REQUEST = ("HOME_POSITION", "GPS_GLOBAL_ORIGIN", "AUTOPILOT_VERSION", "NAMED_VALUE_INT")
MESSAGE_IDS = {name: getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in (*_STREAM_KEYS, *_ON_REQUEST)}
NAME_OF_ID = {v: k for k, v in MESSAGE_IDS.items()}

M = mavlink
# SYS_STATUS sensor bits, as ArduPilot Copter fills them (GCS::update_sensor_status_flags and Copter's own): these
# are present, enabled and healthy on this vehicle at all times ...
_ALWAYS = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL | M.MAV_SYS_STATUS_SENSOR_3D_MAG
           | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | M.MAV_SYS_STATUS_AHRS
           | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
           | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS)
# ... these healthy because they have not failed, present or not (ArduPilot sets health = "not failed"): logging
# (none here) and the geofence (present, as FENCE_TYPE has the altitude ceiling; not enabled: FENCE_ENABLE 0).
_NOT_FAILED = M.MAV_SYS_STATUS_LOGGING | M.MAV_SYS_STATUS_GEOFENCE
_POSITION_CONTROL = M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
_GPS_3D_FIX = 3


def sensor_bits(c: ReportedState) -> tuple[int, int, int]:
    """SYS_STATUS's (present, enabled, health) of vehicle ``c``, as ArduPilot Copter reports them with no fence
    enabled: GPS present with a fix, healthy with a 3D one; the battery unhealthy once its failsafe has started;
    altitude and position control enabled in the modes that hold them (not STABILIZE); the pre-arm check enabled while
    ARMING_CHECK enables any, healthy when armed or passing; no RC receiver, terrain, logging or optical flow."""
    gps_fix = c.scenario.vehicle.gps_fix_type
    gps = M.MAV_SYS_STATUS_SENSOR_GPS if gps_fix >= 1 else 0
    fence = M.MAV_SYS_STATUS_GEOFENCE if int(c.params["FENCE_TYPE"]) else 0
    prearm = M.MAV_SYS_STATUS_PREARM_CHECK
    present = _ALWAYS | gps | M.MAV_SYS_STATUS_SENSOR_BATTERY | _POSITION_CONTROL | fence | prearm
    enabled = _ALWAYS | gps | M.MAV_SYS_STATUS_SENSOR_BATTERY
    health = _ALWAYS | _NOT_FAILED
    if gps_fix >= _GPS_3D_FIX:
        health |= M.MAV_SYS_STATUS_SENSOR_GPS
    if c.battery_j > c.low_battery_j:
        health |= M.MAV_SYS_STATUS_SENSOR_BATTERY
    if c.mode != CopterMode.STABILIZE:
        enabled |= _POSITION_CONTROL
        health |= _POSITION_CONTROL
    if int(c.params["ARMING_CHECK"]):
        enabled |= prearm
        if c.armed or not c.prearm_failure():
            health |= prearm
    return present, enabled, health


# What this vehicle implements, so that clients pick messages it understands: MAVLink 2, parameters as floats,
# mission items in both encodings (flown as guided gotos with current = 2 or 3), COMMAND_INT, both position-target
# messages, MAVFTP (read-only: the packed parameter file, :mod:`.ftp`). Not SET_ATTITUDE_TARGET, terrain, fences or
# rally points.
CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_FTP
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT)


@dataclass(slots=True)
class Stream:
    interval_s: float
    next_s: float = 0.0


@dataclass(slots=True)
class Reading:
    """What one tick's messages report of the vehicle's motion, read once for all of them: every message of a tick
    reads the same state, so a value is the same computed once or per message (world frame: h up; heading 0 north,
    clockwise, in centidegrees as MAVLink's ``hdg``)."""

    now_s: float
    t_ms: int  # time_boot_ms
    x_m: float
    y_m: float
    h_m: float
    vx_mps: float
    vy_mps: float
    vh_mps: float
    lat_deg: float
    lon_deg: float
    amsl_m: float
    heading_cdeg: int
    ground_speed_mps: float


@functools.cache
def _required_fields(cls: type) -> int:
    return sum(p.default is p.empty for p in inspect.signature(cls.__init__).parameters.values()) - 1  # not self


def _blank(cls: type) -> Any:
    """A message of pymavlink class ``cls`` with 0 in every field its constructor needs (an encoder fills them; the
    extension fields keep the constructor's defaults, as ``*_encode`` leaves them). Only for a class whose
    constructor stores its arguments as given: NAMED_VALUE_INT and STATUSTEXT keep a raw copy of their strings."""
    return cls(*[0] * _required_fields(cls))


# The pymavlink class of each message a Telemetry encodes.
_CLASSES = {name: mavlink.mavlink_map[msg_id] for name, msg_id in MESSAGE_IDS.items()}
_STREAMED: dict[str, Any] = {}


def _streamed(name: str) -> Any:
    """The one message object of stream ``name`` for the process: each vehicle fills it and packs it before the
    next one does (the loop is single-threaded and never yields in between)."""
    msg = _STREAMED.get(name)
    if msg is None:
        msg = _STREAMED[name] = _blank(_CLASSES[name])
    return msg


class Telemetry:
    """The messages of one vehicle: encoders by name, and the streams with their intervals.

    An encoder fills a message of its pymavlink class, field by field, from the tick's :class:`Reading`. A stream's
    message is filled and packed at once in one object per message kind that every vehicle of the process takes
    in turn (:func:`_streamed`), and only its packet leaves :meth:`due`: building a message costs about what
    packing it does, and one object used by all stays in the processor's cache where an object per vehicle and
    stream (measured) loses in packing what it saves in building. A message asked for (:meth:`one_message`) is a
    new object."""

    def __init__(self, copter: ReportedState):
        self.copter = copter
        v = copter.scenario.vehicle
        self.default_intervals_s = {name: float(getattr(v, key)) for name, key in _STREAM_KEYS.items()}
        self.streams = {name: Stream(interval) for name, interval in self.default_intervals_s.items()}
        major, minor, patch = (int(x) for x in v.firmware_version.split("."))
        self.flight_sw_version = (major << 24) | (minor << 16) | (patch << 8) | mavlink.FIRMWARE_VERSION_TYPE_OFFICIAL
        per_cell = [int(copter.battery.nominal_voltage_v * 1000 / v.battery_cells)] * min(v.battery_cells, 10)
        self._cell_mv = per_cell + [65535] * (10 - len(per_cell))  # UINT16_MAX: no such cell
        self._encoders: dict[str, Callable[[Any, Reading], None]] = {  # (NAMED_VALUE_INT: _served)
            "HEARTBEAT": self._heartbeat, "GLOBAL_POSITION_INT": self._global_position, "LOCAL_POSITION_NED":
            self._local_position, "ATTITUDE": self._attitude, "VFR_HUD": self._vfr_hud, "SYS_STATUS": self._sys_status,
            "BATTERY_STATUS": self._battery_status, "GPS_RAW_INT": self._gps_raw, "EXTENDED_SYS_STATE":
            self._extended_sys_state, "HOME_POSITION": self._home_position, "GPS_GLOBAL_ORIGIN": self._origin,
            "AUTOPILOT_VERSION": self._autopilot_version,
        }

    # -- streams ---------------------------------------------------------------------------------------------
    def set_interval(self, msg_id: int, interval_us: float) -> tuple[int, str]:
        """SET_MESSAGE_INTERVAL: -1 stops the stream, 0 restores its default, > 0 sets it (at least 1 ms)."""
        name = NAME_OF_ID.get(msg_id)
        if name is None or name in ("AUTOPILOT_VERSION", "NAMED_VALUE_INT", "GPS_GLOBAL_ORIGIN"):
            return mavlink.MAV_RESULT_UNSUPPORTED, f"No stream for message {msg_id}"
        if interval_us == -1:
            self.streams.pop(name, None)
        elif interval_us == 0:
            default = self.default_intervals_s.get(name)
            if default is None:
                self.streams.pop(name, None)
            else:
                self.streams[name] = Stream(default)
        elif interval_us > 0:
            self.streams[name] = Stream(max(interval_us * 1e-6, 0.001))
        else:
            return mavlink.MAV_RESULT_DENIED, f"Bad interval {interval_us}"
        return mavlink.MAV_RESULT_ACCEPTED, ""

    def due(self, mav: mavlink.MAVLink, now_s: float, pack: Callable[[Any], bytes] | None) -> list[bytes]:
        """The packets (``pack`` of each message) of the messages whose stream interval has come (each stream keeps
        its own phase), then of the STATUSTEXT events. With ``pack`` None (nobody listens) the streams move on and
        the events go, unsent."""
        out = []
        reading = None
        soon_s = now_s + 1e-9
        for name, stream in self.streams.items():
            if soon_s >= stream.next_s:
                if pack is not None:
                    if reading is None:
                        reading = self.read(now_s)
                    msg = _streamed(name)
                    self._encoders[name](msg, reading)
                    out.append(pack(msg))
                # Next slot on the stream's grid; if the clock jumped (speed-up), do not send a burst.
                stream.next_s = max(stream.next_s + stream.interval_s, now_s + 0.5 * stream.interval_s)
        events = self.copter.events
        while events:
            severity, text = events.pop(0)
            if pack is not None:
                out.append(pack(mav.statustext_encode(severity, text.encode())))
        return out

    def one_message(self, msg_id: int, mav: mavlink.MAVLink, now_s: float) -> Any | None:
        name = NAME_OF_ID.get(msg_id)
        if name is None:
            return None
        if name == "NAMED_VALUE_INT":
            return self._served(mav, now_s)
        msg = _blank(_CLASSES[name])
        self._encoders[name](msg, self.read(now_s))
        return msg

    # -- encoders --------------------------------------------------------------------------------------------
    @staticmethod
    def _t_ms(now_s: float) -> int:
        return int(round(now_s * 1000)) & 0xFFFFFFFF  # round: a step's messages carry its time exactly

    def read(self, now_s: float) -> Reading:
        """The vehicle's motion as this tick's messages report it."""
        c = self.copter
        x, y, h = c.pos_m.tolist()
        vx, vy, vh = c.vel_mps.tolist()
        lat, lon, amsl = c.frame.xyh_to_global(x, y, h)
        return Reading(now_s, self._t_ms(now_s), x, y, h, vx, vy, vh, lat, lon, amsl,
                       int(math.degrees(c.yaw_rad) % 360 * 100), math.hypot(vx, vy))

    def _current_ca(self) -> int:
        c = self.copter
        return int(round(100 * c.power_w / c.battery.nominal_voltage_v))

    def _remaining_pct(self) -> int:
        c = self.copter
        return int(round(100 * c.battery.remaining_fraction(c.battery_j)))

    def _heartbeat(self, m: Any, r: Reading) -> None:
        c = self.copter
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        if c.mode in CopterMode.GUIDED_FLAG:
            base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        if c.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        status = mavlink.MAV_STATE_ACTIVE if c.armed else mavlink.MAV_STATE_STANDBY
        if c.flight_over:
            status = mavlink.MAV_STATE_EMERGENCY
        m.type, m.autopilot = mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        m.mavlink_version = 3  # as pymavlink's heartbeat_encode fills it
        m.base_mode, m.custom_mode, m.system_status = base, c.mode, status

    @staticmethod
    def _global_position(m: Any, r: Reading) -> None:
        m.time_boot_ms, m.lat, m.lon, m.alt = r.t_ms, int(r.lat_deg * 1e7), int(r.lon_deg * 1e7), int(r.amsl_m * 1000)
        m.relative_alt, m.hdg = int(r.h_m * 1000), r.heading_cdeg
        m.vx, m.vy, m.vz = int(r.vx_mps * 100), int(r.vy_mps * 100), int(-r.vh_mps * 100)

    @staticmethod
    def _local_position(m: Any, r: Reading) -> None:
        m.time_boot_ms, m.x, m.y, m.z, m.vx, m.vy, m.vz = r.t_ms, r.x_m, r.y_m, -r.h_m, r.vx_mps, r.vy_mps, -r.vh_mps

    def _attitude(self, m: Any, r: Reading) -> None:
        m.time_boot_ms, m.roll, m.pitch, m.rollspeed, m.pitchspeed, m.yawspeed = r.t_ms, 0.0, 0.0, 0.0, 0.0, 0.0
        m.yaw = math.remainder(self.copter.yaw_rad, 2 * math.pi)  # -pi..pi, as ArduPilot reports it

    def _vfr_hud(self, m: Any, r: Reading) -> None:
        c = self.copter
        m.airspeed = m.groundspeed = r.ground_speed_mps
        m.heading, m.alt, m.climb = r.heading_cdeg // 100, r.amsl_m, r.vh_mps
        m.throttle = min(100, int(100 * c.power_w / c.scenario.vehicle.full_throttle_power_w))

    def _sys_status(self, m: Any, r: Reading) -> None:
        bits = sensor_bits(self.copter)
        m.onboard_control_sensors_present, m.onboard_control_sensors_enabled, m.onboard_control_sensors_health = bits
        m.voltage_battery = int(self.copter.battery.nominal_voltage_v * 1000)
        m.current_battery, m.battery_remaining = self._current_ca(), self._remaining_pct()
        m.load = m.drop_rate_comm = m.errors_comm = m.errors_count1 = m.errors_count2 = m.errors_count3 = 0
        m.errors_count4 = 0

    def _battery_status(self, m: Any, r: Reading) -> None:
        c = self.copter
        b = c.battery
        m.id, m.battery_function, m.type = 0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO
        m.temperature, m.voltages = 32767, self._cell_mv  # INT16_MAX: no temperature
        m.current_battery, m.battery_remaining = self._current_ca(), self._remaining_pct()
        m.current_consumed, m.energy_consumed = int(b.used_mah(c.battery_j)), int((b.capacity_j - c.battery_j) / 100)

    def _gps_raw(self, m: Any, r: Reading) -> None:
        v = self.copter.scenario.vehicle
        m.time_usec, m.fix_type, m.satellites_visible = int(r.now_s * 1e6), v.gps_fix_type, v.gps_satellites
        m.lat, m.lon, m.alt = int(r.lat_deg * 1e7), int(r.lon_deg * 1e7), int(r.amsl_m * 1000)
        m.eph, m.epv = int(round(v.gps_hdop * 100)), int(round(v.gps_vdop * 100))
        m.vel, m.cog = int(r.ground_speed_mps * 100), r.heading_cdeg

    def _extended_sys_state(self, m: Any, r: Reading) -> None:
        c = self.copter
        landed = mavlink.MAV_LANDED_STATE_IN_AIR if c.airborne else mavlink.MAV_LANDED_STATE_ON_GROUND
        if c.airborne and c.mode == CopterMode.LAND:
            landed = mavlink.MAV_LANDED_STATE_LANDING
        m.vtol_state, m.landed_state = mavlink.MAV_VTOL_STATE_MC, landed

    def _home_position(self, m: Any, r: Reading) -> None:
        c = self.copter
        home = np.array([c.home_xy_m[0], c.home_xy_m[1], 0.0])
        lat, lon, amsl = c.to_global(home)
        m.latitude, m.longitude, m.altitude = int(lat * 1e7), int(lon * 1e7), int(amsl * 1000)
        m.x, m.y, m.z, m.q = home[0], home[1], 0.0, [1.0, 0.0, 0.0, 0.0]
        m.approach_x, m.approach_y, m.approach_z, m.time_usec = 0.0, 0.0, 0.0, int(r.now_s * 1e6)

    def _origin(self, m: Any, r: Reading) -> None:
        """The local frame's origin, as ArduPilot tells its EKF origin: here the area's corner on the ground."""
        lat, lon, amsl = self.copter.to_global(np.zeros(3))
        m.latitude, m.longitude, m.altitude = round(lat * 1e7), round(lon * 1e7), round(amsl * 1000)
        m.time_usec = int(r.now_s * 1e6)

    def _autopilot_version(self, m: Any, r: Reading) -> None:
        m.capabilities, m.flight_sw_version, m.uid = CAPABILITIES, self.flight_sw_version, self.copter.sysid
        m.middleware_sw_version = m.os_sw_version = m.board_version = m.vendor_id = m.product_id = 0
        m.flight_custom_version, m.middleware_custom_version, m.os_custom_version = [0] * 8, [0] * 8, [0] * 8

    def _served(self, mav: mavlink.MAVLink, now_s: float) -> Any:
        return mav.named_value_int_encode(self._t_ms(now_s), b"SERVED", int(self.copter.served_users))

    def step_messages(self, mav: mavlink.MAVLink, now_s: float, step: int) -> list[Any]:
        """A world step's messages, as the payload world sends them: NAMED_VALUE_INT ``STEP`` (the world's step
        index, which the agents compare on their bus), then ``SERVED``, which closes the step."""
        return [mav.named_value_int_encode(self._t_ms(now_s), b"STEP", int(step)), self._served(mav, now_s)]
