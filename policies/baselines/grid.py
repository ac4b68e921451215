"""Fixed grid placement: UAV j flies to the centre of cell j of a regular grid at one altitude, then hovers.

The simplest thing a practitioner would try, and a per-agent rule on the agent's own observation (its position)
and its index. The bounds are cut into ``rows x cols`` equal cells (:func:`grid_shape`: the most square layout
with ``rows <= cols`` and ``rows * cols >= N``, e.g. 1x2, 2x2, 2x3, 2x4, 2x5, 3x4), cells numbered row by row;
with a spare cell (N = 5, 7, ...) the last row is shorter and its cells are spread evenly. Each step the UAV takes
the move that reduces its largest remaining error (x, y, then altitude on a tie), and hovers once every error is
within half a step.
"""

from __future__ import annotations

import math

import numpy as np

from ..mdp import ACTION_NAMES, AgentSpec

__all__ = ["TUNED_ALTITUDE_M", "GridPolicy", "grid_cells_m", "grid_shape"]

# The grid's best altitude per fleet size on the default scenario, on a 20 m grid from 210 m (16 worlds, seed 5:
# research/results.md, section 2). A reference, not a default: the grid is at 350 m.
TUNED_ALTITUDE_M = {2: 390.0, 4: 370.0, 6: 330.0, 8: 230.0, 10: 230.0, 12: 230.0}

HOVER = ACTION_NAMES.index("hover")
# Action for a positive / negative error along x, y, h.
_PLUS = np.array([ACTION_NAMES.index(a) for a in ("+x", "+y", "+z")])
_MINUS = np.array([ACTION_NAMES.index(a) for a in ("-x", "-y", "-z")])


def grid_shape(n_uavs: int) -> tuple[int, int]:
    """``(rows, cols)``: the most square grid with ``rows <= cols`` holding ``n_uavs`` cells."""
    if n_uavs < 1:
        raise ValueError(f"a grid needs at least 1 UAV, got {n_uavs}")
    rows = max(1, math.isqrt(n_uavs))
    while rows * math.ceil(n_uavs / rows) < n_uavs:
        rows += 1
    cols = math.ceil(n_uavs / rows)
    return rows, cols


def grid_cells_m(spec: AgentSpec, n_uavs: int, altitude_m: float) -> np.ndarray:
    """``[N, 3]`` cell centres (x, y, h) in metres; rows along x, columns along y."""
    rows, cols = grid_shape(n_uavs)
    cells = []
    for r in range(rows):
        in_row = min(cols, n_uavs - r * cols)
        x = spec.x_min_m + (r + 0.5) * (spec.x_max_m - spec.x_min_m) / rows
        for c in range(in_row):
            y = spec.y_min_m + (c + 0.5) * (spec.y_max_m - spec.y_min_m) / in_row
            cells.append((x, y, altitude_m))
    return np.array(cells)


class GridPolicy:
    name = "grid"

    def __init__(self, spec: AgentSpec | None = None, altitude_m: float = 350.0, seed: int | None = None):
        """``altitude_m``: the altitude of every cell, within the spec's bounds (default 350 m, the issue's; the best
        altitude depends on the fleet size: :data:`TUNED_ALTITUDE_M`)."""
        del seed
        if spec is None:
            from sim_bridge.world import load_scenario  # only for the default; a drone passes its own spec

            spec = AgentSpec.from_scenario(load_scenario())
        if not spec.h_min_m <= altitude_m <= spec.h_max_m:
            raise ValueError(f"grid altitude_m must lie in the altitude bounds {spec.h_min_m:g}..{spec.h_max_m:g} "
                             f"m, got {altitude_m:g}")
        self.agent_spec, self.altitude_m = spec, float(altitude_m)
        self._targets: dict[int, np.ndarray] = {}

    def targets_norm(self, n_uavs: int) -> np.ndarray:
        """``[N, 3]`` cell centres in the observation's normalised coordinates."""
        if n_uavs not in self._targets:
            s = self.agent_spec
            self._targets[n_uavs] = (grid_cells_m(s, n_uavs, self.altitude_m) - s.obs_offset[:3]) / s.obs_scale[:3]
        return self._targets[n_uavs]

    def act(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs)
        s = self.agent_spec
        err = self.targets_norm(obs.shape[-2]) - obs[..., :3]  # [..., N, 3], agent j towards cell j
        half_step = 0.5 * np.array([s.horizontal_step_m, s.horizontal_step_m, s.vertical_step_m]) / s.obs_scale[:3]
        steps_left = np.abs(err) / half_step  # in half steps, so axes of different step lengths compare fairly
        axis = steps_left.argmax(axis=-1)
        far = np.take_along_axis(steps_left, axis[..., None], -1)[..., 0] > 1.0
        sign = np.take_along_axis(err, axis[..., None], -1)[..., 0] > 0
        return np.where(far, np.where(sign, _PLUS[axis], _MINUS[axis]), HOVER)
