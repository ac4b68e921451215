"""What a simulated vehicle's telemetry reads of it (:class:`ReportedState`): the vehicle
(:class:`~sim_bridge.mavlink.copter.SimCopter`) owns its telemetry, so the telemetry names the state it encodes
here instead of importing the vehicle (no import cycle)."""

from __future__ import annotations

from typing import Protocol

import numpy as np

from sim_bridge.world import Scenario
from sim_bridge.world.battery import BatteryModel

from .frames import GlobalFrame
from .params import ParamTable

__all__ = ["ReportedState"]


class ReportedState(Protocol):
    sysid: int
    scenario: Scenario
    params: ParamTable
    frame: GlobalFrame
    battery: BatteryModel
    home_xy_m: np.ndarray
    pos_m: np.ndarray  # x north, y east, h up (world frame)
    vel_mps: np.ndarray
    yaw_rad: float
    mode: int
    armed: bool
    airborne: bool
    flight_over: bool
    battery_j: float
    power_w: float
    served_users: int
    events: list[tuple[int, str]]  # STATUSTEXT to send: (severity, text)

    @property
    def low_battery_j(self) -> float: ...

    def to_global(self, pos_m: np.ndarray) -> tuple[float, float, float]: ...

    def prearm_failure(self) -> str: ...
