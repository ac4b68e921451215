"""Ground users: static users in Gaussian hotspots over a uniform background, and Gauss-Markov mobile users.

Gauss-Markov mobility follows Camp, Boleng, Davies (2002), section 2.7: each user keeps a speed ``s`` and a
direction ``d`` that relax towards its own mean values with memory ``alpha`` and Gaussian innovations,

    s_n = alpha s_{n-1} + (1 - alpha) s_mean + sqrt(1 - alpha^2) N(0, sigma_s)
    d_n = alpha d_{n-1} + (1 - alpha) d_mean + sqrt(1 - alpha^2) N(0, sigma_d)

and moves by ``s_{n-1} (cos d_{n-1}, sin d_{n-1}) dt``. Speeds are clipped to their limits. A user that would
leave the area is reflected at the edge, and its current and mean directions are mirrored with it (so it does not
keep pushing into the wall). Directions are never wrapped: wrapping one of ``d``, ``d_mean`` would break the
linear mix above.

Mobile positions are ``[2, worlds, users]`` float32 (x north block, y east block, metres); all randomness comes
from the caller's generator.
"""

from __future__ import annotations

import math

import numpy as np

from . import mobility_fused
from .parallel import one_range, over_worlds
from .scenario import Scenario

__all__ = ["place_static_users", "GaussMarkovUsers", "box_muller"]


def place_static_users(s: Scenario, rng: np.random.Generator, n_worlds: int) -> np.ndarray:
    """Static users ``[B, 2, static_count]`` (rows x, y): hotspot clusters clipped to the area, then background."""
    u = s.users
    size = np.array([s.area.size_x_m, s.area.size_y_m])[:, None]
    n = u.static_count
    n_hot = int(round(n * u.hotspot_share)) if u.hotspot_count > 0 else 0
    xy = np.empty((n_worlds, 2, n), dtype=np.float32)
    if n_hot:
        margin = u.hotspot_margin_m
        centres = rng.uniform(margin, size - margin, size=(n_worlds, 2, u.hotspot_count))
        which = rng.integers(0, u.hotspot_count, size=(n_worlds, 1, n_hot))
        hot = np.take_along_axis(centres, np.broadcast_to(which, (n_worlds, 2, n_hot)), axis=2)
        hot += rng.normal(0.0, u.hotspot_sigma_m, size=hot.shape)
        xy[:, :, :n_hot] = np.clip(hot, 0.0, size)
    xy[:, :, n_hot:] = rng.uniform(0.0, size, size=(n_worlds, 2, n - n_hot))
    return xy


def box_muller(uniforms: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two independent N(0, 1) float32 arrays from ``uniforms [2, ...]`` in [0, 1) (Box-Muller transform).

    numpy's own float32 normal draw costs about twice as much for the 400,000 pairs a 2,000-world step needs;
    Box-Muller is exact and uses only uniforms and vectorised float32 log, sqrt, cos and sin.
    """
    radius = np.sqrt(np.float32(-2.0) * np.log1p(-uniforms[0]))  # 1 - u lies in (0, 1]: no log(0)
    angle = np.float32(2.0 * math.pi) * uniforms[1]
    return radius * np.cos(angle), radius * np.sin(angle)


class GaussMarkovUsers:
    """State and motion of the mobile users of ``n_worlds`` independent worlds (float32 state)."""

    def __init__(self, s: Scenario, rng: np.random.Generator, n_worlds: int):
        m = s.mobility
        n = s.users.mobile_count
        f32 = np.float32
        self._alpha = f32(m.alpha)
        innovation = math.sqrt(max(0.0, 1.0 - m.alpha**2))
        self._speed_noise = f32(innovation * m.speed_noise_std_mps)
        self._dir_noise = f32(innovation * m.direction_noise_std_rad)
        self._speed_lim = (f32(m.speed_min_mps), f32(m.speed_max_mps))
        self._size = (f32(s.area.size_x_m), f32(s.area.size_y_m))
        # [2, B, n] (x block, then y block): each coordinate contiguous, so every update is one flat SIMD loop.
        self.xy_m = np.empty((2, n_worlds, n), dtype=f32)
        self.xy_m[0] = rng.uniform(0.0, s.area.size_x_m, size=(n_worlds, n))
        self.xy_m[1] = rng.uniform(0.0, s.area.size_y_m, size=(n_worlds, n))
        self.mean_speed_mps = rng.uniform(m.speed_min_mps, m.speed_max_mps, size=(n_worlds, n)).astype(f32)
        self.mean_direction_rad = rng.uniform(0.0, 2.0 * math.pi, size=(n_worlds, n)).astype(f32)
        self.speed_mps = self.mean_speed_mps.copy()
        self.direction_rad = self.mean_direction_rad.copy()
        # Constant parts of the update, precomputed once: (1 - alpha) * mean.
        self._speed_pull = (1 - self._alpha) * self.mean_speed_mps
        self._dir_pull = (1 - self._alpha) * self.mean_direction_rad
        self._fused: tuple[np.ndarray, ...] | None = None  # step_compiled's buffers and constants
        self._fused_consts: np.ndarray | None = None

    def tile(self, n_worlds: int) -> None:
        """Copy the state of a one-world instance to ``n_worlds`` identical worlds (a fixed layout)."""
        if self.xy_m.shape[1] != 1:
            raise ValueError(f"tile needs a one-world state, this one has {self.xy_m.shape[1]} worlds")
        self.xy_m = np.repeat(self.xy_m, n_worlds, axis=1)
        for name in ("mean_speed_mps", "mean_direction_rad", "speed_mps", "direction_rad", "_speed_pull",
                     "_dir_pull"):
            setattr(self, name, np.repeat(getattr(self, name), n_worlds, axis=0))

    @property
    def still(self) -> bool:
        """True when no user can move (every speed limit is 0): a step changes nothing and is skipped."""
        return self._speed_lim[1] == 0

    def step(self, dt_s: float, rng: np.random.Generator) -> None:
        """Advance every mobile user by ``dt_s`` (in place)."""
        if self.still:
            return
        speed, direction = self.speed_mps, self.direction_rad
        dist = speed * np.float32(dt_s)
        self.xy_m[0] += dist * np.cos(direction)
        self.xy_m[1] += dist * np.sin(direction)
        self._reflect()
        noise_speed, noise_dir = box_muller(rng.random((2,) + speed.shape, dtype=np.float32))
        speed *= self._alpha
        speed += self._speed_pull
        noise_speed *= self._speed_noise
        speed += noise_speed
        np.maximum(speed, self._speed_lim[0], out=speed)
        np.minimum(speed, self._speed_lim[1], out=speed)
        direction *= self._alpha
        direction += self._dir_pull
        noise_dir *= self._dir_noise
        direction += noise_dir

    def step_compiled(self, dt_s: float, rng: np.random.Generator, user_feat: np.ndarray, threads: int = 1) -> None:
        """:meth:`step` in two compiled passes (:mod:`.mobility_fused`, the same numbers bit for bit), writing the
        new positions and their norms into the last ``n`` columns of the radio's ``user_feat [B, 4, U]`` too;
        ranges of worlds on ``threads`` threads at once (:mod:`.parallel`: the draw stays one, in this thread)."""
        if self.still:
            return
        speed = self.speed_mps
        uniforms = rng.random((2,) + speed.shape, dtype=np.float32)  # the draw of the numpy path
        f32 = np.float32
        if self._fused is None or self._fused[0].shape[1] != speed.size:
            self._fused = (np.empty((2, speed.size), f32), np.empty((2, speed.size), f32),
                           np.empty((2, speed.size), f32), np.empty(speed.size, f32))
        heading_angle, cos_, sin_, log1p_minus_u0 = self._fused
        if self._fused_consts is None or self._fused_consts[0] != f32(dt_s):
            self._fused_consts = np.array([dt_s, *self._size, math.pi, self._alpha, 1 - self._alpha,
                                           self._speed_noise, self._dir_noise, *self._speed_lim, -2.0], dtype=f32)
        consts, two_pi, n = self._fused_consts, f32(2.0 * math.pi), speed.shape[1]

        def rows_step(rows: slice) -> None:
            lo, hi = rows.start, rows.stop
            if one_range(speed.shape[0], threads):  # numpy's contiguous loops over the whole arrays
                angle, cos_rows, sin_rows, log_rows = heading_angle, cos_, sin_, log1p_minus_u0
            else:
                flat = slice(lo * n, hi * n)
                angle, cos_rows, sin_rows, log_rows = (heading_angle[:, flat], cos_[:, flat], sin_[:, flat],
                                                       log1p_minus_u0[flat])
            mobility_fused.angles(self.direction_rad, uniforms, two_pi, heading_angle, log1p_minus_u0, lo, hi)
            np.cos(angle, out=cos_rows)
            np.sin(angle, out=sin_rows)
            np.log1p(log_rows, out=log_rows)
            mobility_fused.move(self.xy_m, speed, self.direction_rad, self.mean_direction_rad, self._speed_pull,
                                self._dir_pull, cos_, sin_, log1p_minus_u0, consts, user_feat, lo, hi)

        over_worlds(rows_step, speed.shape[0], threads)

    def _reflect(self) -> None:
        """Fold positions back into the area and mirror the headings of the users that crossed an edge.

        Only the few users that crossed are touched (one step moves a user at most 15 m of a 1 km area), gathered
        by index: a pass over every user per operation cost more than the whole motion update. Off a north/south
        wall (x) ``d -> pi - d``, off an east/west wall (y) ``d -> -d``, both in turn off a corner (``d - pi``).
        """
        f32 = np.float32
        # Flat views of the contiguous state (copy=False raises rather than write into a copy).
        direction, mean, pull = (a.reshape(-1, copy=False)
                                 for a in (self.direction_rad, self.mean_direction_rad, self._dir_pull))
        for axis in (0, 1):
            coord = self.xy_m[axis].reshape(-1, copy=False)
            size = self._size[axis]
            if coord.size == 0 or (coord.min() >= 0 and coord.max() <= size):  # usual: two reductions, no folding
                continue
            # Mirror at 0 (c -> -c) or at the far edge (c -> 2 size - c); users that stayed inside keep their
            # coordinate bit for bit, so a world's history does not depend on what other worlds do. The clip
            # catches a jump longer than the area itself.
            crossed = np.flatnonzero((coord < 0) | (coord > size))
            c = coord[crossed]
            folded = np.where(c < 0, -c, 2 * size - c)
            np.maximum(folded, 0, out=folded)
            np.minimum(folded, size, out=folded)
            coord[crossed] = folded
            for angle in (direction, mean):
                angle[crossed] = f32(math.pi) - angle[crossed] if axis == 0 else -angle[crossed]
            pull[crossed] = (1 - self._alpha) * mean[crossed]
