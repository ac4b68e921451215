"""When the episode starts: the world waits for the fleet to stand where the training environment starts it.

The training environment (``policies.env``) starts every UAV at its seeded start x, y at ``uav.initial_altitude_m``,
airborne and flown by its agent. With ``vehicle.episode_start: deployed`` the simulated world (mobile users, world
steps, SERVED, the record) is held until every vehicle is *deployed*: armed, airborne, in GUIDED, within
``vehicle.start_tolerance_m`` of its start position (its home x, y, since vehicles boot on their start point) and
controlled (a position target accepted since its take-off). If some vehicle never gets there, the episode starts
``vehicle.episode_start_timeout_s`` of vehicle time after the first one did, with whoever is deployed then.
``boot`` runs the world from boot, as before this hold existed.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sim_bridge.world import Scenario

from .copter import CopterMode, SimCopter

__all__ = ["EpisodeStart", "Release"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Release:
    """The episode's step 0: when, and which vehicles (fleet indexes) were deployed then."""

    t_s: float
    deployed: tuple[int, ...]
    timed_out: bool


class EpisodeStart:
    def __init__(self, scenario: Scenario):
        v = scenario.vehicle
        self.hold = v.episode_start == "deployed"
        self.tolerance_m = v.start_tolerance_m
        self.timeout_s = v.episode_start_timeout_s
        self.altitude_m = scenario.uav.initial_altitude_m
        self.first_deployed_s: float | None = None
        self.released = not self.hold

    def start_position_m(self, copter: SimCopter) -> np.ndarray:
        return np.array([copter.home_xy_m[0], copter.home_xy_m[1], self.altitude_m])

    def deployed(self, copter: SimCopter) -> bool:
        return (copter.armed and copter.airborne and copter.mode == CopterMode.GUIDED and copter.target_since_takeoff
                and float(np.linalg.norm(copter.pos_m - self.start_position_m(copter))) <= self.tolerance_m)

    def check(self, copters: Sequence[SimCopter], now_s: float) -> Release | None:
        """The release if the episode starts at this tick, else None (and the world stays held)."""
        if self.released:
            return None
        ready = tuple(c.index for c in copters if self.deployed(c))
        if ready and self.first_deployed_s is None:
            self.first_deployed_s = now_s
            log.info("t=%.1f s: vehicle %s deployed; the episode starts when all %d are (or %g s from now)",
                     now_s, ", ".join(str(copters[i].sysid) for i in ready), len(copters), self.timeout_s)
        timed_out = self.first_deployed_s is not None and now_s - self.first_deployed_s >= self.timeout_s - 1e-9
        if not ready or (len(ready) < len(copters) and not timed_out):
            return None
        self.released = True
        return Release(now_s, ready, len(ready) < len(copters))
