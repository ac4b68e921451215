"""One UAV's observation and target in Python floats, for the agent daemon: :mod:`policies.mdp`'s numbers, bit for
bit.

A flying agent builds one observation per world step (``pos_m (3,)``, its neighbour table), on the path whose every
microsecond its whole fleet waits for. :func:`policies.mdp.encode_observation` and
:func:`~policies.mdp.encode_neighbour_observation` spend some thirty small numpy calls on it, more than the
arithmetic; here the same float64 operations run on Python floats (IEEE either way), rounded to float32 where the
array code stores into its float32 arrays, clipped as numpy's loops clip (NaN stays NaN, a tie goes to the bound),
ordered as its stable argsort orders. :mod:`policies.mdp` stays the one definition; this module follows it line by
line, and tests/unit/test_mdp.py holds it to it over random cases (NaN, -0.0, ties, neighbours at the range).
"""

from __future__ import annotations

import array
import functools
import math
import struct
from typing import Any

import numpy as np

from .mdp import N_ACTIONS, NEIGHBOUR_FEATURES, AgentSpec, action_targets

__all__ = ["action_target", "neighbour_observation", "observation"]

_FIVE_FLOAT32 = struct.Struct("5f")


def observation(spec: AgentSpec, pos_m: Any, served_count: float, energy_j: float) -> np.ndarray:
    """:func:`policies.mdp.encode_observation` of one UAV: ``[5]`` float32."""
    return np.array(_own_features(spec, pos_m, served_count, energy_j), dtype=np.float32)


def neighbour_observation(spec: AgentSpec, pos_m: Any, served_count: float, energy_j: float,
                          neighbour_pos_m: Any, neighbour_served: Any) -> np.ndarray:
    """:func:`policies.mdp.encode_neighbour_observation` of one UAV ``pos_m (3,)`` hearing M neighbours
    (``neighbour_pos_m [M, 3]``, ``neighbour_served [M]``, M may be 0): ``[spec.obs_dim]`` float32."""
    own = _own_features(spec, pos_m, served_count, energy_j)
    k = spec.neighbour_slots
    if k == 0:
        return np.array(own, dtype=np.float32)
    rel = np.asarray(neighbour_pos_m, dtype=float).reshape(-1, 3) - np.asarray(pos_m, dtype=float)
    dist2 = np.einsum("...k,...k->...", rel, rel).tolist()  # the array code's own sum (its order of adding)
    served, rel_m = np.asarray(neighbour_served, dtype=float).reshape(-1).tolist(), rel.tolist()
    range_m, users = spec.broadcast_range_m, max(1, spec.n_users)
    limit = range_m**2
    # The array code's stable argsort of (heard: dist2, else inf) over the neighbours padded with unheard slots.
    keys = [d if d <= limit else math.inf for d in dist2] + [math.inf] * (k - len(dist2))
    slots: list[float] = []
    for j in sorted(range(len(keys)), key=keys.__getitem__)[:k]:
        if j >= len(dist2):
            slots += (0.0,) * NEIGHBOUR_FEATURES
            continue
        present = 1.0 if dist2[j] <= limit else 0.0  # an empty slot is all zeros (-0.0 for a negative offset)
        dx, dy, dh = rel_m[j]
        slots += [_clip(dx / range_m, -1.0, 1.0) * present, _clip(dy / range_m, -1.0, 1.0) * present,
                  _clip(dh / range_m, -1.0, 1.0) * present, _clip(served[j] / users, 0.0, 1.0) * present, present]
    return np.array(own + slots, dtype=np.float32)


def action_target(spec: AgentSpec, pos_m: Any, action: int) -> np.ndarray:
    """:func:`policies.mdp.action_targets` of one UAV and one action: ``[3]`` float64, the move stopped at the
    bounds."""
    if not 0 <= action < N_ACTIONS:
        return action_targets(spec, np.asarray(pos_m, dtype=float), np.int64(action))  # its refusal, worded there
    (mx, my, mh), (lx, ly, lh), (hx, hy, hh) = _moves_and_bounds(spec, action)
    x, y, h = (float(v) for v in pos_m)
    return np.array([_clip(x + mx, lx, hx), _clip(y + my, ly, hy), _clip(h + mh, lh, hh)])


@functools.lru_cache(maxsize=64)
def _moves_and_bounds(spec: AgentSpec, action: int) -> tuple[tuple[float, ...], ...]:
    return (tuple(spec.action_moves_m[action].tolist()), tuple(spec.bounds_lo_m.tolist()),
            tuple(spec.bounds_hi_m.tolist()))


def _own_features(spec: AgentSpec, pos_m: Any, served_count: float, energy_j: float) -> list[float]:
    """encode_observation's five features: stored into float32, ``-= obs_offset`` and ``/= obs_scale`` in
    float64 each rounded back to float32, then clipped to ``[0, OBS_CEILING]``."""
    x, y, h = (float(v) for v in pos_m)
    (ox, oy, oh, oc, oe), (sx, sy, sh, sc, se) = _affine(spec)
    x, y, h, c, e = _float32(x, y, h, float(served_count), float(energy_j))
    x, y, h, c, e = _float32(x - ox, y - oy, h - oh, c - oc, e - oe)
    x, y, h, c, e = _float32(x / sx, y / sy, h / sh, c / sc, e / se)
    return [_clip(x, 0.0, 1.0), _clip(y, 0.0, 1.0), _clip(h, 0.0, 1.0), _clip(c, 0.0, 1.0), _clip(e, 0.0, math.inf)]


@functools.lru_cache(maxsize=16)
def _affine(spec: AgentSpec) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """``(obs_offset, obs_scale)`` of a spec as Python floats (a spec is frozen, so this is computed once)."""
    return tuple(spec.obs_offset.tolist()), tuple(spec.obs_scale.tolist())


def _float32(*values: float) -> tuple[float, ...]:
    """Five floats rounded to float32 as numpy's casts round them (to nearest, +-inf beyond the range)."""
    try:
        return _FIVE_FLOAT32.unpack(_FIVE_FLOAT32.pack(*values))
    except OverflowError:  # struct refuses a finite value beyond float32's range, which the cast makes inf
        return tuple(array.array("f", values))


def _clip(v: float, lo: float, hi: float) -> float:
    """``np.clip`` (or ``np.maximum`` then ``np.minimum``) of one float as numpy's loops compute it."""
    if v != v:
        return v
    v = v if v > lo else lo
    return v if v < hi else hi
