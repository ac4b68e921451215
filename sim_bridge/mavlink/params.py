"""The parameter table of a simulated vehicle and its protocol (PARAM_REQUEST_LIST/READ, PARAM_SET).

Every parameter shown is either read by the vehicle where it flies (speeds, landing rate, RTL altitude, the
controller timeout, the battery threshold, the altitude fence) or refused when set, as ArduPilot refuses a
read-only one: the reply carries the unchanged value and a STATUSTEXT says why. A value is never echoed as set
while the vehicle goes on doing what it did. Ranges are those of ArduPilot's parameter documentation (a speed may
go up to 2000 cm/s, the range of WPNAV_SPEED, for the vertical ones too, so that the scenario's defaults fit).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_bridge.world import Scenario

__all__ = ["Param", "ParamTable"]

_I8, _I32, _F32 = mavlink.MAV_PARAM_TYPE_INT8, mavlink.MAV_PARAM_TYPE_INT32, mavlink.MAV_PARAM_TYPE_REAL32


@dataclass
class Param:
    value: float
    type: int = _F32
    lo: float = -math.inf  # allowed range when set ...
    hi: float = math.inf
    read_only: str = ""  # ... or why it cannot be set here


class ParamTable:
    """Name -> :class:`Param`, in the order ground stations list them."""

    def __init__(self, s: Scenario, sysid: int):
        k, v, b = s.kinematics, s.vehicle, s.battery
        self.params: dict[str, Param] = {
            "SYSID_THISMAV": Param(sysid, _I32, read_only="the fleet's port layout is per system id"),
            "FRAME_CLASS": Param(1, _I8, read_only="this vehicle is a quad"),
            "WPNAV_SPEED": Param(100 * k.max_horizontal_speed_mps, lo=20, hi=2000),  # cm/s, as ArduPilot
            "WPNAV_SPEED_UP": Param(100 * k.max_vertical_speed_mps, lo=10, hi=2000),
            "WPNAV_SPEED_DN": Param(100 * k.max_vertical_speed_mps, lo=10, hi=2000),
            "LAND_SPEED": Param(100 * k.landing_descent_rate_mps, lo=30, hi=200),
            "PILOT_TKOFF_ALT": Param(100 * s.uav.h_min_m, read_only="GUIDED take-off uses NAV_TAKEOFF's altitude"),
            "RTL_ALT": Param(100 * v.rtl_altitude_m, lo=200, hi=300_000),
            "FS_GCS_TIMEOUT": Param(v.controller_timeout_s, lo=2, hi=120),
            "BATT_CAPACITY": Param(b.capacity_mah, _I32, read_only="the battery's size comes from the scenario"),
            "BATT_LOW_MAH": Param(b.capacity_mah * v.low_battery_fraction, _I32, lo=0, hi=b.capacity_mah),
            "FENCE_ALT_MAX": Param(s.uav.h_max_m, lo=s.uav.h_min_m, hi=1000),
        }
        self._index = {name: i for i, name in enumerate(self.params)}

    def __getitem__(self, name: str) -> float:
        return self.params[name].value

    def __len__(self) -> int:
        return len(self.params)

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
