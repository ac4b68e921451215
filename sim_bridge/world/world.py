"""The world of docs/model.md: UAVs, ground users, radio and energy, stepping ``B`` independent copies at once.

Every array has a leading world dimension ``B``; the MAVLink vehicles and the single training environment use
``B = 1``, Monte-Carlo evaluation uses thousands. One ``numpy.random.Generator`` drives all randomness, seeded in
:meth:`World.reset`, so one seed gives one history whatever else runs.

A step of ``dt`` (1 s by default): every UAV flies towards its position target (clamped to the UAV bounds) with the
shared kinematics and pays propulsion energy from its battery; mobile users move; then association, SINR and rates
are evaluated at the new positions, which is what the agents observe and are rewarded for. A UAV whose battery is
empty stops where it is, spends nothing more and transmits nothing.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from . import flight_fused, mobility_fused
from .battery import BatteryModel
from .energy import PropulsionModel
from .kinematics import Kinematics
from .metrics import StepMetrics
from .radio import LinkState, RadioModel, update_user_norms
from .scenario import Scenario, load_scenario
from .users import GaussMarkovUsers, place_static_users

__all__ = ["World"]


class World:
    def __init__(self, scenario: Scenario | None = None, n_worlds: int = 1, seed: int | None = None,
                 compiled: bool = True, threads: int = 1):
        """``compiled``: take the compiled paths where numba is installed (the same numbers; False spares a
        process that steps one world in real time numba's start-up). ``threads``: the compiled users' motion,
        radio and step metrics split the worlds over this many threads (:mod:`.parallel`, the same numbers)."""
        if n_worlds < 1:
            raise ValueError(f"n_worlds must be at least 1, got {n_worlds}")
        if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
            raise ValueError(f"threads must be a positive integer, got {threads!r}")
        self.threads = threads
        self.scenario = scenario if scenario is not None else load_scenario()
        self.n_worlds = n_worlds
        s = self.scenario
        self.n_uavs = s.uav.count
        self.n_users = s.n_users
        self.dt_s = s.episode.dt_s
        self.compiled = compiled
        self.radio = dataclasses.replace(RadioModel.from_scenario(s), compiled=compiled)
        self.propulsion = PropulsionModel.from_scenario(s)
        self.kinematics = Kinematics.from_scenario(s)
        self.bounds_lo_m = np.array([s.uav.x_min_m, s.uav.y_min_m, s.uav.h_min_m])
        self.bounds_hi_m = np.array([s.uav.x_max_m, s.uav.y_max_m, s.uav.h_max_m])
        self.battery = BatteryModel.from_scenario(s)
        self.battery_capacity_j = self.battery.capacity_j
        self._propulsion_constants = flight_fused.propulsion_constants(self.propulsion)
        self.rng = np.random.default_rng(seed)
        self.reset(seed)

    # -- lifecycle -------------------------------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> LinkState:
        """New users and start positions; ``seed`` reseeds the world's generator (None keeps its stream)."""
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        s, b, n = self.scenario, self.n_worlds, self.n_uavs
        # The layout (start positions, users and their mobility state) comes from the world's stream, or with
        # episode.layout "fixed" from layout_seed alone, drawn for one world and copied to all (set-up "authors").
        fixed = s.episode.layout == "fixed"
        rng, lb = (np.random.default_rng(s.episode.layout_seed), 1) if fixed else (self.rng, b)
        pos = np.empty((b, n, 3))
        pos[..., :2] = rng.uniform(self.bounds_lo_m[:2], self.bounds_hi_m[:2], size=(lb, n, 2))
        pos[..., 2] = s.uav.initial_altitude_m
        self.uav_pos_m = pos
        self.uav_vel_mps = np.zeros((b, n, 3))
        self.battery_j = np.full((b, n), self.battery_capacity_j)
        self.alive = np.ones((b, n), dtype=bool)
        # Which UAVs are up and radiating; the MAVLink vehicles clear it while on the ground.
        self.transmitting = np.ones((b, n), dtype=bool)
        # Before the first step every UAV is taken to have hovered for one step.
        self.uav_energy_j = np.full((b, n), self.propulsion.hover_power_w * self.dt_s)

        n_static = s.users.static_count
        # Users are stored as the radio's features [B, 4, U] float32, rows (x, y, x^2 + y^2, 1): the layout its
        # matrix product wants. Rows 0-1 are the positions; only the mobile users' norms change after a step.
        self._user_feat = np.ones((b, 4, self.n_users), dtype=np.float32)
        self.user_xy_m = self._user_feat[:, :2]
        self.user_xy_m[:, :, :n_static] = place_static_users(s, rng, lb)
        self.mobile = GaussMarkovUsers(s, rng, lb)
        if lb != b:
            self.mobile.tile(b)
        self._mobile_feat = self._user_feat[:, :, n_static:]
        update_user_norms(self._user_feat)
        self._copy_mobile_users()
        self._users_leader: World | None = None  # see share_users
        self.steps = 0
        return self.refresh_link()

    def share_users(self, leader: World) -> None:
        """Take ``leader``'s ground users instead of moving a copy of them: worlds that differ only in their UAVs
        (one per policy in the evaluation grid) then move their users once. Both must have been reset to the same
        worlds (their users are compared here); in every step the leader steps first (checked), and the next
        :meth:`reset` ends the sharing."""
        if (leader is self or leader.n_worlds != self.n_worlds or leader.steps != self.steps
                or not np.array_equal(leader._user_feat, self._user_feat)):
            raise ValueError("share_users needs another world reset to the same worlds: the same users at the same "
                             "step")
        self._user_feat, self.user_xy_m, self._mobile_feat = leader._user_feat, leader.user_xy_m, leader._mobile_feat
        self.mobile, self._users_leader = leader.mobile, leader

    def move_users(self) -> LinkState:
        """Advance the mobile users by one step of ``dt`` and re-evaluate the radio (the UAVs stay put); users
        shared with a leader (:meth:`share_users`) are the ones it moved in its step, which must come first."""
        if self._users_leader is not None:
            self._check_leader_stepped()
        elif self.mobile.still:
            pass
        elif self.compiled and mobility_fused.AVAILABLE:
            self.mobile.step_compiled(self.dt_s, self.rng, self._user_feat, self.threads)
        else:
            self.mobile.step(self.dt_s, self.rng)
            self._copy_mobile_users()
        return self.refresh_link()

    def _check_leader_stepped(self) -> None:
        """With shared users, the leader must have taken this step (and moved them) already."""
        if self._users_leader.steps != self.steps + 1:
            raise RuntimeError(f"users shared with a world at step {self._users_leader.steps}: it must step before "
                               f"this one (step {self.steps}) does")

    def _copy_mobile_users(self) -> None:
        """Write the mobility model's contiguous positions (and their norms) into the radio's user features."""
        x, y = self.mobile.xy_m
        feat = self._mobile_feat
        feat[:, 0] = x
        feat[:, 1] = y
        np.add(np.square(x), np.square(y), out=feat[:, 2])

    def refresh_link(self) -> LinkState:
        """Re-evaluate association and rates at the current positions (after editing them by hand)."""
        active = self.alive if self.transmitting.all() else self.alive & self.transmitting
        self.link = self.radio.link(self.uav_pos_m, self._user_feat, active, self.threads)
        return self.link

    def step(self, target_pos_m: np.ndarray) -> StepMetrics:
        """Fly every UAV towards ``target_pos_m [B, N, 3]`` (x, y, h) for one step of ``dt``."""
        target = np.asarray(target_pos_m, dtype=float)
        if target.shape != self.uav_pos_m.shape:
            raise ValueError(f"target_pos_m must have shape {self.uav_pos_m.shape}, got {target.shape}")
        if self._users_leader is not None:
            self._check_leader_stepped()  # before anything moves
        if self.compiled and flight_fused.AVAILABLE and self.kinematics.model == "ideal":
            return self._step_compiled(target)
        clamped = np.minimum(np.maximum(target, self.bounds_lo_m), self.bounds_hi_m)
        pos, vel, energy = self.kinematics.advance(self.uav_pos_m, self.uav_vel_mps, clamped, self.dt_s)
        alive = self.alive
        if not alive.all():
            pos = np.where(alive[..., None], pos, self.uav_pos_m)
            vel = np.where(alive[..., None], vel, 0.0)
            energy = np.where(alive, energy, 0.0)
        self.battery_j, energy = self.battery.drain(self.battery_j, energy)
        self.alive = alive & ~self.battery.empty(self.battery_j)
        self.uav_pos_m, self.uav_vel_mps, self.uav_energy_j = pos, vel, energy
        self.move_users()
        self.steps += 1
        return StepMetrics.compute(self.link.rate_bps, energy, self.link.served_count, self.dt_s, self.compiled,
                                   self.threads)

    def _step_compiled(self, target: np.ndarray) -> StepMetrics:
        """:meth:`step` with the flight, the battery and the UAVs' end in one compiled pass (flight_fused): the
        same operations in the same order, so the same numbers."""
        pos, vel = self.uav_pos_m.copy(), self.uav_vel_mps.copy()  # new arrays, as the numpy path makes
        battery, alive, energy = self.battery_j.copy(), self.alive.copy(), np.empty(self.alive.shape)
        flight_fused.fly(pos, vel, np.ascontiguousarray(target), self.bounds_lo_m, self.bounds_hi_m,
                         self.kinematics.max_horizontal_speed_mps, self.kinematics.max_vertical_speed_mps, self.dt_s,
                         self._propulsion_constants, alive, battery, energy)
        self.uav_pos_m, self.uav_vel_mps, self.uav_energy_j = pos, vel, energy
        self.battery_j, self.alive = battery, alive
        self.move_users()
        self.steps += 1
        return StepMetrics.compute(self.link.rate_bps, energy, self.link.served_count, self.dt_s, self.compiled,
                                   self.threads)

    # -- views -----------------------------------------------------------------------------------------------
    @property
    def user_pos_m(self) -> np.ndarray:
        """User positions ``[B, U, 2]`` (x, y), a copy."""
        return self.user_xy_m.transpose(0, 2, 1).astype(float)

    def set_user_positions(self, user_pos_m: np.ndarray) -> LinkState:
        """Place the users by hand (``[B, U, 2]`` or ``[U, 2]``) and re-evaluate the radio."""
        pos = np.broadcast_to(np.asarray(user_pos_m, dtype=float), (self.n_worlds, self.n_users, 2))
        self.user_xy_m[...] = pos.transpose(0, 2, 1)
        self.mobile.xy_m[...] = self._mobile_feat[:, :2].transpose(1, 0, 2)
        update_user_norms(self._user_feat)
        return self.refresh_link()

    @property
    def uav_speed_mps(self) -> np.ndarray:
        """Horizontal speed at the end of the last step, ``[B, N]``."""
        return np.hypot(self.uav_vel_mps[..., 0], self.uav_vel_mps[..., 1])

    def snapshot(self, world: int = 0) -> dict[str, Any]:
        """Copies of one world's state: positions, speeds, last step's energy, association, SINR and rates."""
        link = self.link
        with np.errstate(divide="ignore"):
            sinr_db = 10.0 * np.log10(link.sinr[world])
        return {
            "uav_pos_m": self.uav_pos_m[world].copy(),
            "uav_speed_mps": self.uav_speed_mps[world].copy(),
            "uav_energy_j": self.uav_energy_j[world].copy(),
            "uav_battery_j": self.battery_j[world].copy(),
            "uav_alive": self.alive[world].copy(),
            "user_pos_m": self.user_xy_m[world].T.astype(float),
            "served_by": link.served_by[world].copy(),
            "served_count": link.served_count[world].copy(),
            "sinr_db": sinr_db,
            "rate_bps": link.rate_bps[world].copy(),
            "step": self.steps,
        }
