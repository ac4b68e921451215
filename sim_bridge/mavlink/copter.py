"""One simulated quadrotor that behaves like ArduPilot Copter where a MAVLink client can tell (SPEC.md).

Pure logic, no sockets: :meth:`SimCopter.handle` takes a decoded message and returns the replies for its sender;
:meth:`SimCopter.physics` moves the vehicle by one physics tick with the world's kinematics and energy model;
:meth:`SimCopter.telemetry` yields the messages whose stream interval has come. The transport
(:mod:`sim_bridge.mavlink.link`) and the clock (:mod:`sim_bridge.mavlink.fleet`) sit around it.

Frames: the world's local frame is x north, y east, h up from the area corner; MAVLink's LOCAL_NED has z down, so
``z = -h``. Home (the vehicle's start point on the ground) has the configured latitude/longitude offset by its
x, y; global and local positions are related by a flat-earth conversion, exact enough over 1 km.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_bridge.world import Kinematics, Scenario

__all__ = ["SimCopter", "CopterMode", "EARTH_RADIUS_M"]

EARTH_RADIUS_M = 6_378_137.0


class CopterMode:
    """ArduPilot Copter's custom_mode numbers for the modes this vehicle flies."""

    STABILIZE, AUTO, GUIDED, LOITER, RTL, LAND, BRAKE = 0, 3, 4, 5, 6, 9, 17
    NAMES = {0: "STABILIZE", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL", 9: "LAND", 17: "BRAKE"}
    SUPPORTED = {STABILIZE, GUIDED, LOITER, RTL, LAND, BRAKE}


# Telemetry streams and their default intervals in vehicle seconds (SPEC.md; ArduPilot's SRx_ defaults vary).
DEFAULT_INTERVALS_S = {
    "HEARTBEAT": 1.0,
    "GLOBAL_POSITION_INT": 0.1,
    "LOCAL_POSITION_NED": 0.1,
    "ATTITUDE": 0.1,
    "VFR_HUD": 0.25,
    "SYS_STATUS": 0.5,
    "BATTERY_STATUS": 0.5,
    "GPS_RAW_INT": 0.5,
    "EXTENDED_SYS_STATE": 1.0,
}
MESSAGE_IDS = {name: getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in
               (*DEFAULT_INTERVALS_S, "HOME_POSITION", "AUTOPILOT_VERSION", "NAMED_VALUE_INT")}
NAME_OF_ID = {v: k for k, v in MESSAGE_IDS.items()}

# type_mask bits: set bits name the fields to ignore (POSITION_TARGET_TYPEMASK).
_IGNORE_POSITION = 0b111
_IGNORE_VELOCITY = 0b111 << 3

SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
           | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
           | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY)


@dataclass
class Param:
    value: float
    type: int = mavlink.MAV_PARAM_TYPE_REAL32


def default_params(s: Scenario, sysid: int) -> dict[str, Param]:
    """A small real parameter table: what ground stations read first, and the limits this vehicle applies."""
    k, v = s.kinematics, s.vehicle
    i8, i32 = mavlink.MAV_PARAM_TYPE_INT8, mavlink.MAV_PARAM_TYPE_INT32
    return {
        "SYSID_THISMAV": Param(sysid, i32),
        "FRAME_CLASS": Param(1, i8),  # quad
        "WPNAV_SPEED": Param(100 * k.max_horizontal_speed_mps),  # cm/s, as ArduPilot
        "WPNAV_SPEED_UP": Param(100 * k.max_vertical_speed_mps),
        "WPNAV_SPEED_DN": Param(100 * k.max_vertical_speed_mps),
        "LAND_SPEED": Param(100 * k.landing_descent_rate_mps),
        "PILOT_TKOFF_ALT": Param(100 * s.uav.h_min_m),
        "RTL_ALT": Param(100 * v.rtl_altitude_m),
        "FS_GCS_TIMEOUT": Param(v.controller_timeout_s),
        "BATT_CAPACITY": Param(s.battery.capacity_mah, i32),
        "BATT_LOW_MAH": Param(s.battery.capacity_mah * v.low_battery_fraction, i32),
        "FENCE_ALT_MAX": Param(s.uav.h_max_m),
    }


@dataclass
class Stream:
    interval_s: float
    next_s: float = 0.0


@dataclass
class SimCopter:
    """State and behaviour of vehicle ``index`` of the fleet (system id ``sysid``, component 1)."""

    sysid: int
    index: int
    scenario: Scenario
    kinematics: Kinematics
    home_xy_m: np.ndarray
    pos_m: np.ndarray = field(init=False)  # x north, y east, h up (world frame)
    vel_mps: np.ndarray = field(init=False)
    mode: int = CopterMode.STABILIZE
    armed: bool = False
    airborne: bool = False
    battery_j: float = 0.0
    energy_step_j: float = 0.0  # energy spent since the last world step
    power_w: float = 0.0  # mean power of the last physics tick
    target_m: np.ndarray | None = None
    vertical_limit_mps: float | None = None
    served_users: int = 0
    flight_over: bool = False
    taking_off: bool = False
    pending_target_m: np.ndarray | None = None
    last_controller_s: float = -math.inf
    targets_accepted: int = 0  # position and velocity targets taken since boot (the lockstep clock watches it)
    target_since_takeoff: bool = False  # a controller has taken over this flight (episode start, failsafe)
    velocity_cmd_mps: np.ndarray | None = None  # a velocity-only target being flown (world frame, h up) ...
    velocity_until_s: float = -math.inf  # ... until this vehicle time unless renewed
    events: list[tuple[int, str]] = field(default_factory=list)  # STATUSTEXT to send: (severity, text)
    streams: dict[str, Stream] = field(init=False)
    params: dict[str, Param] = field(init=False)

    def __post_init__(self) -> None:
        self.pos_m = np.array([self.home_xy_m[0], self.home_xy_m[1], 0.0])
        self.vel_mps = np.zeros(3)
        self.battery_j = self.scenario.battery.capacity_j
        self.streams = {name: Stream(interval) for name, interval in DEFAULT_INTERVALS_S.items()}
        self.params = default_params(self.scenario, self.sysid)
        u = self.scenario.uav
        self.bounds_lo_m = np.array([u.x_min_m, u.y_min_m, u.h_min_m])
        self.bounds_hi_m = np.array([u.x_max_m, u.y_max_m, u.h_max_m])
        v = self.scenario.vehicle
        self._lat0, self._lon0 = math.radians(v.home_lat_deg), math.radians(v.home_lon_deg)

    # -- frames ----------------------------------------------------------------------------------------------
    def to_global(self, pos_m: np.ndarray) -> tuple[float, float, float]:
        """(lat deg, lon deg, AMSL m) of a world-frame position (flat earth around the area corner)."""
        lat = self._lat0 + pos_m[0] / EARTH_RADIUS_M
        lon = self._lon0 + pos_m[1] / (EARTH_RADIUS_M * math.cos(self._lat0))
        return math.degrees(lat), math.degrees(lon), self.scenario.vehicle.home_amsl_m + pos_m[2]

    def from_global(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        x = (math.radians(lat_deg) - self._lat0) * EARTH_RADIUS_M
        y = (math.radians(lon_deg) - self._lon0) * EARTH_RADIUS_M * math.cos(self._lat0)
        return x, y

    # -- mode logic ------------------------------------------------------------------------------------------
    def say(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> None:
        self.events.append((severity, text[:50]))

    def set_mode(self, mode: int, reason: str = "") -> tuple[bool, str]:
        if mode not in CopterMode.SUPPORTED:
            return False, f"Mode {mode} not supported"
        if self.flight_over:
            return False, "Battery empty: flight over"
        if mode == CopterMode.RTL and not self.airborne:  # (LAND, BRAKE, LOITER are allowed on the ground)
            return False, "RTL needs the vehicle airborne"
        self.taking_off, self.pending_target_m, self.velocity_cmd_mps = False, None, None
        if mode != self.mode:
            self.mode = mode
            self.say(f"{CopterMode.NAMES[mode]}{' (' + reason + ')' if reason else ''}")
        self.vertical_limit_mps = None
        if mode in (CopterMode.GUIDED, CopterMode.LOITER, CopterMode.BRAKE):
            self.target_m = self.pos_m.copy() if self.airborne else None
        elif mode == CopterMode.RTL:
            alt = max(self.pos_m[2], self.scenario.vehicle.rtl_altitude_m)
            self.target_m = np.array([self.home_xy_m[0], self.home_xy_m[1], alt])
        elif mode == CopterMode.LAND:
            self._start_landing()
        return True, ""

    def _start_landing(self) -> None:
        self.target_m = np.array([self.pos_m[0], self.pos_m[1], 0.0])
        self.vertical_limit_mps = self.scenario.kinematics.landing_descent_rate_mps

    def arm(self, arm: bool, force: bool = False) -> tuple[bool, str]:
        if not arm:
            if self.airborne and not force:
                return False, "Disarm refused: vehicle is flying"
            if self.armed:
                self.armed = False
                self._controller_released()
                self.say("Disarmed")
            return True, ""
        if self.armed:
            return True, ""
        if self.flight_over:
            return False, "Arm: battery empty"
        if self.mode not in (CopterMode.GUIDED, CopterMode.LOITER, CopterMode.STABILIZE):
            return False, f"Arm: mode {CopterMode.NAMES.get(self.mode, self.mode)} not armable"
        if self.battery_j <= self.scenario.vehicle.low_battery_fraction * self.scenario.battery.capacity_j:
            return False, "Arm: battery low"
        self.armed = True
        self.say("Arming motors")
        return True, ""

    def takeoff(self, alt_m: float) -> tuple[bool, str]:
        if self.mode != CopterMode.GUIDED:
            return False, "Takeoff: switch to GUIDED first"
        if not self.armed:
            return False, "Takeoff: arm first"
        if self.airborne:
            return False, "Takeoff: already flying"
        alt = float(min(max(alt_m, 1.0), self.bounds_hi_m[2]))
        self._controller_released()  # a new flight: the last one's controller has not taken this one over yet
        self.airborne = True
        self.taking_off = True
        self.target_m = np.array([self.pos_m[0], self.pos_m[1], alt])
        self.vertical_limit_mps = self.scenario.kinematics.takeoff_climb_rate_mps
        self.say(f"Takeoff to {alt:.0f} m")
        return True, ""

    def _controller_released(self) -> None:
        """Landed, disarmed or taking off anew: no controller's old timestamp may trigger the failsafe later."""
        self.last_controller_s = -math.inf
        self.target_since_takeoff = False
        self.velocity_cmd_mps = None

    def _take_control(self, now_s: float) -> None:
        self.last_controller_s = now_s
        self.targets_accepted += 1
        self.target_since_takeoff = True

    def set_position_target(self, target_m: np.ndarray, now_s: float) -> tuple[bool, str]:
        """A guided target (world frame); clamped to the UAV bounds and reported when it had to be."""
        if self.mode != CopterMode.GUIDED or not self.armed or not self.airborne:
            return False, "Position target ignored: needs GUIDED, armed and airborne"
        if not np.all(np.isfinite(target_m)):
            return False, "Position target ignored: not finite"
        clamped = np.minimum(np.maximum(target_m, self.bounds_lo_m), self.bounds_hi_m)
        if not np.array_equal(clamped, target_m):
            self.say("Target clamped to bounds", mavlink.MAV_SEVERITY_WARNING)
        self._take_control(now_s)
        self.velocity_cmd_mps = None
        if self.taking_off:  # as ArduPilot: the take-off completes first, then the vehicle goes to the target
            self.pending_target_m = clamped
            return True, ""
        self.target_m = clamped
        self.vertical_limit_mps = None
        return True, ""

    def set_velocity_target(self, vel_mps: np.ndarray, now_s: float) -> tuple[bool, str]:
        """A velocity-only guided target (world frame, h up), flown for ``vehicle.velocity_timeout_s``."""
        if self.mode != CopterMode.GUIDED or not self.armed or not self.airborne:
            return False, "Velocity target ignored: needs GUIDED, armed and airborne"
        if self.taking_off:
            return False, "Velocity target ignored: taking off"
        if not np.all(np.isfinite(vel_mps)):
            return False, "Velocity target ignored: not finite"
        self._take_control(now_s)
        self.velocity_cmd_mps = np.array(vel_mps, dtype=float)
        self.velocity_until_s = now_s + self.scenario.vehicle.velocity_timeout_s
        self.pending_target_m = None
        return True, ""

    # -- physics ---------------------------------------------------------------------------------------------
    def physics(self, dt_s: float, now_s: float) -> None:
        """Advance by one physics tick: fly towards the target, pay energy, apply failsafes."""
        if self.velocity_cmd_mps is not None and now_s > self.velocity_until_s + 1e-9:
            self.velocity_cmd_mps = None  # no new velocity command: hold here, as ArduPilot's GUIDED does
            self.target_m = self.pos_m.copy()
        if not (self.armed and self.airborne) or (self.target_m is None and self.velocity_cmd_mps is None):
            self.power_w = 0.0
            self.vel_mps[:] = 0.0
            return
        if self.velocity_cmd_mps is not None:
            pos, vel, energy = self.kinematics.advance_velocity(self.pos_m, self.vel_mps, self.velocity_cmd_mps,
                                                                dt_s, self.bounds_lo_m, self.bounds_hi_m)
            self.target_m = pos  # where it holds if the mode changes under it
        else:
            pos, vel, energy = self.kinematics.advance(self.pos_m, self.vel_mps, self.target_m, dt_s,
                                                       self.vertical_limit_mps)
        energy = float(min(energy, self.battery_j))
        self.pos_m, self.vel_mps = pos, vel
        self.battery_j -= energy
        self.energy_step_j += energy
        self.power_w = energy / dt_s
        if self.taking_off and np.allclose(self.pos_m, self.target_m, atol=1e-6):
            self.taking_off = False  # take-off finished: normal limits, and any target that came meanwhile
            self.vertical_limit_mps = None
            if self.pending_target_m is not None:
                self.target_m, self.pending_target_m = self.pending_target_m, None
        self._after_motion(now_s)

    def _after_motion(self, now_s: float) -> None:
        v, cap = self.scenario.vehicle, self.scenario.battery.capacity_j
        if self.battery_j <= 0.0:
            self.flight_over, self.armed, self.airborne = True, False, False
            self.pos_m[2] = 0.0
            self.vel_mps[:] = 0.0
            self.say("Battery empty: flight over", mavlink.MAV_SEVERITY_CRITICAL)
            return
        if self.mode == CopterMode.LAND and self.pos_m[2] <= 1e-6:
            self.airborne = False
            self.armed = False
            self._controller_released()
            self.say("Landed, disarmed")
            return
        if self.mode == CopterMode.RTL and np.allclose(self.pos_m, self.target_m, atol=1e-3):
            self.mode = CopterMode.LAND
            self.say("RTL: home reached, LAND")
            self._start_landing()
            return
        low = self.battery_j <= v.low_battery_fraction * cap
        if low and self.mode not in (CopterMode.RTL, CopterMode.LAND):
            self.say("Battery low: RTL", mavlink.MAV_SEVERITY_WARNING)
            self.set_mode(CopterMode.RTL, "battery failsafe")
            return
        # The failsafe guards a controller that took this flight over (a target since take-off), not one that
        # flew an earlier flight, nor a client still waiting for the climb to end.
        if (self.mode == CopterMode.GUIDED and self.target_since_takeoff
                and now_s - self.last_controller_s > v.controller_timeout_s):
            if math.isfinite(self.last_controller_s):
                action = {"brake": CopterMode.BRAKE, "rtl": CopterMode.RTL, "land": CopterMode.LAND}
                self.say("Controller lost: failsafe", mavlink.MAV_SEVERITY_WARNING)
                self.set_mode(action[v.controller_failsafe], "controller failsafe")
                self.last_controller_s = -math.inf

    # -- messages in -----------------------------------------------------------------------------------------
    def handle(self, msg: Any, mav: mavlink.MAVLink, now_s: float) -> list[Any]:
        """Replies to one message from a client (already checked to be for this system)."""
        kind = msg.get_type()
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            return self._command(msg, mav, now_s)
        if kind == "SET_MODE":  # ArduPilot acknowledges it with the message id in the command field
            ok, why = self.set_mode(int(msg.custom_mode))
            if not ok:
                self.say(why, mavlink.MAV_SEVERITY_WARNING)
            result = mavlink.MAV_RESULT_ACCEPTED if ok else mavlink.MAV_RESULT_FAILED
            return [mav.command_ack_encode(mavlink.MAVLINK_MSG_ID_SET_MODE, result, 0, 0, msg.get_srcSystem(),
                                           msg.get_srcComponent())]
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            return self._local_target(msg, now_s)
        if kind == "SET_POSITION_TARGET_GLOBAL_INT":
            return self._global_target(msg, now_s)
        if kind == "PARAM_REQUEST_LIST":
            return [self._param_value(name, i, mav) for i, name in enumerate(self.params)]
        if kind == "PARAM_REQUEST_READ":
            return self._param_read(msg, mav)
        if kind == "PARAM_SET":
            return self._param_set(msg, mav)
        if kind == "MISSION_REQUEST_LIST":
            return [mav.mission_count_encode(msg.get_srcSystem(), msg.get_srcComponent(), 0,
                                             getattr(msg, "mission_type", 0))]
        if kind == "FILE_TRANSFER_PROTOCOL":
            return [self._ftp_nak(msg, mav)]
        if kind == "REQUEST_DATA_STREAM":
            return []  # the old stream protocol: accepted and ignored, as rates follow SET_MESSAGE_INTERVAL
        return []

    def _command(self, msg: Any, mav: mavlink.MAVLink, now_s: float) -> list[Any]:
        cmd = int(msg.command)
        p = [msg.param1, msg.param2, msg.param3, msg.param4]
        if msg.get_type() == "COMMAND_LONG":
            p += [msg.param5, msg.param6, msg.param7]
        else:
            p += [msg.x, msg.y, msg.z]
        result, why, extra = mavlink.MAV_RESULT_ACCEPTED, "", []
        c = mavlink
        # Parameters that are read as numbers must be numbers: NaN or infinity is refused, never flown.
        needed = {c.MAV_CMD_COMPONENT_ARM_DISARM: (0, 1), c.MAV_CMD_DO_SET_MODE: (1,), c.MAV_CMD_NAV_TAKEOFF: (6,),
                  c.MAV_CMD_SET_MESSAGE_INTERVAL: (0, 1), c.MAV_CMD_REQUEST_MESSAGE: (0,)}.get(cmd, ())
        if any(not math.isfinite(p[i]) for i in needed):
            result, why = c.MAV_RESULT_DENIED, f"Command {cmd}: parameter not a finite number"
        elif cmd == c.MAV_CMD_COMPONENT_ARM_DISARM:
            ok, why = self.arm(p[0] >= 0.5, force=abs(p[1] - 21196) < 0.5)
            result = c.MAV_RESULT_ACCEPTED if ok else c.MAV_RESULT_FAILED
        elif cmd == c.MAV_CMD_DO_SET_MODE:
            ok, why = self.set_mode(int(p[1]))
            result = c.MAV_RESULT_ACCEPTED if ok else c.MAV_RESULT_FAILED
        elif cmd == c.MAV_CMD_NAV_TAKEOFF:
            ok, why = self.takeoff(float(p[6]))
            result = c.MAV_RESULT_ACCEPTED if ok else c.MAV_RESULT_FAILED
        elif cmd == c.MAV_CMD_NAV_LAND:
            ok, why = self.set_mode(CopterMode.LAND)
            result = c.MAV_RESULT_ACCEPTED if ok else c.MAV_RESULT_FAILED
        elif cmd == c.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            ok, why = self.set_mode(CopterMode.RTL)
            result = c.MAV_RESULT_ACCEPTED if ok else c.MAV_RESULT_FAILED
        elif cmd == c.MAV_CMD_SET_MESSAGE_INTERVAL:
            result, why = self._set_interval(int(p[0]), float(p[1]))
        elif cmd == c.MAV_CMD_REQUEST_MESSAGE:
            reply = self.one_message(int(p[0]), mav, now_s)
            if reply is None:
                result, why = c.MAV_RESULT_UNSUPPORTED, f"Message {int(p[0])} not available"
            else:
                extra = [reply]
        elif cmd == c.MAV_CMD_GET_HOME_POSITION:
            extra = [self.one_message(c.MAVLINK_MSG_ID_HOME_POSITION, mav, now_s)]
        elif cmd == c.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            extra = [self.one_message(c.MAVLINK_MSG_ID_AUTOPILOT_VERSION, mav, now_s)]
        elif cmd == c.MAV_CMD_DO_REPOSITION:
            result, why = self._reposition(p, msg, now_s)
        else:
            result, why = c.MAV_RESULT_UNSUPPORTED, ""
        if why:
            self.say(why, mavlink.MAV_SEVERITY_WARNING)
        ack = mav.command_ack_encode(cmd, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())
        return [ack, *extra]

    def _reposition(self, p: list[float], msg: Any, now_s: float) -> tuple[int, str]:
        if self.mode != CopterMode.GUIDED:
            self.set_mode(CopterMode.GUIDED)
        lat, lon = (p[4] / 1e7, p[5] / 1e7) if msg.get_type() == "COMMAND_INT" else (p[4], p[5])
        x, y = self.from_global(lat, lon) if (lat or lon) else (self.pos_m[0], self.pos_m[1])
        h = p[6] - self.scenario.vehicle.home_amsl_m if math.isfinite(p[6]) else self.pos_m[2]
        ok, why = self.set_position_target(np.array([x, y, h]), now_s)
        return (mavlink.MAV_RESULT_ACCEPTED if ok else mavlink.MAV_RESULT_FAILED), why

    def _local_target(self, msg: Any, now_s: float) -> list[Any]:
        mask = int(msg.type_mask)
        if mask & _IGNORE_POSITION == _IGNORE_POSITION:
            if mask & _IGNORE_VELOCITY != _IGNORE_VELOCITY:  # velocity-only: fly it (LOCAL_NED and LOCAL_OFFSET)
                ok, why = self.set_velocity_target(np.array([msg.vx, msg.vy, -msg.vz], dtype=float), now_s)
                if not ok:
                    self.say(why, mavlink.MAV_SEVERITY_WARNING)
            return []
        ned = np.array([msg.x, msg.y, msg.z], dtype=float)
        if msg.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED:
            target = np.array([ned[0], ned[1], -ned[2]])
        elif msg.coordinate_frame in (mavlink.MAV_FRAME_LOCAL_OFFSET_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED):
            target = self.pos_m + np.array([ned[0], ned[1], -ned[2]])
        else:
            self.say(f"Frame {msg.coordinate_frame} not supported", mavlink.MAV_SEVERITY_WARNING)
            return []
        ok, why = self.set_position_target(target, now_s)
        if not ok:
            self.say(why, mavlink.MAV_SEVERITY_WARNING)
        return []

    def _global_target(self, msg: Any, now_s: float) -> list[Any]:
        if int(msg.type_mask) & _IGNORE_POSITION == _IGNORE_POSITION:
            return []
        x, y = self.from_global(msg.lat_int / 1e7, msg.lon_int / 1e7)
        frame = msg.coordinate_frame
        if frame in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                     mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT):
            h = float(msg.alt)
        else:
            h = float(msg.alt) - self.scenario.vehicle.home_amsl_m
        ok, why = self.set_position_target(np.array([x, y, h]), now_s)
        if not ok:
            self.say(why, mavlink.MAV_SEVERITY_WARNING)
        return []

    def _set_interval(self, msg_id: int, interval_us: float) -> tuple[int, str]:
        name = NAME_OF_ID.get(msg_id)
        if name is None or name in ("AUTOPILOT_VERSION", "NAMED_VALUE_INT"):
            return mavlink.MAV_RESULT_UNSUPPORTED, f"No stream for message {msg_id}"
        if interval_us == -1:
            self.streams.pop(name, None)
        elif interval_us == 0:
            default = DEFAULT_INTERVALS_S.get(name)
            if default is None:
                self.streams.pop(name, None)
            else:
                self.streams[name] = Stream(default)
        elif interval_us > 0:
            self.streams[name] = Stream(max(interval_us * 1e-6, 0.001))
        else:
            return mavlink.MAV_RESULT_DENIED, f"Bad interval {interval_us}"
        return mavlink.MAV_RESULT_ACCEPTED, ""

    def _param_value(self, name: str, index: int, mav: mavlink.MAVLink) -> Any:
        p = self.params[name]
        return mav.param_value_encode(name.encode(), float(p.value), p.type, len(self.params), index)

    def _param_read(self, msg: Any, mav: mavlink.MAVLink) -> list[Any]:
        names = list(self.params)
        name = _param_name(msg.param_id)
        if msg.param_index >= 0:
            if msg.param_index >= len(names):
                return []
            name = names[msg.param_index]
        if name not in self.params:
            return []
        return [self._param_value(name, names.index(name), mav)]

    def _param_set(self, msg: Any, mav: mavlink.MAVLink) -> list[Any]:
        name = _param_name(msg.param_id)
        if name not in self.params or not math.isfinite(msg.param_value):
            return []
        if name == "SYSID_THISMAV":  # changing identity under the fleet would break the port layout
            self.say("SYSID_THISMAV is read-only here", mavlink.MAV_SEVERITY_WARNING)
        else:
            self.params[name].value = float(msg.param_value)
        return [self._param_value(name, list(self.params).index(name), mav)]

    def _ftp_nak(self, msg: Any, mav: mavlink.MAVLink) -> Any:
        request = bytes(msg.payload)
        seq = int.from_bytes(request[0:2], "little") if len(request) >= 2 else 0
        opcode = request[3] if len(request) >= 4 else 0
        payload = bytearray(251)
        payload[0:2] = ((seq + 1) % 65536).to_bytes(2, "little")
        payload[3] = 129  # NAK
        payload[4] = 1  # size of data
        payload[5] = opcode  # req_opcode
        payload[12] = 10  # error: FileNotFound (clients then fall back to the parameter protocol)
        return mav.file_transfer_protocol_encode(0, msg.get_srcSystem(), msg.get_srcComponent(), list(payload))

    # -- messages out ----------------------------------------------------------------------------------------
    def heartbeat(self, mav: mavlink.MAVLink) -> Any:
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.mode in (CopterMode.GUIDED, CopterMode.RTL, CopterMode.LAND, CopterMode.LOITER, CopterMode.BRAKE):
            base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        status = mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
        if self.flight_over:
            status = mavlink.MAV_STATE_EMERGENCY
        return mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, base,
                                    self.mode, status)

    def one_message(self, msg_id: int, mav: mavlink.MAVLink, now_s: float) -> Any | None:
        name = NAME_OF_ID.get(msg_id)
        if name is None:
            return None
        return self._encode(name, mav, now_s)

    def _encode(self, name: str, mav: mavlink.MAVLink, now_s: float) -> Any:
        t_ms = int(round(now_s * 1000)) & 0xFFFFFFFF  # round: a step's messages carry its time exactly
        x, y, h = (float(v) for v in self.pos_m)
        vx, vy, vh = (float(v) for v in self.vel_mps)
        ground_speed = math.hypot(vx, vy)
        heading_rad = math.atan2(vy, vx) if ground_speed > 0.1 else 0.0
        cap = self.scenario.battery.capacity_j
        remaining = int(round(100 * max(0.0, self.battery_j) / cap))
        volts = self.scenario.battery.nominal_voltage_v
        current_ca = int(round(100 * self.power_w / volts))
        if name == "HEARTBEAT":
            return self.heartbeat(mav)
        if name == "GLOBAL_POSITION_INT":
            lat, lon, amsl = self.to_global(self.pos_m)
            hdg = int(math.degrees(heading_rad) % 360 * 100)
            return mav.global_position_int_encode(t_ms, int(lat * 1e7), int(lon * 1e7), int(amsl * 1000),
                                                  int(h * 1000), int(vx * 100), int(vy * 100), int(-vh * 100), hdg)
        if name == "LOCAL_POSITION_NED":
            return mav.local_position_ned_encode(t_ms, x, y, -h, vx, vy, -vh)
        if name == "ATTITUDE":
            return mav.attitude_encode(t_ms, 0.0, 0.0, heading_rad, 0.0, 0.0, 0.0)
        if name == "VFR_HUD":
            throttle = min(100, int(100 * self.power_w / 400.0))
            return mav.vfr_hud_encode(ground_speed, ground_speed, int(math.degrees(heading_rad) % 360), throttle,
                                      self.to_global(self.pos_m)[2], vh)
        if name == "SYS_STATUS":
            return mav.sys_status_encode(SENSORS, SENSORS, SENSORS, 0, int(volts * 1000), current_ca, remaining,
                                         0, 0, 0, 0, 0, 0)
        if name == "BATTERY_STATUS":
            used_mah = int((cap - self.battery_j) / (volts * 3.6))
            cells = [int(volts * 1000 / 6)] * 6 + [65535] * 4
            return mav.battery_status_encode(0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO,
                                             32767, cells, current_ca, used_mah, int((cap - self.battery_j) / 100),
                                             remaining)
        if name == "GPS_RAW_INT":
            lat, lon, amsl = self.to_global(self.pos_m)
            return mav.gps_raw_int_encode(int(now_s * 1e6), 3, int(lat * 1e7), int(lon * 1e7), int(amsl * 1000),
                                          80, 120, int(ground_speed * 100), int(math.degrees(heading_rad) % 360 * 100),
                                          12)
        if name == "EXTENDED_SYS_STATE":
            landed = mavlink.MAV_LANDED_STATE_IN_AIR if self.airborne else mavlink.MAV_LANDED_STATE_ON_GROUND
            if self.airborne and self.mode == CopterMode.LAND:
                landed = mavlink.MAV_LANDED_STATE_LANDING
            return mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_MC, landed)
        if name == "HOME_POSITION":
            home = np.array([self.home_xy_m[0], self.home_xy_m[1], 0.0])
            lat, lon, amsl = self.to_global(home)
            return mav.home_position_encode(int(lat * 1e7), int(lon * 1e7), int(amsl * 1000), home[0], home[1], 0.0,
                                            [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(now_s * 1e6))
        if name == "AUTOPILOT_VERSION":
            caps = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
                    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                    | mavlink.MAV_PROTOCOL_CAPABILITY_FTP)
            version = (4 << 24) | (5 << 16) | (0 << 8) | 255  # reports Copter 4.5.0 official
            return mav.autopilot_version_encode(caps, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
                                                self.sysid)
        if name == "NAMED_VALUE_INT":
            return mav.named_value_int_encode(t_ms, b"SERVED", int(self.served_users))
        raise KeyError(name)

    def telemetry(self, mav: mavlink.MAVLink, now_s: float) -> list[Any]:
        """Messages whose stream interval has come (each stream keeps its own phase)."""
        out = []
        for name, stream in self.streams.items():
            if now_s + 1e-9 >= stream.next_s:
                out.append(self._encode(name, mav, now_s))
                # Next slot on the stream's grid; if the clock jumped (speed-up), do not send a burst.
                stream.next_s = max(stream.next_s + stream.interval_s, now_s + 0.5 * stream.interval_s)
        while self.events:
            severity, text = self.events.pop(0)
            out.append(mav.statustext_encode(severity, text.encode()))
        return out


def _param_name(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]
