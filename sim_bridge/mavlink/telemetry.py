"""Messages out of a simulated vehicle: each message's encoding from the vehicle's state, and the streams.

Default stream intervals come from the scenario's ``vehicle.*_interval_s`` (SPEC.md); SET_MESSAGE_INTERVAL changes
them per vehicle. Each stream keeps its own phase on its interval's grid; a clock that jumps (speed-up) sends no
burst. What is reported that the physics does not model (GPS quality, cell count, firmware) comes from the
scenario too.
"""

from __future__ import annotations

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


@dataclass
class Stream:
    interval_s: float
    next_s: float = 0.0


class Telemetry:
    """The messages of one vehicle: encoders by name, and the streams with their intervals."""

    def __init__(self, copter: ReportedState):
        self.copter = copter
        v = copter.scenario.vehicle
        self.default_intervals_s = {name: float(getattr(v, key)) for name, key in _STREAM_KEYS.items()}
        self.streams = {name: Stream(interval) for name, interval in self.default_intervals_s.items()}
        major, minor, patch = (int(x) for x in v.firmware_version.split("."))
        self.flight_sw_version = (major << 24) | (minor << 16) | (patch << 8) | mavlink.FIRMWARE_VERSION_TYPE_OFFICIAL
        self._encoders: dict[str, Callable[[mavlink.MAVLink, float], Any]] = {
            "HEARTBEAT": self.heartbeat, "GLOBAL_POSITION_INT": self._global_position, "LOCAL_POSITION_NED":
            self._local_position, "ATTITUDE": self._attitude, "VFR_HUD": self._vfr_hud, "SYS_STATUS": self._sys_status,
            "BATTERY_STATUS": self._battery_status, "GPS_RAW_INT": self._gps_raw, "EXTENDED_SYS_STATE":
            self._extended_sys_state, "HOME_POSITION": self._home_position, "GPS_GLOBAL_ORIGIN": self._origin,
            "AUTOPILOT_VERSION": self._autopilot_version, "NAMED_VALUE_INT": self._served,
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

    def due(self, mav: mavlink.MAVLink, now_s: float) -> list[Any]:
        """Messages whose stream interval has come (each stream keeps its own phase), then the STATUSTEXT events."""
        out = []
        for name, stream in self.streams.items():
            if now_s + 1e-9 >= stream.next_s:
                out.append(self._encoders[name](mav, now_s))
                # Next slot on the stream's grid; if the clock jumped (speed-up), do not send a burst.
                stream.next_s = max(stream.next_s + stream.interval_s, now_s + 0.5 * stream.interval_s)
        events = self.copter.events
        while events:
            severity, text = events.pop(0)
            out.append(mav.statustext_encode(severity, text.encode()))
        return out

    def one_message(self, msg_id: int, mav: mavlink.MAVLink, now_s: float) -> Any | None:
        name = NAME_OF_ID.get(msg_id)
        return None if name is None else self._encoders[name](mav, now_s)

    # -- encoders --------------------------------------------------------------------------------------------
    @staticmethod
    def _t_ms(now_s: float) -> int:
        return int(round(now_s * 1000)) & 0xFFFFFFFF  # round: a step's messages carry its time exactly

    def _heading_cdeg(self) -> int:
        return int(math.degrees(self.copter.yaw_rad) % 360 * 100)

    def _current_ca(self) -> int:
        c = self.copter
        return int(round(100 * c.power_w / c.battery.nominal_voltage_v))

    def _remaining_pct(self) -> int:
        c = self.copter
        return int(round(100 * c.battery.remaining_fraction(c.battery_j)))

    def heartbeat(self, mav: mavlink.MAVLink, now_s: float = 0.0) -> Any:
        c = self.copter
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        if c.mode in CopterMode.GUIDED_FLAG:
            base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        if c.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        status = mavlink.MAV_STATE_ACTIVE if c.armed else mavlink.MAV_STATE_STANDBY
        if c.flight_over:
            status = mavlink.MAV_STATE_EMERGENCY
        return mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, base, c.mode,
                                    status)

    def _global_position(self, mav: mavlink.MAVLink, now_s: float) -> Any:
        c = self.copter
        lat, lon, amsl = c.to_global(c.pos_m)
        vx, vy, vh = (float(v) for v in c.vel_mps)
        return mav.global_position_int_encode(self._t_ms(now_s), int(lat * 1e7), int(lon * 1e7), int(amsl * 1000),
                                              int(float(c.pos_m[2]) * 1000), int(vx * 100), int(vy * 100),
                                              int(-vh * 100), self._heading_cdeg())

    def _local_position(self, mav: mavlink.MAVLink, now_s: float) -> Any:
        c = self.copter
        x, y, h = (float(v) for v in c.pos_m)
        vx, vy, vh = (float(v) for v in c.vel_mps)
        return mav.local_position_ned_encode(self._t_ms(now_s), x, y, -h, vx, vy, -vh)

    def _attitude(self, mav: mavlink.MAVLink, now_s: float) -> Any:
        yaw = math.remainder(self.copter.yaw_rad, 2 * math.pi)  # -pi..pi, as ArduPilot reports it
        return mav.attitude_encode(self._t_ms(now_s), 0.0, 0.0, yaw, 0.0, 0.0, 0.0)

    def _vfr_hud(self, mav: mavlink.MAVLink, now_s: float) -> Any:
        c = self.copter
        ground_speed = math.hypot(c.vel_mps[0], c.vel_mps[1])
        throttle = min(100, int(100 * c.power_w / c.scenario.vehicle.full_throttle_power_w))
        return mav.vfr_hud_encode(ground_speed, ground_speed, self._heading_cdeg() // 100, throttle,
                                  c.to_global(c.pos_m)[2], float(c.vel_mps[2]))

    def _sys_status(self, mav: mavlink.MAVLink, now_s: float) -> Any:
        volts = self.copter.battery.nominal_voltage_v
        return mav.sys_status_encode(*sensor_bits(self.copter), 0, int(volts * 1000), self._current_ca(),
                                     self._remaining_pct(), 0, 0, 0, 0, 0, 0)

    def _battery_status(self, mav: mavlink.MAVLink, now_s: float) -> Any:
        c = self.copter
        b, cells = c.battery, c.scenario.vehicle.battery_cells
        per_cell = [int(b.nominal_voltage_v * 1000 / cells)] * min(cells, 10)
        voltages = per_cell + [65535] * (10 - len(per_cell))  # UINT16_MAX: no such cell
        energy_used_hj = int((b.capacity_j - c.battery_j) / 100)
        return mav.battery_status_encode(0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 32767,
                                         voltages, self._current_ca(), int(b.used_mah(c.battery_j)), energy_used_hj,
                                         self._remaining_pct())

    def _gps_raw(self, mav: mavlink.MAVLink, now_s: float) -> Any:
        c, v = self.copter, self.copter.scenario.vehicle
        lat, lon, amsl = c.to_global(c.pos_m)
        ground_speed = math.hypot(c.vel_mps[0], c.vel_mps[1])
        return mav.gps_raw_int_encode(int(now_s * 1e6), v.gps_fix_type, int(lat * 1e7), int(lon * 1e7),
                                      int(amsl * 1000), int(round(v.gps_hdop * 100)), int(round(v.gps_vdop * 100)),
                                      int(ground_speed * 100), self._heading_cdeg(), v.gps_satellites)

    def _extended_sys_state(self, mav: mavlink.MAVLink, now_s: float) -> Any:
        c = self.copter
        landed = mavlink.MAV_LANDED_STATE_IN_AIR if c.airborne else mavlink.MAV_LANDED_STATE_ON_GROUND
        if c.airborne and c.mode == CopterMode.LAND:
            landed = mavlink.MAV_LANDED_STATE_LANDING
        return mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_MC, landed)

    def _home_position(self, mav: mavlink.MAVLink, now_s: float) -> Any:
        c = self.copter
        home = np.array([c.home_xy_m[0], c.home_xy_m[1], 0.0])
        lat, lon, amsl = c.to_global(home)
        return mav.home_position_encode(int(lat * 1e7), int(lon * 1e7), int(amsl * 1000), home[0], home[1], 0.0,
                                        [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(now_s * 1e6))

    def _origin(self, mav: mavlink.MAVLink, now_s: float) -> Any:
        """The local frame's origin, as ArduPilot tells its EKF origin: here the area's corner on the ground."""
        lat, lon, amsl = self.copter.to_global(np.zeros(3))
        return mav.gps_global_origin_encode(round(lat * 1e7), round(lon * 1e7), round(amsl * 1000), int(now_s * 1e6))

    def _autopilot_version(self, mav: mavlink.MAVLink, now_s: float) -> Any:
        return mav.autopilot_version_encode(CAPABILITIES, self.flight_sw_version, 0, 0, 0, [0] * 8, [0] * 8,
                                            [0] * 8, 0, 0, self.copter.sysid)

    def _served(self, mav: mavlink.MAVLink, now_s: float) -> Any:
        return mav.named_value_int_encode(self._t_ms(now_s), b"SERVED", int(self.copter.served_users))

    def step_messages(self, mav: mavlink.MAVLink, now_s: float, step: int) -> list[Any]:
        """A world step's messages, as the payload world sends them: NAMED_VALUE_INT ``STEP`` (the world's step
        index, which the agents compare on their bus), then ``SERVED``, which closes the step."""
        return [mav.named_value_int_encode(self._t_ms(now_s), b"STEP", int(step)), self._served(mav, now_s)]
