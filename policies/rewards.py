"""Training rewards beyond the letter's eq. 10-11 (which lives in :mod:`policies.mdp`, as the agents' own).

:func:`fleet_ee_difference` is the difference reward (Wolpert and Tumer 2002) of the fleet's energy efficiency:
``D_j = G(z) - G(z without j)`` with ``G = bits delivered in the step / joules spent in the step`` (eq. 6).
``G(z without j)`` is the same instant with UAV j switched off: it transmits nothing (no service, no
interference) and spends nothing. Nothing in ``G(z without j)`` depends on j's action, so a move that raises
``D_j`` raises the fleet's EE by the same amount: the reward is aligned with the objective, and it credits j with
what j alone changed (its users, the interference it causes, its energy) instead of everyone's noise.

It needs every user's position and every UAV's radio, so only the simulator can compute it: training is
centralised, execution stays decentralised (the trained agent acts on its own observation only). The rates are
computed from the world's public state with its own radio model, as :meth:`RadioModel.link` does.
"""

from __future__ import annotations

import numpy as np

__all__ = ["fleet_ee_difference"]


def _bits(best_w: np.ndarray, interference_w: np.ndarray, radio, dt_s: float) -> np.ndarray:
    """Bits ``[B, ...]`` delivered in a step, summed over the users (last axis)."""
    sinr = best_w / interference_w
    rate = np.log2(np.float32(1.0) + sinr) * (sinr > np.float32(radio.sinr_threshold))
    return rate.sum(axis=-1, dtype=np.float64) * (radio.bandwidth_hz * dt_s)


def fleet_ee_difference(radio, uav_pos_m: np.ndarray, user_xy_m: np.ndarray, active: np.ndarray,
                        energy_j: np.ndarray, dt_s: float) -> np.ndarray:
    """``D_j`` in bit/J, ``[B, N]``, for UAVs at ``uav_pos_m [B, N, 3]``, users ``[B, 2, U]``, ``active [B, N]``
    (the ones transmitting) and last step's energy ``energy_j [B, N]``; 0 for inactive UAVs."""
    power = radio.received_power_w(uav_pos_m, user_xy_m, active)  # [B, N, U] float32, inactive rows are 0
    noise = np.float32(radio.noise_w)
    total = power.sum(axis=1)  # [B, U]
    n = power.shape[1]
    if n > 1:
        top2 = -np.partition(-power, 1, axis=1)[:, :2]  # strongest and second strongest per user
        best, second = top2[:, 0], top2[:, 1]
    else:
        best, second = power[:, 0], np.zeros_like(power[:, 0])
    bits_all = _bits(best, total - best + noise, radio, dt_s)  # [B]
    # Without j: the strongest of the others is the second strongest where j was the strongest.
    j_best = power >= best[:, None, :]
    best_wo = np.where(j_best, second[:, None, :], best[:, None, :])  # [B, N, U]
    bits_wo = _bits(best_wo, total[:, None, :] - power - best_wo + noise, radio, dt_s)  # [B, N]
    energy = np.where(active, energy_j, 0.0)
    e_all = energy.sum(axis=-1, keepdims=True)
    e_wo = e_all - energy
    g_all = np.divide(bits_all[:, None], e_all, out=np.zeros_like(e_all), where=e_all > 0)
    g_wo = np.divide(bits_wo, e_wo, out=np.zeros_like(e_wo), where=e_wo > 0)
    return np.where(active, g_all - g_wo, 0.0)
