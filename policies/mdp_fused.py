"""The letter's MDP around a world step in compiled passes (numba), for the training environment.

:class:`~policies.env.BatchedFleetEnv` turns actions into targets (:func:`policies.mdp.action_targets`) and, after
the world's step, computes the neighbourhoods, the rewards and the next observations (:func:`neighbourhood_totals`,
:func:`reward`, :func:`fleet_observation`): some forty small numpy calls, which for one world cost more than the
arithmetic. :func:`targets` and :func:`letter_step` do the same float64 and float32 operations in the same order,
so the same numbers bit for bit (tests/unit/test_env.py compares whole episodes of both paths), for the letter's
MDP: the observation without neighbour slots, the reward of eq. 10-11 over the range neighbourhood. Other MDPs
(neighbour slots, the k nearest, another reward) keep :mod:`policies.mdp`'s numpy path. :mod:`policies.mdp` stays
the one definition; this module follows it line by line and the tests hold it to it.
"""

from __future__ import annotations

import numpy as np

from sim_bridge.world.compiled import AVAILABLE, jit

__all__ = ["AVAILABLE", "applies", "letter_step", "targets"]


def applies(spec, reward_kind: str) -> bool:
    """Whether :func:`letter_step` computes this environment's MDP (else the numpy path of policies.mdp runs)."""
    return AVAILABLE and reward_kind == "letter" and spec.neighbour_slots == 0 and spec.neighbourhood_nearest == 0


def _targets(pos, actions, moves, lo, hi, out):
    """action_targets: ``out [B, N, 3]`` = position plus the action's move, clamped to ``[lo, hi]``; returns
    False (and writes nothing meaningful) if an action lies outside the move table."""
    b, n, _ = pos.shape
    for w in range(b):
        for j in range(n):
            a = actions[w, j]
            if a < 0 or a >= moves.shape[0]:
                return False
            for k in range(3):
                out[w, j, k] = min(max(pos[w, j, k] + moves[a, k], lo[k]), hi[k])
    return True


def _letter_step(pos, served, served_prev, total_prev, energy, energy_prev, alive, was_alive, range2, coop_tie,
                 offset, scale, ceiling, total_out, reward_out, obs_out):
    """After a world step, per UAV j of ``pos [B, N, 3]``: the users served by j and every alive UAV within
    ``sqrt(range2)`` (``total_out``), the reward of eq. 10-11 against ``total_prev`` (0 for a UAV not
    ``was_alive``), and the observation ``(x, y, h, C, e)`` offset, scaled and clamped (float32)."""
    b, n, _ = pos.shape
    f32, zero32 = np.float32, np.float32(0.0)
    for w in range(b):
        for i in range(n):
            total = 0.0
            for j in range(n):
                dx, dy, dz = pos[w, i, 0] - pos[w, j, 0], pos[w, i, 1] - pos[w, j, 1], pos[w, i, 2] - pos[w, j, 2]
                # numpy's einsum sums the three squares in this order (its two-lane loop: x + h, then y).
                if (dx * dx + dz * dz) + dy * dy <= range2:
                    total += served[w, j] * alive[w, j]
            total_out[w, i] = total
            before = total_prev[w, i]
            coop = 1.0 if total > before else (-1.0 if total < before else coop_tie)
            e_now, e_prev = energy[w, i], energy_prev[w, i]
            e_sum = e_now + e_prev
            omega = (e_prev - e_now) / e_sum if e_sum > 0 else 0.0
            change = served[w, i] - served_prev[w, i]
            sign = 1 if change > 0 else (-1 if change < 0 else 0)
            reward_out[w, i] = (coop + omega + sign) * was_alive[w, i]
            features = (f32(pos[w, i, 0]), f32(pos[w, i, 1]), f32(pos[w, i, 2]), f32(served[w, i]), f32(e_now))
            for k in range(5):
                v = f32(f32(np.float64(features[k]) - offset[k]) / scale[k])
                obs_out[w, i, k] = min(max(v, zero32), ceiling[k])


targets, letter_step = jit(_targets), jit(_letter_step)
