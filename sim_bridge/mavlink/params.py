"""The parameter table of a simulated vehicle and its protocol (PARAM_REQUEST_LIST/READ, PARAM_SET).

Every parameter shown is either read by the vehicle where it flies (speeds, landing rate, RTL altitude, the
controller timeout, the battery threshold, the altitude fence, the arming checks) or refused when set, as ArduPilot
refuses a read-only one: the reply carries the unchanged value and a STATUSTEXT says why. A value is never echoed
as set while the vehicle goes on doing what it did. Ranges are those of ArduPilot's parameter documentation (a speed
may go up to 2000 cm/s, the range of WPNAV_SPEED, for the vertical ones too, so that the scenario's defaults fit).

Besides what the flight reads, the table holds what ground stations read when they connect, with the values an
ArduPilot SITL quad reports, so that they neither warn nor ask for a set-up this vehicle does not need: MAVProxy
reads ARMING_CHECK when the vehicle arms ("Arming checks disabled" if some are off) and BATT_MONITOR for its battery
announcements; QGroundControl decides from FRAME_CLASS, the RC mapping and calibration (RCMAP_*, RC1..4_MIN/MAX/TRIM),
the compass and accelerometer calibration (COMPASS_DEV_ID/USE/OFS_*, INS_ACCOFFS_*) and BATT_CAPACITY whether the
vehicle still needs setting up, and reports any of them missing. FENCE_ENABLE and FENCE_TYPE say what SYS_STATUS's
geofence bits say: a fence present (the altitude ceiling, FENCE_ALT_MAX), not enabled. Each value keeps its boot
value as its default, which the packed download (:mod:`.ftp`) sends alongside a changed one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_bridge.world import Scenario

__all__ = ["ARMING_CHECK_ALL", "ARMING_CHECK_BATTERY", "Param", "ParamTable"]

_I8, _I16, _I32, _F32 = (mavlink.MAV_PARAM_TYPE_INT8, mavlink.MAV_PARAM_TYPE_INT16, mavlink.MAV_PARAM_TYPE_INT32,
                         mavlink.MAV_PARAM_TYPE_REAL32)
ARMING_CHECK_ALL, ARMING_CHECK_BATTERY = 1 << 0, 1 << 8  # ArduPilot's ARMING_CHECK bits (AP_Arming)

_NO_RC = "this vehicle has no RC receiver: it is flown over MAVLink"
_NO_CALIBRATION = "the simulated sensors need no calibration"


@dataclass
class Param:
    value: float
    type: int = _F32
    lo: float = -math.inf  # allowed range when set ...
    hi: float = math.inf
    read_only: str = ""  # ... or why it cannot be set here
    default: float = math.nan  # the boot value (set by the table)


class ParamTable:
    """Name -> :class:`Param`, in the order ground stations list them."""

    def __init__(self, s: Scenario, sysid: int):
        k, v, b = s.kinematics, s.vehicle, s.battery
        self.params: dict[str, Param] = {
            "SYSID_THISMAV": Param(sysid, _I32, read_only="the fleet's port layout is per system id"),
            "FRAME_CLASS": Param(1, _I8, read_only="this vehicle is a quad"),
            "FRAME_TYPE": Param(1, _I8, read_only="this vehicle is a quad in X"),
            "ARMING_CHECK": Param(ARMING_CHECK_ALL, _I32, lo=0, hi=2**31 - 1),  # the battery check is the one here
            "WPNAV_SPEED": Param(100 * k.max_horizontal_speed_mps, lo=20, hi=2000),  # cm/s, as ArduPilot
            "WPNAV_SPEED_UP": Param(100 * k.max_vertical_speed_mps, lo=10, hi=2000),
            "WPNAV_SPEED_DN": Param(100 * k.max_vertical_speed_mps, lo=10, hi=2000),
            "LAND_SPEED": Param(100 * k.landing_descent_rate_mps, lo=30, hi=200),
            "PILOT_TKOFF_ALT": Param(100 * s.uav.h_min_m, read_only="GUIDED take-off uses NAV_TAKEOFF's altitude"),
            "RTL_ALT": Param(100 * v.rtl_altitude_m, lo=200, hi=300_000),
            "FS_GCS_TIMEOUT": Param(v.controller_timeout_s, lo=2, hi=120),
            "BATT_MONITOR": Param(4, _I8, read_only="the battery is the scenario's model, reported as voltage and "
                                  "current"),
            "BATT_CAPACITY": Param(b.capacity_mah, _I32, read_only="the battery's size comes from the scenario"),
            "BATT_LOW_MAH": Param(b.capacity_mah * v.low_battery_fraction, _I32, lo=0, hi=b.capacity_mah),
            "FENCE_ENABLE": Param(0, _I8, read_only="targets are clamped to the UAV bounds: there is no fence action"),
            "FENCE_TYPE": Param(1, _I8, read_only="the one fence is the altitude ceiling, FENCE_ALT_MAX"),
            "FENCE_ALT_MAX": Param(s.uav.h_max_m, lo=s.uav.h_min_m, hi=1000),
            **{f"RCMAP_{axis}": Param(ch, _I8, read_only=_NO_RC)
               for axis, ch in (("ROLL", 1), ("PITCH", 2), ("THROTTLE", 3), ("YAW", 4))},
            **{f"RC{ch}_{end}": Param(pwm, _I16, read_only=_NO_RC)
               for ch in range(1, 5) for end, pwm in (("MIN", 1000), ("MAX", 2000), ("TRIM", 1500))},
            # one compass, as SITL's (its device id and offsets), and a calibrated accelerometer
            "COMPASS_DEV_ID": Param(97539, _I32, read_only=_NO_CALIBRATION),
            "COMPASS_USE": Param(1, _I8, read_only=_NO_CALIBRATION),
            **{f"COMPASS_OFS_{axis}": Param(ofs, read_only=_NO_CALIBRATION)
               for axis, ofs in (("X", 5.0), ("Y", 13.0), ("Z", -18.0))},
            **{name: Param(0, _I32 if "DEV_ID" in name else _I8, read_only="this vehicle has one compass")
               for name in ("COMPASS_DEV_ID2", "COMPASS_USE2", "COMPASS_DEV_ID3", "COMPASS_USE3")},
            **{f"INS_ACCOFFS_{axis}": Param(0.001, read_only=_NO_CALIBRATION) for axis in "XYZ"},
        }
        for p in self.params.values():
            p.default = p.value
        self._index = {name: i for i, name in enumerate(self.params)}

    def __getitem__(self, name: str) -> float:
        return self.params[name].value

    def __len__(self) -> int:
        return len(self.params)

    def arming_check(self, bit: int) -> bool:
        """Whether ARMING_CHECK enables the check ``bit`` (as ArduPilot: bit 0 enables every check)."""
        return bool(int(self["ARMING_CHECK"]) & (ARMING_CHECK_ALL | bit))

    def set(self, name: str, value: float) -> str:
        """Apply ``value`` to ``name``; returns why it was refused ("" when applied)."""
        p = self.params[name]
        if p.read_only:
            return f"Param write denied ({name}): {p.read_only}"
        if p.type != _F32:
            value = float(round(value))
        if not p.lo <= value <= p.hi:
            return f"{name} {value:g} refused: allowed {p.lo:g}..{p.hi:g}"
        p.value = value
        return ""

    # -- protocol --------------------------------------------------------------------------------------------
    def value_message(self, name: str, mav: mavlink.MAVLink) -> Any:
        p = self.params[name]
        return mav.param_value_encode(name.encode(), float(p.value), p.type, len(self.params), self._index[name])

    def request_list(self, mav: mavlink.MAVLink) -> list[Any]:
        return [self.value_message(name, mav) for name in self.params]

    def request_read(self, msg: Any, mav: mavlink.MAVLink) -> list[Any]:
        name = param_name(msg.param_id)
        if msg.param_index >= 0:
            if msg.param_index >= len(self.params):
                return []
            name = list(self.params)[msg.param_index]
        return [self.value_message(name, mav)] if name in self.params else []

    def handle_set(self, msg: Any, mav: mavlink.MAVLink) -> tuple[list[Any], str]:
        """PARAM_SET: the PARAM_VALUE reply (the new value, or the old one if refused) and why it was refused."""
        name = param_name(msg.param_id)
        if name not in self.params or not math.isfinite(msg.param_value):
            return [], ""  # as ArduPilot: an unknown name or a non-finite value gets no reply
        why = self.set(name, float(msg.param_value))
        return [self.value_message(name, mav)], why


def param_name(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]
