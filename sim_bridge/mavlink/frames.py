"""Frames of the simulated vehicles: the world's local frame, MAVLink's NED and body frames, and global positions.

The world's local frame is x north, y east, h up from the area corner; MAVLink's LOCAL_NED has z down, so
``z = -h``. Home (a vehicle's start point on the ground) has the configured latitude/longitude offset by its x, y;
global and local positions are related by a flat-earth conversion, exact enough over 1 km. Global altitudes are
read per frame as ArduPilot reads them: GLOBAL is above mean sea level, GLOBAL_RELATIVE_ALT above home, and
GLOBAL_TERRAIN_ALT above the terrain, which is flat at home's altitude here.
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavlink_common.geodesy import EARTH_RADIUS_M, FlatEarth
from sim_bridge.world import Scenario

__all__ = ["EARTH_RADIUS_M", "GlobalFrame", "body_to_ned"]

_AMSL_FRAMES = {mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT}
_ABOVE_HOME_FRAMES = {mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                      mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT}
GLOBAL_FRAMES = _AMSL_FRAMES | _ABOVE_HOME_FRAMES


class GlobalFrame:
    """Flat-earth conversion between the local frame (x north, y east, h up, m) and latitude, longitude, AMSL."""

    def __init__(self, s: Scenario):
        v = s.vehicle
        self.plane = FlatEarth(v.home_lat_deg, v.home_lon_deg)
        self.home_amsl_m = v.home_amsl_m

    def to_global(self, pos_m: np.ndarray) -> tuple[float, float, float]:
        """(lat deg, lon deg, AMSL m) of a local position."""
        return self.xyh_to_global(float(pos_m[0]), float(pos_m[1]), float(pos_m[2]))

    def xyh_to_global(self, x_m: float, y_m: float, h_m: float) -> tuple[float, float, float]:
        """:meth:`to_global` of a local position given as its floats (a tick's telemetry has them already)."""
        lat, lon = self.plane.to_lat_lon(x_m, y_m)
        return lat, lon, self.home_amsl_m + h_m

    def from_global(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        return self.plane.to_north_east(lat_deg, lon_deg)

    def height_m(self, frame: int, alt_m: float) -> float | None:
        """Height above home of an altitude given in a global ``frame`` (None: not a global frame)."""
        if frame in _AMSL_FRAMES:
            return alt_m - self.home_amsl_m
        if frame in _ABOVE_HOME_FRAMES:
            return alt_m
        return None


def body_to_ned(forward_m: float, right_m: float, yaw_rad: float) -> tuple[float, float]:
    """(north, east) of a body-frame (forward, right) vector at heading ``yaw_rad`` (0 north, clockwise)."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return forward_m * c - right_m * s, forward_m * s + right_m * c
