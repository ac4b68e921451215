"""What a MAD-DDQN agent observes, does and is rewarded for: the one definition (letter section III, docs/model.md).

The training environment and the flying agent daemon both import this module, so a policy trained in simulation
sees the same numbers in the air. It depends on numpy only (no simulator, no torch). Every function works on
arrays with any leading dimensions ``[..., N]`` (N UAVs).

- Observation of UAV j: ``(x, y, h, C_j, e_j)`` scaled to about [0, 1]: position by the UAV bounds, the number of
  users it serves by the number of users, the energy it spent in the last step by a fixed energy scale. Spec
  version 2 may add ``neighbour_slots`` K: then K slots of ``(dx, dy, dh, C, present)`` follow, one per neighbour
  heard within ``broadcast_range_m`` (nearest first by 3-D distance), built only from what the neighbour bus
  carries (position, users served): offsets by the broadcast range in [-1, 1], users by the number of users,
  ``present`` 1, and all zeros for an empty slot (:func:`encode_neighbour_observation`). K = 0 is version 1's
  observation.
- Actions: ``+x, -x, +y, -y, +z, -z, hover``; horizontal moves of ``horizontal_step_m``, vertical of
  ``vertical_step_m``; a move that would leave the bounds stops at the bound.
- Reward (eq. 10-11): ``coop + omega + sign(C_j - C_j_prev)`` with ``omega = (e_prev - e_now) / (e_now + e_prev)``
  and ``coop = +1`` if the neighbourhood's total connectivity rose since the last step, ``-1`` if it fell and
  ``coop_tie`` if it did not change (-1 in the letter's reading, 0 in the authors' code). The neighbourhood of j is
  either (``neighbourhood_nearest`` 0) j and every active UAV within ``broadcast_range_m`` (3-D distance) now, its
  total compared with the total j computed one step earlier (what j heard then, which is what a UAV that only
  keeps its own history can do); or (``neighbourhood_nearest`` k > 0, the authors' code) the k nearest other
  active UAVs now, their total compared with the same UAVs' connectivity one step earlier.
  Spec version 3 added ``coop_tie`` and ``neighbourhood_nearest``; versions 1 and 2 read as -1 and 0.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "ACTION_NAMES",
    "ACTION_UNIT_MOVES",
    "N_ACTIONS",
    "OBS_CEILING",
    "OBS_DIM",
    "NEIGHBOUR_FEATURES",
    "SPEC_VERSION",
    "SPEC_VERSIONS",
    "AgentSpec",
    "action_targets",
    "encode_neighbour_observation",
    "encode_observation",
    "fleet_observation",
    "nearest_neighbours",
    "neighbourhood_connectivity",
    "neighbourhood_totals",
    "own_neighbourhood_totals",
    "reward",
]

# Bumped whenever the observation encoding, the action table or the reward changes meaning; checkpoints record it.
# Version 2: neighbour slots in the observation (neighbour_slots = 0 observes exactly as version 1).
# Version 3: the reward's tie value and neighbourhood are fields (their defaults reward exactly as version 2).
SPEC_VERSION = 3
SPEC_VERSIONS = (1, 2, 3)  # every version this code reads
# Fields a version before 3 lacks, and the value that reads it as it was meant.
_LATER_FIELDS = {"neighbour_slots": 0, "coop_tie": -1.0, "neighbourhood_nearest": 0}
OBS_DIM = 5  # the agent's own features; spec.obs_dim adds the neighbour slots
NEIGHBOUR_FEATURES = 5  # per slot: dx, dy, dh, users served, present
ACTION_NAMES = ("+x", "-x", "+y", "-y", "+z", "-z", "hover")
# Unit moves in the local frame (x north, y east, h up); scaled by the step lengths of AgentSpec.
ACTION_UNIT_MOVES = np.array(
    [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1], [0, 0, 0]], dtype=float
)
N_ACTIONS = len(ACTION_NAMES)


@dataclass(frozen=True)
class AgentSpec:
    """Every number the observation, actions and reward need; stored in checkpoints beside the weights."""

    x_min_m: float
    x_max_m: float
    y_min_m: float
    y_max_m: float
    h_min_m: float
    h_max_m: float
    n_users: int
    energy_scale_j: float
    horizontal_step_m: float
    vertical_step_m: float
    broadcast_range_m: float
    neighbour_slots: int = 0
    coop_tie: float = -1.0
    neighbourhood_nearest: int = 0
    version: int = SPEC_VERSION

    def __post_init__(self) -> None:
        self._check_types()
        if self.neighbour_slots < 0 or (self.version == 1 and self.neighbour_slots):
            raise ValueError(f"neighbour_slots must be a non-negative integer (0 in spec version 1), got "
                             f"{self.neighbour_slots} in version {self.version}")
        if not -1.0 <= self.coop_tie <= 1.0:
            raise ValueError(f"coop_tie must lie in [-1, 1] (letter -1, authors' code 0), got {self.coop_tie}")
        if self.neighbourhood_nearest < 0:
            raise ValueError(f"neighbourhood_nearest must be 0 (every UAV in broadcast range) or a count of "
                             f"nearest UAVs, got {self.neighbourhood_nearest}")
        if self.version < 3 and (self.coop_tie, self.neighbourhood_nearest) != (-1.0, 0):
            raise ValueError(f"spec version {self.version} knows only the letter's reward (coop_tie -1, "
                             f"neighbourhood_nearest 0); version 3 carries other values")

    def _check_types(self) -> None:
        """Every field a finite number (counts integers): a damaged checkpoint is refused when it is loaded, not
        on the agent's first decision."""
        for f in dataclasses.fields(self):
            value, wants_int = getattr(self, f.name), f.type == "int"
            kind = numbers.Integral if wants_int else numbers.Real
            if isinstance(value, bool) or not isinstance(value, kind) or not math.isfinite(value):
                raise ValueError(f"agent spec {f.name} must be a finite {'integer' if wants_int else 'number'}, "
                                 f"got {value!r}")

    @property
    def obs_dim(self) -> int:
        """Length of one agent's observation: 5 own features and 5 per neighbour slot."""
        return OBS_DIM + NEIGHBOUR_FEATURES * self.neighbour_slots

    @classmethod
    def from_scenario(cls, scenario: Any, neighbour_slots: int = 0) -> AgentSpec:
        """From a ``sim_bridge`` scenario (duck-typed, so the flying agent needs no simulator)."""
        u, a = scenario.uav, scenario.agent
        return cls(
            x_min_m=u.x_min_m, x_max_m=u.x_max_m, y_min_m=u.y_min_m, y_max_m=u.y_max_m,
            h_min_m=u.h_min_m, h_max_m=u.h_max_m,
            n_users=scenario.users.static_count + scenario.users.mobile_count,
            energy_scale_j=a.energy_scale_j, horizontal_step_m=a.horizontal_step_m,
            vertical_step_m=a.vertical_step_m, broadcast_range_m=a.broadcast_range_m,
            neighbour_slots=neighbour_slots, coop_tie=a.coop_tie, neighbourhood_nearest=a.neighbourhood_nearest,
        )

    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> AgentSpec:
        """Rebuild from :meth:`to_dict` of any version in :data:`SPEC_VERSIONS`; refuses another version or
        missing/unknown fields, naming them (fields a version lacks read as that version meant them)."""
        fields = {f.name for f in dataclasses.fields(cls)}
        missing, unknown = fields - set(data) - {"version", *_LATER_FIELDS}, set(data) - fields
        if missing or unknown:
            raise ValueError(f"agent spec: missing {sorted(missing)}, unknown {sorted(unknown)}")
        version = data.get("version", SPEC_VERSION)
        if version not in SPEC_VERSIONS:
            raise ValueError(f"agent spec version {version} is not supported; this code reads versions "
                             f"{', '.join(map(str, SPEC_VERSIONS))}")
        return cls(**dict(data))

    # Derived arrays, computed once per spec (they sit on the per-step path). cached_property works on a frozen
    # dataclass because it writes the instance __dict__ directly.
    @functools.cached_property
    def bounds_lo_m(self) -> np.ndarray:
        return _readonly([self.x_min_m, self.y_min_m, self.h_min_m])

    @functools.cached_property
    def bounds_hi_m(self) -> np.ndarray:
        return _readonly([self.x_max_m, self.y_max_m, self.h_max_m])

    @functools.cached_property
    def action_moves_m(self) -> np.ndarray:
        """``[7, 3]`` displacement of each action in metres."""
        return _readonly(ACTION_UNIT_MOVES * [self.horizontal_step_m, self.horizontal_step_m, self.vertical_step_m])

    @functools.cached_property
    def obs_offset(self) -> np.ndarray:
        return _readonly([self.x_min_m, self.y_min_m, self.h_min_m, 0.0, 0.0])

    @functools.cached_property
    def obs_scale(self) -> np.ndarray:
        """Divisors of the observation: ``(x_max - x_min, y_max - y_min, h_max - h_min, n_users, energy_scale)``."""
        span = self.bounds_hi_m - self.bounds_lo_m
        return _readonly(np.concatenate([np.where(span > 0, span, 1.0), [max(1, self.n_users), self.energy_scale_j]]))


def _readonly(values: Any) -> np.ndarray:
    array = np.array(values, dtype=float)
    array.flags.writeable = False
    return array


OBS_CEILING = np.array([1.0, 1.0, 1.0, 1.0, np.inf], dtype=np.float32)  # the energy feature has no top


def encode_observation(
    spec: AgentSpec, pos_m: np.ndarray, served_count: np.ndarray, energy_j: np.ndarray
) -> np.ndarray:
    """``[..., N, 5]`` float32 observations from positions ``[..., N, 3]``, users served and last step's energy."""
    obs = np.empty(pos_m.shape[:-1] + (OBS_DIM,), dtype=np.float32)
    obs[..., :3] = pos_m
    obs[..., 3] = served_count
    obs[..., 4] = energy_j
    obs -= spec.obs_offset
    obs /= spec.obs_scale
    # A real vehicle may report a position a little outside the bounds: keep the features in [0, 1].
    # (two whole-array ufuncs, not np.clip on a strided slice: its Python wrapper cost a fifth of a one-world call)
    np.maximum(obs, 0.0, out=obs)
    np.minimum(obs, OBS_CEILING, out=obs)
    return obs


def encode_neighbour_observation(
    spec: AgentSpec,
    pos_m: np.ndarray,
    served_count: np.ndarray,
    energy_j: np.ndarray,
    neighbour_pos_m: np.ndarray,
    neighbour_served: np.ndarray,
    neighbour_valid: np.ndarray | None = None,
) -> np.ndarray:
    """``[..., spec.obs_dim]`` float32: the own features of :func:`encode_observation`, then the neighbour slots.

    ``pos_m [..., 3]``, ``served_count [...]``, ``energy_j [...]``: the agent's own; ``neighbour_pos_m [..., M, 3]``
    and ``neighbour_served [..., M]``: what M neighbours broadcast (M may be 0), ``neighbour_valid [..., M]`` which
    of them count (default all). Only valid neighbours within ``broadcast_range_m`` (3-D) fill slots, nearest first.
    A drone calls it with ``pos_m (3,)`` and its neighbour table; the training environment with every UAV at once.
    """
    pos_m = np.asarray(pos_m, dtype=float)
    own = encode_observation(spec, pos_m, np.asarray(served_count), np.asarray(energy_j))
    k = spec.neighbour_slots
    if k == 0:
        return own
    lead = pos_m.shape[:-1]
    nb_pos = np.asarray(neighbour_pos_m, dtype=float).reshape(*lead, -1, 3)
    nb_served = np.asarray(neighbour_served, dtype=float).reshape(*lead, -1)
    rel = nb_pos - pos_m[..., None, :]
    dist2 = np.einsum("...k,...k->...", rel, rel)
    heard = dist2 <= spec.broadcast_range_m**2
    if neighbour_valid is not None:
        heard &= np.asarray(neighbour_valid, dtype=bool).reshape(heard.shape)
    m = nb_pos.shape[-2]
    if m < k:  # fewer neighbours than slots: pad with unheard ones
        pad = k - m
        rel = np.concatenate([rel, np.zeros((*lead, pad, 3))], axis=-2)
        nb_served = np.concatenate([nb_served, np.zeros((*lead, pad))], axis=-1)
        heard = np.concatenate([heard, np.zeros((*lead, pad), dtype=bool)], axis=-1)
        dist2 = np.concatenate([dist2, np.zeros((*lead, pad))], axis=-1)
    order = np.argsort(np.where(heard, dist2, np.inf), axis=-1, kind="stable")[..., :k]
    slots = np.empty((*lead, k, NEIGHBOUR_FEATURES), dtype=np.float32)
    slots[..., :3] = np.clip(np.take_along_axis(rel, order[..., None], -2) / spec.broadcast_range_m, -1.0, 1.0)
    slots[..., 3] = np.clip(np.take_along_axis(nb_served, order, -1) / max(1, spec.n_users), 0.0, 1.0)
    slots[..., 4] = np.take_along_axis(heard, order, -1)
    slots *= slots[..., 4:5]  # an empty slot is all zeros
    return np.concatenate([own, slots.reshape(*lead, k * NEIGHBOUR_FEATURES)], axis=-1)


def fleet_observation(spec: AgentSpec, pos_m: np.ndarray, served_count: np.ndarray, energy_j: np.ndarray,
                      active: np.ndarray | None = None) -> np.ndarray:
    """``[..., N, spec.obs_dim]`` for a whole fleet ``pos_m [..., N, 3]``: each UAV hears every other active one."""
    if spec.neighbour_slots == 0:
        return encode_observation(spec, pos_m, served_count, energy_j)
    n = pos_m.shape[-2]
    others = ~np.eye(n, dtype=bool)
    valid = others if active is None else others & np.asarray(active, dtype=bool)[..., None, :]
    nb_pos = np.broadcast_to(pos_m[..., None, :, :], (*pos_m.shape[:-1], n, 3))
    nb_served = np.broadcast_to(np.asarray(served_count)[..., None, :], (*pos_m.shape[:-1], n))
    return encode_neighbour_observation(spec, pos_m, served_count, energy_j, nb_pos, nb_served,
                                        np.broadcast_to(valid, nb_served.shape))


def action_targets(spec: AgentSpec, pos_m: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """Position targets ``[..., N, 3]``: current position plus the action's move, stopped at the bounds."""
    actions = np.asarray(actions)
    if actions.size and (actions.min() < 0 or actions.max() >= N_ACTIONS):
        raise ValueError(f"actions must lie in 0..{N_ACTIONS - 1} ({', '.join(ACTION_NAMES)}), got {actions}")
    target = pos_m + spec.action_moves_m[actions]
    return np.minimum(np.maximum(target, spec.bounds_lo_m), spec.bounds_hi_m)


def neighbourhood_connectivity(
    pos_m: np.ndarray, served_count: np.ndarray, broadcast_range_m: float, active: np.ndarray | None = None
) -> np.ndarray:
    """``C^o`` of eq. 11 for every UAV: users served by itself and every active UAV within broadcast range."""
    diff = pos_m[..., :, None, :] - pos_m[..., None, :, :]
    in_range = np.einsum("...ijk,...ijk->...ij", diff, diff) <= broadcast_range_m**2
    counts = served_count if active is None else served_count * active  # the inactive broadcast nothing
    return np.einsum("...ij,...j->...i", in_range.astype(float), counts)


def nearest_neighbours(pos_m: np.ndarray, k: int, active: np.ndarray | None = None) -> np.ndarray:
    """``[..., N, N]`` float mask: for each UAV its ``k`` nearest other active UAVs (3-D distance, any range;
    all of them when fewer are active). Ties go to the lower index, as numpy's stable sort orders them."""
    diff = pos_m[..., :, None, :] - pos_m[..., None, :, :]
    dist2 = np.einsum("...ijk,...ijk->...ij", diff, diff)
    n = dist2.shape[-1]
    dist2[..., np.arange(n), np.arange(n)] = np.inf  # never one's own neighbour
    if active is not None:
        dist2 = np.where(np.asarray(active, dtype=bool)[..., None, :], dist2, np.inf)
    order = np.argsort(dist2, axis=-1, kind="stable")[..., : min(k, n - 1)]
    mask = np.zeros(dist2.shape)
    np.put_along_axis(mask, order, 1.0, axis=-1)
    return mask * np.isfinite(dist2)


def neighbourhood_totals(
    spec: AgentSpec, pos_m: np.ndarray, served_now: np.ndarray, served_prev: np.ndarray,
    total_prev: np.ndarray, active: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The two totals eq. 11 compares, ``(now, before)`` per UAV, for the spec's neighbourhood (module docstring):
    j's range neighbourhood now and the total j computed a step earlier (``total_prev``), or the k nearest others'
    connectivity now and the same UAVs' a step earlier."""
    if spec.neighbourhood_nearest == 0:
        return neighbourhood_connectivity(pos_m, served_now, spec.broadcast_range_m, active), total_prev
    mask = nearest_neighbours(pos_m, spec.neighbourhood_nearest, active)
    return (np.einsum("...ij,...j->...i", mask, served_now), np.einsum("...ij,...j->...i", mask, served_prev))


def own_neighbourhood_totals(
    spec: AgentSpec, pos_m: np.ndarray, served: float, others_pos_m: np.ndarray, others_served_now: np.ndarray,
    others_served_prev: np.ndarray, total_prev: float,
) -> tuple[float, float]:
    """:func:`neighbourhood_totals` of one UAV from its own view (what an agent heard): its position and users
    served, the others' positions and served now and a step earlier, and its own total of a step earlier."""
    pos = np.vstack([np.reshape(pos_m, (1, 3)), np.reshape(others_pos_m, (-1, 3))]).astype(float)
    now = np.concatenate([[served], np.ravel(others_served_now)]).astype(float)
    prev = np.concatenate([[served], np.ravel(others_served_prev)]).astype(float)  # own: never its own neighbour
    total, before = neighbourhood_totals(spec, pos, now, prev, np.full(now.shape, total_prev))
    return float(total[0]), float(before[0])


def reward(
    served_now: np.ndarray,
    served_prev: np.ndarray,
    neighbourhood_now: np.ndarray,
    neighbourhood_prev: np.ndarray,
    energy_now_j: np.ndarray,
    energy_prev_j: np.ndarray,
    coop_tie: float = -1.0,
) -> np.ndarray:
    """Eq. 10-11: ``coop + omega + {+1 rose, 0 same, -1 fell}`` for each UAV; ``coop`` is +1 if the neighbourhood
    rose, -1 if it fell and ``coop_tie`` if it stayed (the letter's reading: -1; the authors' code: 0)."""
    coop = np.where(neighbourhood_now > neighbourhood_prev, 1.0,
                    np.where(neighbourhood_now < neighbourhood_prev, -1.0, coop_tie))
    total = energy_now_j + energy_prev_j
    omega = np.divide(energy_prev_j - energy_now_j, total, out=np.zeros(np.shape(total)), where=total > 0)
    return coop + omega + np.sign(served_now - served_prev)
