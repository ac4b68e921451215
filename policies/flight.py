"""What flying a policy needs from the world it was trained in, as typed fields: :class:`FlightSpec`.

A policy file stores its training scenario (the YAML keys of ``sim_bridge/scenarios``). The agent daemon and the
fleet launcher need a few numbers of it (the start altitude, the step, the physics rate, where the area lies and
what a neighbour in it can report); this module is the one place that knows the keys they come from, and refuses,
saying which, a scenario that lacks them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from .checkpoint import CheckpointError

__all__ = ["FlightSpec", "flight_spec"]


@dataclass(frozen=True)
class FlightSpec:
    start_altitude_m: float  # uav.initial_altitude_m: where each UAV takes off to and holds before the first step
    dt_s: float  # episode.dt_s: one decision per world step of this length (vehicle time)
    physics_rate_hz: float  # kinematics.physics_rate_hz: the vehicle's physics ticks, streams asked at this rate
    area_size_m: tuple[float, float] | None  # area.size_x_m, size_y_m (north, east)
    max_altitude_m: float | None  # uav.h_max_m
    users: int | None  # users.static_count + mobile_count
    area_origin_deg: tuple[float, float] | None  # vehicle.home_lat_deg, home_lon_deg: the area's corner


def _number(scenario: dict[str, Any], section: str, key: str) -> float | None:
    try:
        value = float(scenario[section][key])
    except (KeyError, TypeError, ValueError):
        return None
    return value if math.isfinite(value) else None


def flight_spec(metadata: dict[str, Any], where: str = "policy") -> FlightSpec:
    """The :class:`FlightSpec` of a policy file's metadata; :class:`CheckpointError` if the start altitude, the step
    or the physics rate is missing or not positive (the rest is optional: None)."""
    scenario = metadata.get("scenario") if isinstance(metadata, dict) else None
    if not isinstance(scenario, dict):
        raise CheckpointError(f"{where}: the stored scenario lacks everything: it is not a mapping of sections")
    needed = {"uav.initial_altitude_m": _number(scenario, "uav", "initial_altitude_m"),
              "episode.dt_s": _number(scenario, "episode", "dt_s"),
              "kinematics.physics_rate_hz": _number(scenario, "kinematics", "physics_rate_hz")}
    bad = [key for key, value in needed.items() if value is None or value <= 0]
    if bad:
        raise CheckpointError(f"{where}: the stored scenario lacks a usable {', '.join(bad)} (a positive number)")
    size = (_number(scenario, "area", "size_x_m"), _number(scenario, "area", "size_y_m"))
    static, mobile = _number(scenario, "users", "static_count"), _number(scenario, "users", "mobile_count")
    origin = (_number(scenario, "vehicle", "home_lat_deg"), _number(scenario, "vehicle", "home_lon_deg"))
    return FlightSpec(
        start_altitude_m=needed["uav.initial_altitude_m"], dt_s=needed["episode.dt_s"],
        physics_rate_hz=needed["kinematics.physics_rate_hz"],
        area_size_m=size if None not in size else None, max_altitude_m=_number(scenario, "uav", "h_max_m"),
        users=int(static + mobile) if static is not None and mobile is not None else None,
        area_origin_deg=origin if None not in origin else None)
