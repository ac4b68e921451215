"""One simulated quadrotor that behaves like ArduPilot Copter where a MAVLink client can tell (README, docs/model.md).

Pure logic, no sockets. This module is the vehicle's state, its mode machine and its flight (physics and
failsafes); around it, one module per idea: :mod:`.handlers` (messages in, dispatched by type),
:mod:`.commands` (COMMAND_LONG/INT, by a table), :mod:`.params` (the parameter table the flight reads),
:mod:`.ftp` (MAVFTP: the packed parameter download),
:mod:`.telemetry` (messages out and their streams), :mod:`.frames` (local, body and global frames). The transport
(:mod:`.link`) and the clock (:mod:`.fleet`) sit around it all.

:func:`.handlers.handle` takes a decoded message for the vehicle and returns the replies for its sender (the link
calls it: this module imports none of the message layer but the telemetry it owns, which names what it reads of the
vehicle in :mod:`.reported`); :meth:`SimCopter.physics` moves the vehicle by one physics tick with the world's
kinematics, energy and battery models (the very code the training environment runs); :meth:`SimCopter.telemetry`
yields the messages whose stream interval has come.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_bridge.world import Kinematics, Scenario
from sim_bridge.world.battery import BatteryModel

from .frames import EARTH_RADIUS_M, GlobalFrame
from .ftp import FtpServer
from .modes import CopterMode
from .params import ARMING_CHECK_BATTERY, ParamTable
from .telemetry import MESSAGE_IDS, Telemetry

__all__ = ["SimCopter", "CopterMode", "EARTH_RADIUS_M", "MESSAGE_IDS", "physics_all"]


@dataclass
class SimCopter:
    """State and behaviour of vehicle ``index`` of the fleet (system id ``sysid``, component 1)."""

    sysid: int
    index: int
    scenario: Scenario
    kinematics: Kinematics  # the scenario's (the training environment's); the parameters may narrow it
    home_xy_m: np.ndarray
    pos_m: np.ndarray = field(init=False)  # x north, y east, h up (world frame)
    vel_mps: np.ndarray = field(init=False)
    yaw_rad: float = 0.0  # heading, 0 north, clockwise: faces the travel above vehicle.heading_min_speed_mps
    mode: int = CopterMode.STABILIZE
    armed: bool = False
    airborne: bool = False
    battery_j: float = 0.0
    energy_step_j: float = 0.0  # energy spent since the last world step
    power_w: float = 0.0  # mean power of the last physics tick
    target_m: np.ndarray | None = None
    vertical_limit_mps: float | None = None  # take-off and landing rates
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
    params: ParamTable = field(init=False)

    def __post_init__(self) -> None:
        s = self.scenario
        self.pos_m = np.array([self.home_xy_m[0], self.home_xy_m[1], 0.0])
        self.vel_mps = np.zeros(3)
        self.battery = BatteryModel.from_scenario(s)
        self.battery_j = self.battery.capacity_j
        self.params = ParamTable(s, self.sysid)
        self.ftp = FtpServer(self.params)
        self.frame = GlobalFrame(s)
        self.out = Telemetry(self)
        u = s.uav
        self.bounds_lo_m = np.array([u.x_min_m, u.y_min_m, u.h_min_m])
        self._xy_hi_m = (u.x_max_m, u.y_max_m)
        self._kinematics_cache: tuple[tuple[float, float], Kinematics] | None = None

    # -- what the parameters set -----------------------------------------------------------------------------
    @property
    def bounds_hi_m(self) -> np.ndarray:
        """Upper corner of where targets may lie: the UAV bounds, with FENCE_ALT_MAX as the ceiling."""
        return np.array([*self._xy_hi_m, self.params["FENCE_ALT_MAX"]])

    @property
    def climb_limit_mps(self) -> float:
        return self.params["WPNAV_SPEED_UP"] / 100.0

    @property
    def descent_limit_mps(self) -> float:
        return self.params["WPNAV_SPEED_DN"] / 100.0

    def flight_kinematics(self) -> Kinematics:
        """The scenario's kinematics at WPNAV_SPEED and the faster of WPNAV_SPEED_UP/DN (the same object while
        the parameters keep the scenario's values, so the flight is the training environment's)."""
        speeds = (self.params["WPNAV_SPEED"] / 100.0, max(self.climb_limit_mps, self.descent_limit_mps))
        k = self.kinematics
        if speeds == (k.max_horizontal_speed_mps, k.max_vertical_speed_mps):
            return k
        if self._kinematics_cache is None or self._kinematics_cache[0] != speeds:
            self._kinematics_cache = (speeds, dataclasses.replace(k, max_horizontal_speed_mps=speeds[0],
                                                                  max_vertical_speed_mps=speeds[1]))
        return self._kinematics_cache[1]

    def _vertical_limit(self, kinematics: Kinematics) -> float | None:
        """The take-off or landing rate, else WPNAV_SPEED_UP or _DN by the way the target lies (None: no narrower
        than the kinematics' own limit)."""
        if self.vertical_limit_mps is not None:
            return self.vertical_limit_mps
        limit = self.climb_limit_mps if self.target_m[2] > self.pos_m[2] else self.descent_limit_mps
        return None if limit == kinematics.max_vertical_speed_mps else limit

    @property
    def low_battery_j(self) -> float:
        """Energy left at which the battery failsafe starts (BATT_LOW_MAH)."""
        return self.battery.fraction_of_mah(self.params["BATT_LOW_MAH"]) * self.battery.capacity_j

    # -- frames ----------------------------------------------------------------------------------------------
    def to_global(self, pos_m: np.ndarray) -> tuple[float, float, float]:
        """(lat deg, lon deg, AMSL m) of a world-frame position."""
        return self.frame.to_global(pos_m)

    def from_global(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        return self.frame.from_global(lat_deg, lon_deg)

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
            if mode == CopterMode.GUIDED:  # a new GUIDED period: the failsafe guards whoever sends its first target
                self.last_controller_s = -math.inf
        self.vertical_limit_mps = None
        if mode in (CopterMode.GUIDED, CopterMode.LOITER, CopterMode.BRAKE):
            self.target_m = self.pos_m.copy() if self.airborne else None
        elif mode == CopterMode.RTL:
            alt = max(self.pos_m[2], self.params["RTL_ALT"] / 100.0)
            self.target_m = np.array([self.home_xy_m[0], self.home_xy_m[1], alt])
        elif mode == CopterMode.LAND:
            self._start_landing()
        return True, ""

    def _start_landing(self) -> None:
        self.target_m = np.array([self.pos_m[0], self.pos_m[1], 0.0])
        self.vertical_limit_mps = self.params["LAND_SPEED"] / 100.0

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
        why = self.prearm_failure()
        if why:
            return False, why
        self.armed = True
        self.say("Arming motors")
        return True, ""

    def prearm_failure(self) -> str:
        """Why the pre-arm checks that ARMING_CHECK enables fail now ("" when they pass): here the battery's."""
        if self.params.arming_check(ARMING_CHECK_BATTERY) and self.battery_j <= self.low_battery_j:
            return "Arm: battery low"
        return ""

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
        vel = np.array(vel_mps, dtype=float)
        vel[2] = min(max(vel[2], -self.descent_limit_mps), self.climb_limit_mps)
        self.velocity_cmd_mps = vel
        self.velocity_until_s = now_s + self.scenario.vehicle.velocity_timeout_s
        self.pending_target_m = None
        return True, ""

    # -- physics ---------------------------------------------------------------------------------------------
    def physics(self, dt_s: float, now_s: float) -> None:
        """Advance by one physics tick: fly towards the target, pay energy, apply failsafes."""
        if self._tick_flies(now_s):
            self._fly(*self._advance(self.flight_kinematics(), dt_s), dt_s, now_s)

    def _tick_flies(self, now_s: float) -> bool:
        """Whether this tick moves the vehicle (armed, airborne, with a target or a velocity); else it stands still,
        spending nothing. A velocity command that was not renewed ends first."""
        if self.velocity_cmd_mps is not None and now_s > self.velocity_until_s + 1e-9:
            self.velocity_cmd_mps = None  # no new velocity command: hold here, as ArduPilot's GUIDED does
            self.target_m = self.pos_m.copy()
        if not (self.armed and self.airborne) or (self.target_m is None and self.velocity_cmd_mps is None):
            self.power_w = 0.0
            self.vel_mps[:] = 0.0
            return False
        return True

    def _advance(self, k: Kinematics, dt_s: float) -> tuple[np.ndarray, np.ndarray, Any]:
        """(position, velocity, energy) after ``dt_s`` of flight with kinematics ``k``, the vehicle unmoved."""
        if self.velocity_cmd_mps is not None:
            pos, vel, energy = k.advance_velocity(self.pos_m, self.vel_mps, self.velocity_cmd_mps, dt_s,
                                                  self.bounds_lo_m, self.bounds_hi_m)
            self.target_m = pos  # where it holds if the mode changes under it
            return pos, vel, energy
        return k.advance(self.pos_m, self.vel_mps, self.target_m, dt_s, self._vertical_limit(k))

    def _fly(self, pos: np.ndarray, vel: np.ndarray, energy: Any, dt_s: float, now_s: float) -> None:
        """Take the tick's flight (:meth:`_advance`): move, pay its energy, end a take-off, apply failsafes."""
        battery_j, energy = self.battery.drain(self.battery_j, float(energy))
        self.battery_j, energy = float(battery_j), float(energy)
        self.pos_m, self.vel_mps = pos, vel
        self.energy_step_j += energy
        self.power_w = energy / dt_s
        if math.hypot(vel[0], vel[1]) > self.scenario.vehicle.heading_min_speed_mps:
            self.yaw_rad = math.atan2(vel[1], vel[0])  # faces its travel; keeps its heading in a hover
        if self.taking_off and np.allclose(self.pos_m, self.target_m, atol=1e-6):
            self.taking_off = False  # take-off finished: normal limits, and any target that came meanwhile
            self.vertical_limit_mps = None
            if self.pending_target_m is not None:
                self.target_m, self.pending_target_m = self.pending_target_m, None
        self._after_motion(now_s)

    def _after_motion(self, now_s: float) -> None:
        if self.battery.empty(self.battery_j):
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
        if self.battery_j <= self.low_battery_j and self.mode not in (CopterMode.RTL, CopterMode.LAND):
            self.say("Battery low: RTL", mavlink.MAV_SEVERITY_WARNING)
            self.set_mode(CopterMode.RTL, "battery failsafe")
            return
        # The failsafe guards a controller that took this flight over (a target since take-off), not one that
        # flew an earlier flight, nor a client still waiting for the climb to end.
        if (self.mode == CopterMode.GUIDED and self.target_since_takeoff
                and now_s - self.last_controller_s > self.params["FS_GCS_TIMEOUT"]):
            if math.isfinite(self.last_controller_s):
                action = {"brake": CopterMode.BRAKE, "rtl": CopterMode.RTL, "land": CopterMode.LAND}
                self.say("Controller lost: failsafe", mavlink.MAV_SEVERITY_WARNING)
                self.set_mode(action[self.scenario.vehicle.controller_failsafe], "controller failsafe")
                self.last_controller_s = -math.inf

    # -- messages --------------------------------------------------------------------------------------------
    def one_message(self, msg_id: int, mav: mavlink.MAVLink, now_s: float) -> Any | None:
        """The message ``msg_id`` now (None if this vehicle has no such message)."""
        return self.out.one_message(msg_id, mav, now_s)

    def telemetry(self, mav: mavlink.MAVLink, now_s: float, pack: Callable[[Any], bytes] | None) -> list[bytes]:
        """The packets of the messages whose stream interval has come, then of the STATUSTEXT events
        (:meth:`.Telemetry.due`)."""
        return self.out.due(mav, now_s, pack)


def physics_all(copters: list[SimCopter], dt_s: float, now_s: float) -> None:
    """:meth:`SimCopter.physics` of every vehicle, in order, with the target flights of the vehicles that share a
    kinematics advanced in one array call: the kinematics are elementwise over the leading dimension, so each row is
    the number the vehicle would get alone (tested), for one call's overhead instead of one per vehicle."""
    flights: dict[int, tuple[Kinematics, list[SimCopter]]] = {}
    for c in copters:
        if not c._tick_flies(now_s):
            continue
        k = c.flight_kinematics()
        if c.velocity_cmd_mps is not None:
            c._fly(*c._advance(k, dt_s), dt_s, now_s)  # rare (a velocity target): alone
        else:
            flights.setdefault(id(k), (k, []))[1].append(c)
    for k, group in flights.values():
        limits = [c._vertical_limit(k) for c in group]
        vertical = np.array([k.max_vertical_speed_mps if v is None else v for v in limits])
        pos, vel, energy = k.advance(np.array([c.pos_m for c in group]), np.array([c.vel_mps for c in group]),
                                     np.array([c.target_m for c in group]), dt_s, vertical)
        for i, c in enumerate(group):
            c._fly(pos[i], vel[i], energy[i], dt_s, now_s)
