"""One Gauss-Markov step of the mobile users in two compiled passes (numba), when numba is installed.

:meth:`~sim_bridge.world.users.GaussMarkovUsers.step` is some twenty numpy calls over ``[B, n]`` float32: for one
world they cost far more than the arithmetic, and for thousands each is another pass over memory. Its cosines,
sines and ``log1p`` stay numpy's (numpy's float32 cos/sin are its own SIMD code, which a compiled loop would not
match bit for bit); everything around them runs here, in the same float32 operations in the same order, so the
numbers are the same bit for bit (tests/unit/test_env.py compares whole episodes of both paths):

1. :func:`angles`: the headings ``direction`` and the Box-Muller angles ``2 pi u1`` into one array, and ``-u0``
   into another, so that one ``np.cos``, one ``np.sin`` and one ``np.log1p`` serve the whole step;
2. :func:`move`: positions, reflection at the edges, the new speeds and headings, and the radio's user features.
"""

from __future__ import annotations

import numpy as np

from .compiled import AVAILABLE, jit

__all__ = ["AVAILABLE", "angles", "move"]


def _angles(direction, uniforms, two_pi, heading_angle, minus_u0, lo, hi):
    """``heading_angle [2, B*n]`` gets the headings (row 0) and ``two_pi * u1`` (row 1); ``minus_u0`` gets
    ``-u0``, the argument of Box-Muller's ``log1p`` (``uniforms [2, B, n]`` as numpy drew them); worlds ``lo`` to
    ``hi`` (excluded)."""
    d, u0, u1 = direction.reshape(-1), uniforms[0].reshape(-1), uniforms[1].reshape(-1)
    n = direction.shape[1]
    for k in range(lo * n, hi * n):
        heading_angle[0, k] = d[k]
        heading_angle[1, k] = two_pi * u1[k]
        minus_u0[k] = -u0[k]


def _move(xy, speed, direction, mean_direction, speed_pull, dir_pull, cos_, sin_, log1p_minus_u0, c, feat, lo, hi):
    """Advance the users of worlds ``lo`` to ``hi`` (excluded) of ``xy [2, B, n]`` by one step (see
    GaussMarkovUsers.step for the model), in place.

    ``cos_``/``sin_ [2, B*n]``: numpy's cos and sin of :func:`_angles`' rows (headings, Box-Muller angles);
    ``c`` float32 ``(dt, size_x, size_y, pi, alpha, 1 - alpha, speed noise, direction noise, speed min, speed max,
    -2)``; ``feat [B, 4, U]``: the radio's user features, whose last ``n`` columns get ``x, y, x^2 + y^2``."""
    dt, size_x, size_y, pi, alpha, one_minus_alpha = c[0], c[1], c[2], c[3], c[4], c[5]
    speed_noise, dir_noise, speed_min, speed_max, minus_two = c[6], c[7], c[8], c[9], c[10]
    zero = np.float32(0.0)
    n = speed.shape[1]
    first = feat.shape[2] - n
    for w in range(lo, hi):
        for i in range(n):
            k = w * n + i
            dist = speed[w, i] * dt
            x = xy[0, w, i] + dist * cos_[0, k]
            y = xy[1, w, i] + dist * sin_[0, k]
            d, m = direction[w, i], mean_direction[w, i]
            # Reflection, as selects: off a north/south wall (x) d -> pi - d, off an east/west wall (y) d -> -d,
            # and the pull follows the mirrored mean.
            cross_x = (x < zero) | (x > size_x)
            x = min(max(-x if x < zero else np.float32(2) * size_x - x, zero), size_x) if cross_x else x
            d, m = (pi - d, pi - m) if cross_x else (d, m)
            cross_y = (y < zero) | (y > size_y)
            y = min(max(-y if y < zero else np.float32(2) * size_y - y, zero), size_y) if cross_y else y
            d, m = (-d, -m) if cross_y else (d, m)
            dir_pull[w, i] = one_minus_alpha * m if cross_x | cross_y else dir_pull[w, i]
            mean_direction[w, i] = m
            xy[0, w, i], xy[1, w, i] = x, y
            feat[w, 0, first + i], feat[w, 1, first + i] = x, y
            feat[w, 2, first + i] = x * x + y * y
            # Box-Muller: radius sqrt(-2 log(1 - u0)), angle 2 pi u1.
            radius = np.sqrt(minus_two * log1p_minus_u0[k])
            s = speed[w, i] * alpha + speed_pull[w, i] + radius * cos_[1, k] * speed_noise
            speed[w, i] = min(max(s, speed_min), speed_max)
            direction[w, i] = d * alpha + dir_pull[w, i] + radius * sin_[1, k] * dir_noise


angles, move = jit(_angles), jit(_move)
