"""Liu et al.'s (IEEE TMC 2020) reward, in our world: coverage and energy, interference ignored.

Liu et al. reward each UAV with ``f_t * dc_t / de_t``: the fairness of the coverage so far (Jain's index over the
points of interest's accumulated coverage) times the coverage it adds in the step over the energy it spends, minus
a penalty for leaving the area. Our reading, stated because their coverage is a sensing range rather than a radio:

- a user is covered by UAV j when it lies inside j's antenna footprint (the cone of the scenario) and its SNR, the
  noise alone, clears the threshold: no interference, which is what MADDPG's reward ignores (letter section IV);
  a user in several footprints is credited to the strongest UAV;
- ``dc_j``: users UAV j covers in the step, over the users per UAV ``U / N``; ``de_j``: its propulsion energy in
  the step over one hover step's energy, so both terms are about 1;
- ``f_t``: Jain's index of the users' covered-step counts so far this episode (1 before anything is covered);
- border penalty: ``border_penalty`` when the move was cut short by the UAV bounds.
"""

from __future__ import annotations

import numpy as np

__all__ = ["CoverageReward"]


class CoverageReward:
    """Per-episode state (the users' coverage counts) and the per-step reward ``[B, N]``."""

    def __init__(self, world, border_penalty: float = 1.0):
        self.world, self.border_penalty = world, float(border_penalty)
        self.hover_energy_j = world.propulsion.hover_power_w * world.dt_s
        self.reset()

    def reset(self) -> None:
        self.covered_steps = np.zeros((self.world.n_worlds, self.world.n_users))

    def covered_count(self) -> np.ndarray:
        """``[B, N]`` users each UAV covers now (interference ignored); also accumulates the users' counts."""
        w = self.world
        active = w.alive if w.transmitting.all() else w.alive & w.transmitting
        power = w.radio.received_power_w(w.uav_pos_m, w._user_feat, active)  # [B, N, U]
        best = power.max(axis=1)
        covered = best > w.radio.sinr_threshold * w.radio.noise_w
        owner = power.argmax(axis=1)
        self.covered_steps += covered
        counts = np.zeros((w.n_worlds, w.n_uavs))
        for j in range(w.n_uavs):
            counts[:, j] = np.count_nonzero(covered & (owner == j), axis=1)
        return counts

    def fairness(self) -> np.ndarray:
        """``[B]`` Jain's index of the users' covered-step counts (1 when nothing is covered yet)."""
        c = self.covered_steps
        num, den = np.square(c.sum(axis=1)), c.shape[1] * np.square(c).sum(axis=1)
        return np.divide(num, den, out=np.ones_like(num), where=den > 0)

    def __call__(self, border_hit: np.ndarray) -> np.ndarray:
        """Reward ``[B, N]`` after a world step; ``border_hit [B, N]``: the move was clamped by the bounds."""
        w = self.world
        dc = self.covered_count() / (w.n_users / w.n_uavs)
        de = np.maximum(w.uav_energy_j, 1e-6) / self.hover_energy_j
        return self.fairness()[:, None] * dc / de - self.border_penalty * border_hit
