"""Flat-earth conversion between latitude/longitude and metres north/east of an origin (exact enough over 1 km).

One definition for the simulated vehicles' GLOBAL_POSITION_INT, the agents' frame of the area, the payload world's
positions and the homes ``uav-fleet`` gives SITL instances, so that all of them agree to the millimetre.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["EARTH_RADIUS_M", "FlatEarth"]

EARTH_RADIUS_M = 6_378_137.0  # WGS-84 equatorial radius


@dataclass(frozen=True)
class FlatEarth:
    """The tangent plane at ``(lat0_deg, lon0_deg)``: x north, y east, in metres."""

    lat0_deg: float
    lon0_deg: float

    def __post_init__(self) -> None:
        if not (-90.0 < self.lat0_deg < 90.0 and -180.0 <= self.lon0_deg <= 180.0):
            raise ValueError(f"origin ({self.lat0_deg}, {self.lon0_deg}) is not a latitude in (-90, 90) and a "
                             "longitude in [-180, 180] degrees")

    @property
    def _lat0(self) -> float:
        return math.radians(self.lat0_deg)

    def to_north_east(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        lat0 = self._lat0
        x = (math.radians(lat_deg) - lat0) * EARTH_RADIUS_M
        y = (math.radians(lon_deg) - math.radians(self.lon0_deg)) * EARTH_RADIUS_M * math.cos(lat0)
        return x, y

    def to_lat_lon(self, north_m: float, east_m: float) -> tuple[float, float]:
        lat0 = self._lat0
        lat = lat0 + north_m / EARTH_RADIUS_M
        lon = math.radians(self.lon0_deg) + east_m / (EARTH_RADIUS_M * math.cos(lat0))
        return math.degrees(lat), math.degrees(lon)
