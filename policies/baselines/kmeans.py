"""Centralised k-means placement: the strong reference that knows every user's position (evaluation only).

Every ``replan_every_steps`` steps (and at an episode's first step) it clusters the users where they are now into
N groups (k-means++ then Lloyd, per world), puts one UAV over each centre (assignment minimising the fleet's total
flight distance: the Hungarian method when scipy is installed, else greedy nearest pairs), and picks the altitudes
by searching the world's true SINR model with the whole fleet at its new place: first one altitude for all, then
each UAV's in turn (one sweep of coordinate ascent), maximising the users' total rate. With the fleet hovering, the
energy per step barely depends on altitude, so the largest rate is the largest energy efficiency. Each step a UAV
takes the discrete move that most reduces its largest remaining error (x, y or h, in steps), as the grid does.

No agent knows every user, so this is not a decentralised policy: it reads the environment. Interface:
``bind(env)`` once (a :class:`~policies.env.BatchedFleetEnv`), then ``act(obs)``; or ``act(obs, env)`` each step.
A new episode is seen from the world's step counter going back.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sim_bridge.world import radio_fused

from ..mdp import ACTION_NAMES

__all__ = ["KMeansPolicy", "assign_min_distance", "kmeans_centres", "search_altitudes"]

HOVER = ACTION_NAMES.index("hover")
_PLUS = np.array([ACTION_NAMES.index(a) for a in ("+x", "+y", "+z")])
_MINUS = np.array([ACTION_NAMES.index(a) for a in ("-x", "-y", "-z")])


def kmeans_centres(points_m: np.ndarray, k: int, rng: np.random.Generator, iterations: int = 10) -> np.ndarray:
    """``[B, k, 2]`` centres of ``points_m [B, U, 2]``: k-means++ seeding, then ``iterations`` Lloyd steps."""
    b, u, _ = points_m.shape
    rows = np.arange(b)
    centres = np.empty((b, k, 2))
    centres[:, 0] = points_m[rows, rng.integers(0, u, b)]
    d2 = np.sum(np.square(points_m - centres[:, :1]), axis=-1)  # [B, U] to the nearest centre so far
    for c in range(1, k):
        cdf = np.cumsum(d2, axis=1)
        pick = (cdf < rng.uniform(0, 1, b)[:, None] * cdf[:, -1:]).sum(axis=1).clip(max=u - 1)
        centres[:, c] = points_m[rows, pick]
        d2 = np.minimum(d2, np.sum(np.square(points_m - centres[:, c:c + 1]), axis=-1))
    px, py = points_m[:, :, None, 0], points_m[:, :, None, 1]
    keys_offset = (rows * k)[:, None]
    for _ in range(iterations):
        # Squared distances [B, U, k] as dx^2 + dy^2: the same numbers as summing the squares over the last axis,
        # without [B, U, k, 2] temporaries.
        dist = px - centres[:, None, :, 0]
        dist *= dist
        dy = py - centres[:, None, :, 1]
        dy *= dy
        dist += dy
        keys = (dist.argmin(axis=2) + keys_offset).ravel()  # [B * U] bin (world, nearest centre)
        counts = np.bincount(keys, minlength=b * k).reshape(b, k)
        # Each cluster's coordinate sums, added in the users' order from 0 as a one-hot product sums them.
        sums = np.stack([np.bincount(keys, points_m[..., d].ravel(), b * k).reshape(b, k) for d in (0, 1)], -1)
        centres = np.where(counts[..., None] > 0, sums / np.maximum(counts, 1)[..., None], centres)  # empty: kept
    return centres


def assign_min_distance(uav_xy_m: np.ndarray, centres_m: np.ndarray) -> np.ndarray:
    """``[B, N]`` index of the centre each UAV flies to, minimising total distance (Hungarian, or greedy)."""
    cost = np.sqrt(np.sum(np.square(uav_xy_m[:, :, None, :] - centres_m[:, None, :, :]), axis=-1))  # [B, N, N]
    b, n, _ = cost.shape
    try:
        from scipy.optimize import linear_sum_assignment
    except ImportError:
        linear_sum_assignment = None
    if linear_sum_assignment is not None:
        out = np.empty((b, n), dtype=int)
        for w in range(b):
            rows, cols = linear_sum_assignment(cost[w])
            out[w, rows] = cols
        return out
    out = np.full((b, n), -1)
    cost = cost.copy()
    rows = np.arange(b)
    for _ in range(n):  # greedy: the globally nearest free (UAV, centre) pair, n times
        flat = cost.reshape(b, -1).argmin(axis=1)
        uav, centre = flat // n, flat % n
        out[rows, uav] = centre
        cost[rows, uav, :] = np.inf
        cost[rows, :, centre] = np.inf
    return out


def search_altitudes(radio: Any, user_feat: np.ndarray, active: np.ndarray, xy_m: np.ndarray,
                     heights_m: np.ndarray) -> np.ndarray:
    """``[B, N]`` altitudes for a fleet at ``xy_m [B, N, 2]`` maximising the users' total rate: first one of
    ``heights_m`` for all, then each UAV's in turn with the others held (one sweep of coordinate ascent).

    The sums are the ones ``radio.link(...).rate_bps.sum(axis=1)`` would give, bit for bit, but a UAV's search
    recomputes only its own row of received power: the others' rows, the strongest of them and the running sum
    before its row are kept, and the rows after it are added in the same order as the full sum adds them.
    """
    b, n, _ = xy_m.shape
    pos = np.empty((b, n, 3))
    pos[..., :2] = xy_m
    best_rate, best_h = np.full(b, -1.0), np.full(b, heights_m[0])
    compiled = radio.compiled and radio_fused.AVAILABLE
    for h in heights_m:  # one altitude for the whole fleet
        pos[..., 2] = h
        if compiled:
            rate = radio.link(pos, user_feat, active).rate_bps.sum(axis=1)
        else:
            power = radio.tagged_power_w(pos, user_feat, active)
            rate = _total_rate_bps(radio, power.max(axis=1), power.sum(axis=1))
        better = rate > best_rate
        best_rate, best_h = np.where(better, rate, best_rate), np.where(better, h, best_h)
    alt = np.repeat(best_h[:, None], n, axis=1)
    for j in range(n):  # then each UAV's own, the others held
        pos[..., 2] = alt
        power = radio.tagged_power_w(pos, user_feat, active)  # [B, N, U] at the current altitudes
        others = np.delete(power, j, axis=1)
        strongest = others.max(axis=1) if n > 1 else None
        before = power[:, :j].sum(axis=1) if j else None  # power.sum adds the rows in order
        trial = np.empty((b, len(heights_m), 3))
        trial[..., :2] = xy_m[:, j, None]
        trial[..., 2] = heights_m
        rows = radio.tagged_power_w(trial, user_feat, np.repeat(active[:, j, None], len(heights_m), axis=1),
                                    uav_index=j, n_uavs=n)  # [B, H, U]: UAV j at every height
        rates = (_trial_rates_compiled if compiled else _trial_rates)(radio, power, before, strongest, rows, j)
        for k, h in enumerate(heights_m):
            better = rates[:, k] > best_rate
            best_rate, alt[:, j] = np.where(better, rates[:, k], best_rate), np.where(better, h, alt[:, j])
    return alt


def _trial_rates(radio, power, before, strongest, rows, j):
    """``[B, H]`` the users' total rate for each of UAV j's trial rows ``rows [B, H, U]``: the sum adds the rows
    before j, the trial row, then the rows after j, in the order ``power.sum(axis=1)`` adds them."""
    rates = []
    for k in range(rows.shape[1]):
        row = rows[:, k]
        total = row.copy() if before is None else before + row
        for i in range(j + 1, power.shape[1]):
            total += power[:, i]
        rates.append(_total_rate_bps(radio, row if strongest is None else np.maximum(strongest, row), total))
    return np.stack(rates, axis=1)


def _trial_rates_compiled(radio, power, before, strongest, rows, j):
    """``[B, H]`` the users' total rate for each of UAV j's trial rows, as :func:`_total_rate_bps` sums it: two
    compiled passes (radio_fused) around numpy's log2, taken of the connected users only (the others' rate is 0),
    and numpy's float32 sum."""
    b, _, u = power.shape
    zeros = np.zeros((b, u), dtype=np.float32)
    one_plus, where = np.empty(rows.size, dtype=np.float32), np.empty(rows.size, dtype=np.intp)
    count = radio_fused.trial_sinr(power, zeros if before is None else before,
                                   zeros if strongest is None else strongest, rows, j, np.float32(radio.noise_w),
                                   np.float32(radio.sinr_threshold), one_plus, where)
    rate = np.zeros(rows.shape, dtype=np.float32)
    radio_fused.scatter_rate(np.log2(one_plus[:count]), where[:count], np.float32(radio.bandwidth_hz),
                             rate.reshape(-1))
    return rate.sum(axis=2)


def _total_rate_bps(radio: Any, best_w: np.ndarray, total_w: np.ndarray) -> np.ndarray:
    """``[B]`` the users' total rate (float32, as the world's link sums it) from their best and total power."""
    return radio.rate_bps(radio.sinr(best_w, total_w))[0].sum(axis=1)


class KMeansPolicy:
    name = "kmeans"
    needs_env = True  # the evaluation passes the environment: see bind() and act()

    def __init__(self, seed: int | None = None, replan_every_steps: int = 50, altitude_step_m: float = 10.0,
                 iterations: int = 10):
        """``replan_every_steps``: steps between re-clusterings (users move up to 15 m/s); ``altitude_step_m``:
        spacing of the altitudes searched between the bounds."""
        if replan_every_steps < 1 or altitude_step_m <= 0 or iterations < 1:
            raise ValueError(f"kmeans: replan_every_steps and iterations must be at least 1 and altitude_step_m "
                             f"positive, got {replan_every_steps}, {iterations}, {altitude_step_m}")
        self.rng = np.random.default_rng(seed)
        self.replan_every_steps, self.altitude_step_m, self.iterations = replan_every_steps, altitude_step_m, iterations
        self.env: Any = None
        self.targets_m: np.ndarray | None = None
        self._last_step = -1

    def bind(self, env: Any) -> KMeansPolicy:
        self.env, self.targets_m, self._last_step = env, None, -1
        return self

    def act(self, obs: np.ndarray, env: Any = None) -> np.ndarray:
        if env is not None and env is not self.env:
            self.bind(env)
        if self.env is None:
            raise TypeError("kmeans needs the world: call policy.bind(env) first, or act(obs, env)")
        w = self.env.world
        if self.targets_m is None or w.steps < self._last_step or w.steps % self.replan_every_steps == 0:
            if w.steps != self._last_step or self.targets_m is None:
                self.targets_m = self.plan()
        self._last_step = w.steps
        return self.moves_towards(w.uav_pos_m, self.targets_m)

    def plan(self) -> np.ndarray:
        """``[B, N, 3]`` target positions for the users where they are now."""
        w, spec = self.env.world, self.env.spec
        centres = kmeans_centres(w.user_pos_m, w.n_uavs, self.rng, self.iterations)
        centres = np.clip(centres, [spec.x_min_m, spec.y_min_m], [spec.x_max_m, spec.y_max_m])
        order = assign_min_distance(w.uav_pos_m[..., :2], centres)
        target = np.empty(w.uav_pos_m.shape)
        target[..., :2] = np.take_along_axis(centres, order[..., None], axis=1)
        target[..., 2] = self._search_altitudes(target[..., :2])
        return target

    def _search_altitudes(self, xy_m: np.ndarray) -> np.ndarray:
        w, spec = self.env.world, self.env.spec
        heights = np.arange(spec.h_min_m, spec.h_max_m + 1e-9, self.altitude_step_m)
        return search_altitudes(w.radio, w._user_feat, w.alive, xy_m, heights)

    def moves_towards(self, pos_m: np.ndarray, target_m: np.ndarray) -> np.ndarray:
        """``[B, N]`` the move reducing each UAV's largest error in steps; hover within half a step."""
        spec = self.env.spec
        err = target_m - pos_m
        steps_left = np.abs(err) / np.array([spec.horizontal_step_m, spec.horizontal_step_m, spec.vertical_step_m])
        axis = steps_left.argmax(axis=-1)
        far = np.take_along_axis(steps_left, axis[..., None], -1)[..., 0] > 0.5
        sign = np.take_along_axis(err, axis[..., None], -1)[..., 0] > 0
        return np.where(far, np.where(sign, _PLUS[axis], _MINUS[axis]), HOVER)
