"""Vehicle kinematics: a point mass that follows a position target under speed (and acceleration) limits.

Frame: local, origin at the area corner, ``x`` north, ``y`` east, ``h`` up, metres (the MAVLink side converts to
NED, where ``z = -h``). The same :meth:`Kinematics.advance` moves the training environment's UAVs and the
simulated MAVLink vehicles, so one policy gives one trajectory in both.

- ``ideal`` (the letter): the vehicle flies straight at the target at the largest speed that keeps within both the
  horizontal and the vertical limit, with no acceleration limit, and hovers once there. The motion is piecewise
  uniform, so it is integrated exactly in closed form: advancing by ``dt`` once or by ``dt / 10`` ten times gives
  the same position and energy.
- ``point_mass``: the same speed limits plus an acceleration limit, integrated at the physics rate.

Every function works on arrays with any leading dimensions ``[..., 3]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .energy import PropulsionModel
from .scenario import Scenario

__all__ = ["Kinematics"]


@dataclass(frozen=True)
class Kinematics:
    model: str
    max_horizontal_speed_mps: float
    max_vertical_speed_mps: float
    max_acceleration_mps2: float
    physics_dt_s: float
    propulsion: PropulsionModel

    @classmethod
    def from_scenario(cls, s: Scenario) -> Kinematics:
        k = s.kinematics
        return cls(
            model=k.model,
            max_horizontal_speed_mps=k.max_horizontal_speed_mps,
            max_vertical_speed_mps=k.max_vertical_speed_mps,
            max_acceleration_mps2=k.max_acceleration_mps2,
            physics_dt_s=1.0 / k.physics_rate_hz,
            propulsion=PropulsionModel.from_scenario(s),
        )

    def advance(
        self,
        pos_m: np.ndarray,
        vel_mps: np.ndarray,
        target_m: np.ndarray,
        duration_s: float,
        max_vertical_speed_mps: np.ndarray | float | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Fly from ``pos_m`` towards ``target_m`` for ``duration_s``.

        Returns the new position, the new velocity and the propulsion energy spent (J, shape ``[...]``).
        ``max_vertical_speed_mps`` overrides the vertical limit (take-off and landing rates), per vehicle if an
        array of shape ``[...]``.
        """
        vv = self.max_vertical_speed_mps if max_vertical_speed_mps is None else max_vertical_speed_mps
        if self.model == "ideal":
            return self._advance_ideal(pos_m, target_m, duration_s, vv)
        return self._advance_point_mass(pos_m, vel_mps, target_m, duration_s, vv)

    def advance_velocity(
        self, pos_m: np.ndarray, vel_mps: np.ndarray, vel_cmd_mps: np.ndarray, duration_s: float,
        lo_m: np.ndarray, hi_m: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Fly the commanded velocity (within the speed limits) for ``duration_s``; as :meth:`advance` returns.

        ``ideal`` takes the velocity at once; ``point_mass`` reaches it under the acceleration limit, integrated
        at the physics rate. A vehicle never moves further out of ``[lo_m, hi_m]`` (it stops at a bound it
        flies into, and one already outside may only come back).
        """
        cmd = np.array(vel_cmd_mps, dtype=float)
        speed_h = np.hypot(cmd[..., 0], cmd[..., 1])
        h_scale = np.minimum(1.0, np.divide(self.max_horizontal_speed_mps, speed_h, out=np.ones_like(speed_h),
                                            where=speed_h > 0))
        cmd[..., :2] *= h_scale[..., None]
        cmd[..., 2] = np.clip(cmd[..., 2], -self.max_vertical_speed_mps, self.max_vertical_speed_mps)
        n_ticks = 1 if self.model == "ideal" else max(1, int(round(duration_s / self.physics_dt_s)))
        tick = duration_s / n_ticks
        pos, vel = np.array(pos_m, dtype=float), np.array(vel_mps, dtype=float)
        energy = np.zeros(pos.shape[:-1])
        for _ in range(n_ticks):
            if self.model == "ideal":
                vel = cmd
            else:
                dv = cmd - vel
                dv_norm = np.linalg.norm(dv, axis=-1)
                limit = self.max_acceleration_mps2 * tick
                vel = vel + dv * np.minimum(1.0, np.divide(limit, dv_norm, out=np.ones_like(dv_norm),
                                                           where=dv_norm > 0))[..., None]
            new = np.clip(pos + vel * tick, np.minimum(lo_m, pos), np.maximum(hi_m, pos))
            vel = (new - pos) / tick  # what it really flew (zero along an axis stopped at a bound)
            pos = new
            energy += self.propulsion.power_w(np.hypot(vel[..., 0], vel[..., 1]), vel[..., 2]) * tick
        return pos, vel, energy

    def _advance_ideal(self, pos, target, duration, vv):
        delta = target - pos
        dist_h = np.hypot(delta[..., 0], delta[..., 1])
        dist_v = np.abs(delta[..., 2])
        t_arrive = np.maximum(dist_h / self.max_horizontal_speed_mps, dist_v / vv)
        arrived = t_arrive <= duration
        moving = t_arrive > 0
        inv_t = np.divide(1.0, t_arrive, out=np.zeros(t_arrive.shape), where=moving)
        t_move = np.minimum(t_arrive, duration)
        vel_move = delta * inv_t[..., None]
        new_pos = np.where(arrived[..., None], target, pos + vel_move * t_move[..., None])
        power_move = self.propulsion.power_w(dist_h * inv_t, vel_move[..., 2])
        energy = power_move * t_move + self.propulsion.hover_power_w * (duration - t_move)
        new_vel = np.where(arrived[..., None], 0.0, vel_move)
        return new_pos, new_vel, energy

    def _advance_point_mass(self, pos, vel, target, duration, vv):
        tick = self.physics_dt_s
        n_ticks = max(1, int(round(duration / tick)))
        tick = duration / n_ticks
        a_max = self.max_acceleration_mps2
        pos = np.array(pos, dtype=float)
        vel = np.array(vel, dtype=float)
        energy = np.zeros(pos.shape[:-1])
        for _ in range(n_ticks):
            delta = target - pos
            dist = np.linalg.norm(delta, axis=-1)
            dist_h = np.hypot(delta[..., 0], delta[..., 1])
            dist_v = np.abs(delta[..., 2])
            # Largest speed along the line that respects both limits, can still stop at the target, and does not
            # overshoot it within one tick.
            with np.errstate(divide="ignore", invalid="ignore"):
                speed_cap = np.minimum.reduce([
                    np.where(dist_h > 0, self.max_horizontal_speed_mps * dist / dist_h, np.inf),
                    np.where(dist_v > 0, vv * dist / dist_v, np.inf),
                    np.sqrt(2.0 * a_max * dist),
                    dist / tick,
                ])
                unit = np.where(dist[..., None] > 0, delta / dist[..., None], 0.0)
            want = unit * speed_cap[..., None]
            dv = want - vel
            dv_norm = np.linalg.norm(dv, axis=-1)
            scale = np.minimum(1.0, np.divide(a_max * tick, dv_norm, out=np.ones_like(dv_norm), where=dv_norm > 0))
            vel = vel + dv * scale[..., None]
            pos = pos + vel * tick
            energy += self.propulsion.power_w(np.hypot(vel[..., 0], vel[..., 1]), vel[..., 2]) * tick
        return pos, vel, energy
