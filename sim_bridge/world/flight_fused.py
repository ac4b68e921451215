"""One world step of the UAVs with ideal kinematics in one compiled pass (numba), when numba is installed.

:meth:`~sim_bridge.world.world.World.step` clamps the targets, flies :meth:`Kinematics.advance` (``ideal``), pays
Zeng's propulsion power (:meth:`PropulsionModel.power_w`) from the battery and stops the UAVs whose battery ran
out: some forty small numpy calls, which for one world cost more than the arithmetic. :func:`fly` does the same
float64 operations in the same order per UAV (IEEE arithmetic, square roots and libm's hypot), so the same numbers
bit for bit (tests/test_kinematics.py compares both paths). Without numba, :data:`AVAILABLE` is False.
"""

from __future__ import annotations

import math

import numpy as np

from .compiled import AVAILABLE, jit

__all__ = ["AVAILABLE", "fly", "propulsion_constants"]


def propulsion_constants(p) -> np.ndarray:
    """The numbers :func:`fly` needs from a :class:`~sim_bridge.world.energy.PropulsionModel`, as power_w uses
    them: blade, induced, tip speed squared, hover induced velocity squared, parasite, climb weight, hover power."""
    return np.array([p.blade_profile_power_w, p.induced_power_w, p.rotor_tip_speed_mps**2,
                     p.hover_induced_velocity_mps**2, p.parasite_coeff_kgpm, p.climb_weight_n, p.hover_power_w])


def _power_w(c, speed_h, climb):
    v2 = speed_h * speed_h
    blade = c[0] * (1.0 + 3.0 * v2 / c[2])
    q = v2 / (2.0 * c[3])
    induced = c[1] / math.sqrt(math.sqrt(1.0 + q * q) + q)
    parasite = c[4] * v2 * math.sqrt(v2)
    return blade + induced + parasite + c[5] * max(climb, 0.0)


def _fly(pos, vel, target, lo, hi, max_h_mps, max_v_mps, duration, c, alive, battery, energy_out):
    """Per UAV of ``pos [B, N, 3]``: clamp the target to ``[lo, hi]``, fly it for ``duration`` (ideal model),
    the energy drawn from ``battery`` (what is left at most); a UAV not ``alive`` stays, spends nothing, and one
    whose battery is now empty is no longer alive. ``pos``, ``vel``, ``battery``, ``alive`` change in place."""
    b, n, _ = pos.shape
    goal, delta = np.empty(3), np.empty(3)
    for w in range(b):
        for j in range(n):
            for a in range(3):
                goal[a] = min(max(target[w, j, a], lo[a]), hi[a])
                delta[a] = goal[a] - pos[w, j, a]
            dist_h = math.hypot(delta[0], delta[1])
            t_arrive = max(dist_h / max_h_mps, abs(delta[2]) / max_v_mps)
            inv_t = 1.0 / t_arrive if t_arrive > 0 else 0.0
            t_move = min(t_arrive, duration)
            arrived = t_arrive <= duration
            energy = _power_w_jit(c, dist_h * inv_t, delta[2] * inv_t) * t_move + c[6] * (duration - t_move)
            if not alive[w, j]:
                vel[w, j, :] = 0.0
                energy = 0.0
            else:
                for a in range(3):
                    v = delta[a] * inv_t
                    pos[w, j, a] = goal[a] if arrived else pos[w, j, a] + v * t_move
                    vel[w, j, a] = 0.0 if arrived else v
            spent = min(energy, battery[w, j])
            battery[w, j] -= spent
            energy_out[w, j] = spent
            alive[w, j] = alive[w, j] and not battery[w, j] <= 0.0


def _define_power() -> None:
    global _power_w_jit
    import numba

    _power_w_jit = numba.njit(cache=True, nogil=True, error_model="numpy")(_power_w)


_power_w_jit = None  # set by _define_power
fly = jit(_fly, _define_power)
