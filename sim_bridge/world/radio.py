"""Downlink radio: path loss, antenna, SINR, association and rate (letter eq. 1-3, docs/model.md).

Received power at a user from UAV j is ``g * beta * P * d**-alpha`` with ``d`` the 3-D distance, ``beta`` the
free-space gain at 1 m and ``g`` the antenna gain: 1 inside the main-lobe cone and the side-lobe gain outside it
(``cone``), or 1 everywhere (``omni``). Every UAV shares the band, so all other UAVs interfere. A user associates
with the strongest SINR, which, with one shared band, is the strongest received power, and is connected only above
the threshold; its rate is ``B log2(1 + SINR)``.

Arrays are laid out ``[worlds, uavs, users]`` so that reductions over the (few) UAVs run as element-wise work along
the (many) users, and the batch is processed in chunks small enough for the temporaries to stay in cache.
"""

from __future__ import annotations

import functools
import math
import threading
from dataclasses import dataclass

import numpy as np

from . import radio_fused
from .parallel import one_range, over_worlds
from .scenario import Scenario

__all__ = [
    "SPEED_OF_LIGHT_MPS", "LinkState", "RadioModel", "db_to_linear", "dbm_to_w", "update_user_norms", "user_features",
]

SPEED_OF_LIGHT_MPS = 299_792_458.0
# Worlds per chunk: [chunk, N, U] float32 temporaries of 50 x 6 x 400 x 4 B = 0.5 MB stay in L2.
_CHUNK_ELEMENTS = 120_000
# Fleets up to this size find the serving UAV by tagging mantissa bits (see _power_chunk), larger ones by argmax.
_MAX_TAGGED_UAVS = 16


def db_to_linear(db: float) -> float:
    return 0.0 if db == -math.inf else 10.0 ** (db / 10.0)


def dbm_to_w(dbm: float) -> float:
    return db_to_linear(dbm) * 1e-3


@dataclass
class LinkState:
    """Who serves whom and how well, for every world: the radio's view of one instant."""

    served_by: np.ndarray  # [B, U] int, index of the serving UAV or -1
    sinr: np.ndarray  # [B, U] linear SINR towards the strongest UAV (0 when no UAV reaches the user)
    rate_bps: np.ndarray  # [B, U] 0 when not connected
    served_count: np.ndarray  # [B, N] int, users connected to each UAV (C_j of eq. 3)


@dataclass(frozen=True)
class RadioModel:
    rx_power_at_1m_w: float  # beta * P
    path_loss_exponent: float
    noise_w: float
    bandwidth_hz: float
    sinr_threshold: float  # linear
    cone_slant_ratio2: float | None  # (1 / cos(half-angle))^2: inside the cone iff d^2 <= ratio2 * h^2
    side_lobe_gain: float  # linear
    compiled: bool = True  # the link's reductions in one compiled pass where numba is installed (same numbers)

    @classmethod
    def from_scenario(cls, s: Scenario) -> RadioModel:
        r, a = s.radio, s.antenna
        beta = (SPEED_OF_LIGHT_MPS / (4.0 * math.pi * r.carrier_frequency_hz)) ** 2
        cone = None
        if a.pattern == "cone":
            cone = 1.0 / math.cos(math.radians(a.cone_half_angle_deg)) ** 2
        return cls(
            rx_power_at_1m_w=beta * dbm_to_w(r.tx_power_dbm),
            path_loss_exponent=r.path_loss_exponent,
            noise_w=dbm_to_w(r.noise_power_dbm),
            bandwidth_hz=r.bandwidth_hz,
            sinr_threshold=db_to_linear(r.sinr_threshold_db),
            cone_slant_ratio2=cone,
            side_lobe_gain=db_to_linear(a.side_lobe_gain_db),
        )

    @property
    def footprint_ratio(self) -> float | None:
        """Radius of the cone's footprint on the ground per metre of altitude (0.681 by default)."""
        return None if self.cone_slant_ratio2 is None else math.sqrt(self.cone_slant_ratio2 - 1.0)

    def received_power_w(
        self, uav_pos_m: np.ndarray, users: np.ndarray, active: np.ndarray | None = None
    ) -> np.ndarray:
        """Power ``[B, N, U]`` (W, float32) each user receives from each UAV; inactive UAVs transmit nothing.

        ``uav_pos_m [B, N, 3]`` (x, y, h); ``users`` is ``[B, 2, U]`` (rows x, y) or :func:`user_features`.
        """
        return self._power_chunk(uav_pos_m, user_features(users), active, out=None, tag_bits=0)

    def tagged_power_w(self, uav_pos_m: np.ndarray, users: np.ndarray, active: np.ndarray | None = None,
                       uav_index: int | None = None, n_uavs: int | None = None) -> np.ndarray:
        """The power ``[B, R, U]`` that :meth:`link` takes the maximum and sum of, with its association tags: row r
        is UAV r, or with ``uav_index`` j every row is UAV j of a fleet of ``n_uavs`` (a search over its places)."""
        n = uav_pos_m.shape[1] if uav_index is None else n_uavs
        return self._power_chunk(uav_pos_m, user_features(users), active, None, self.tag_bits(n), uav_index)

    @staticmethod
    def tag_bits(n_uavs: int) -> int:
        """Low mantissa bits naming the serving UAV in a fleet of ``n_uavs`` (0: too many, found by argmax)."""
        return max(1, (n_uavs - 1).bit_length()) if n_uavs <= _MAX_TAGGED_UAVS else 0

    @staticmethod
    def _distance2(uav_pos_m, user_feat, out):
        """``(d2 [B, N, U] float32, h2 [B, N])``: squared 3-D distances and squared altitudes."""
        b, n, _ = uav_pos_m.shape
        # Squared 3-D distance as one small matrix product per world:
        #   d^2 = (-2x, -2y, 1, x^2 + y^2 + h^2) . (ux, uy, ux^2 + uy^2, 1)
        # float32 keeps d^2 (>= h_min^2 = 44,100 m^2) to about 1e-5 relative, far inside the model's accuracy.
        uav_feat = np.empty((b, n, 4), dtype=np.float32)
        uav_feat[..., :2] = -2.0 * uav_pos_m[..., :2]
        uav_feat[..., 2] = 1.0
        h2 = np.square(uav_pos_m[..., 2])
        uav_feat[..., 3] = np.square(uav_pos_m[..., 0]) + np.square(uav_pos_m[..., 1]) + h2
        return np.matmul(uav_feat, user_feat, out=out), h2

    def _power_chunk(self, uav_pos_m, user_feat, active, out, tag_bits, uav_index=None):
        n = uav_pos_m.shape[1]
        f32 = np.float32
        d2, h2 = self._distance2(uav_pos_m, user_feat, out)
        # The gain comes in two parts: the side lobe's (1 or g inside/outside the cone) scales the power before the
        # association tags are written into its low bits (a later multiply would scramble them); the on/off part
        # (hard cone edge, inactive UAVs) multiplies after, by 0 or 1, which keeps tags exact and zeros exact zeros
        # rather than slow denormals carrying a tag.
        lobe = on = None
        if self.cone_slant_ratio2 is not None and self.side_lobe_gain == 0.0:
            # Inside the main lobe iff d^2 <= (slant ratio)^2 h^2; an inactive UAV gets a limit nothing meets.
            limit = (self.cone_slant_ratio2 * h2).astype(f32)
            if active is not None:
                limit[~active] = -1.0
            on = d2 <= limit[..., None]
        else:
            if self.cone_slant_ratio2 is not None:
                inside = d2 <= (self.cone_slant_ratio2 * h2).astype(f32)[..., None]
                lobe = np.where(inside, f32(1.0), f32(self.side_lobe_gain))
            if active is not None:
                on = active[..., None]
        if self.path_loss_exponent == 2.0:
            power = np.divide(f32(self.rx_power_at_1m_w), d2, out=d2)
        else:
            power = np.power(d2, f32(-0.5 * self.path_loss_exponent), out=d2)
            power *= f32(self.rx_power_at_1m_w)
        if lobe is not None:
            power *= lobe
        if tag_bits:
            # Write (mask - j) into the lowest mantissa bits of UAV j's power (a change below 2^-19 relative for
            # N <= 16): positive floats order like their bit patterns, so one max over the UAVs then gives the
            # strongest power and, in its low bits, which UAV it came from (ties to the lowest index).
            mask = np.int32((1 << tag_bits) - 1)
            bits = power.view(np.int32)
            np.bitwise_and(bits, ~mask, out=bits)
            tags = _uav_tags(mask, n, bits.shape[-1]) if uav_index is None else np.int32(mask - uav_index)
            np.bitwise_or(bits, tags, out=bits)
        if on is not None:
            power *= on
        return power

    def link(self, uav_pos_m: np.ndarray, users: np.ndarray, active: np.ndarray | None = None,
             threads: int = 1) -> LinkState:
        """Association, SINR and rate for ``uav_pos_m [B, N, 3]`` and ``users`` (see :meth:`received_power_w`);
        the compiled link splits the worlds over ``threads`` (:mod:`.parallel`, the same numbers)."""
        user_feat = user_features(users)
        if self.compiled and radio_fused.AVAILABLE and self.path_loss_exponent == 2.0:
            return self._link_compiled(uav_pos_m, user_feat, active, threads)
        n_worlds, n_uavs, _ = uav_pos_m.shape
        n_users = user_feat.shape[-1]
        tag_bits = self.tag_bits(n_uavs)
        served_by = np.empty((n_worlds, n_users), dtype=np.int32)
        sinr = np.empty((n_worlds, n_users), dtype=np.float32)
        chunk = _chunk_worlds(n_uavs, n_users)
        buffer = np.empty((min(chunk, n_worlds), n_uavs, n_users), dtype=np.float32)
        for lo in range(0, n_worlds, chunk):
            hi = min(n_worlds, lo + chunk)
            rows = slice(lo, hi)
            act = None if active is None else active[rows]
            power = self._power_chunk(uav_pos_m[rows], user_feat[rows], act, buffer[: hi - lo], tag_bits)
            best = power.max(axis=1)
            if tag_bits:
                mask = np.int32((1 << tag_bits) - 1)
                np.subtract(mask, np.bitwise_and(best.view(np.int32), mask), out=served_by[rows])
            else:  # argmax over a short middle axis is slow, but exact for any fleet size
                served_by[rows] = power.argmax(axis=1)
            self.sinr(best, power.sum(axis=1), out=sinr[rows])
        rate, connected = self.rate_bps(sinr)
        served_by += 1
        served_by *= connected
        served_by -= 1  # -1 where not connected, in three SIMD passes instead of a masked store
        # Users per UAV: one bincount over (world, serving UAV + 1), column 0 collecting the unconnected.
        keys = np.add(served_by, _count_offsets(n_worlds, n_uavs))
        counts = np.bincount(keys.ravel(), minlength=n_worlds * (n_uavs + 1)).reshape(n_worlds, n_uavs + 1)
        return LinkState(served_by=served_by, sinr=sinr, rate_bps=rate, served_count=counts[:, 1:])

    def _link_compiled(self, uav_pos_m, user_feat, active, threads: int = 1) -> LinkState:
        """:meth:`link` in three compiled passes (radio_fused) around numpy's matrix product and log2: the same
        float32 and float64 operations in the same order, so the same numbers bit for bit; ranges of worlds on
        ``threads`` threads at once (:meth:`_link_rows` each)."""
        b, n, _ = uav_pos_m.shape
        u = user_feat.shape[-1]
        if uav_pos_m.dtype != np.float64 or not uav_pos_m.flags.c_contiguous:
            uav_pos_m = np.ascontiguousarray(uav_pos_m, dtype=float)
        served_by, sinr = np.empty((b, u), dtype=np.int32), np.empty((b, u), dtype=np.float32)
        rate, counts = np.zeros((b, u), dtype=np.float32), np.zeros((b, n + 1), dtype=np.intp)

        if one_range(b, threads):
            self._link_rows(uav_pos_m, user_feat, active, served_by, sinr, rate, counts)
        else:
            def rows_link(rows: slice) -> None:
                self._link_rows(uav_pos_m[rows], user_feat[rows], None if active is None else active[rows],
                                served_by[rows], sinr[rows], rate[rows], counts[rows])

            over_worlds(rows_link, b, threads)
        return LinkState(served_by=served_by, sinr=sinr, rate_bps=rate, served_count=counts[:, 1:])

    def _link_rows(self, uav_pos_m, user_feat, active, served_by, sinr, rate, counts) -> None:
        """The compiled link of a range of worlds into its rows of the outputs. Its temporaries are kept between
        calls, per thread (:func:`_scratch`): for one world, making them cost as much as the passes."""
        b, n, _ = uav_pos_m.shape
        u = user_feat.shape[-1]
        chunk = _chunk_worlds(n, u)
        uav_feat, lobe_limit, on_limit, buffer, one_plus, where, all_on = _scratch(b, n, u, min(chunk, b))
        ratio2, side_zero, side_gain, rx, noise, threshold, bandwidth = self._compiled_scalars
        keep, mask, tags = _compiled_tags(n)
        radio_fused.prepare(uav_pos_m, ratio2, side_zero, all_on if active is None else active, uav_feat,
                            lobe_limit, on_limit)
        count = 0
        for lo in range(0, b, chunk):
            rows = slice(lo, min(b, lo + chunk))
            d2 = np.matmul(uav_feat[rows], user_feat[rows], out=buffer[: rows.stop - lo])
            count = radio_fused.serve_and_sinr(d2, lobe_limit[rows], side_gain, on_limit[rows], rx, keep, tags, mask,
                                               noise, served_by[rows], sinr[rows], threshold, one_plus, where,
                                               lo * u, count)
        # log2 of the connected users alone (numpy's, element by element the same as over every user).
        log2 = np.log2(one_plus[:count], out=one_plus[:count])
        radio_fused.finish(log2, where[:count], bandwidth, rate, served_by, counts)

    @functools.cached_property
    def _compiled_scalars(self) -> tuple:
        """The numbers the compiled link passes take, typed once (a frozen dataclass caches into its __dict__)."""
        f32 = np.float32
        return (-1.0 if self.cone_slant_ratio2 is None else self.cone_slant_ratio2, self.side_lobe_gain == 0.0,
                f32(self.side_lobe_gain), f32(self.rx_power_at_1m_w), f32(self.noise_w), f32(self.sinr_threshold),
                f32(self.bandwidth_hz))

    def sinr(self, best_w: np.ndarray, total_w: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Linear SINR from the strongest and the total received power (float32; ``total_w`` is overwritten).

        Interference = total - best. In float32 this rounds by ~1e-7 of the total, which matters only when the
        interference is below ~1e-6 of the signal, where the noise floor dominates it anyway; with no interferer
        the sum adds exact zeros and the difference is exactly 0.
        """
        total_w -= best_w
        total_w += np.float32(self.noise_w)
        return np.divide(best_w, total_w, out=out)

    def rate_bps(self, sinr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(rate, connected)``: Shannon rate (float32, 0 below the threshold) and who is above it."""
        connected = sinr > np.float32(self.sinr_threshold)
        # log2 under where= runs without SIMD; computing every entry and zeroing the unconnected is faster.
        rate = np.log2(np.float32(1.0) + sinr)
        rate *= connected
        rate *= np.float32(self.bandwidth_hz)
        return rate, connected


@functools.lru_cache(maxsize=64)
def _uav_tags(mask: int, n_uavs: int, n_users: int) -> np.ndarray:
    """``[N, U]`` int32 of ``mask - j`` per row: broadcasting a contiguous block beats a stride-0 column."""
    tags = np.repeat((mask - np.arange(n_uavs, dtype=np.int32))[:, None], n_users, axis=1)
    tags.flags.writeable = False
    return tags


@functools.lru_cache(maxsize=64)
def _compiled_tags(n_uavs: int) -> tuple[np.int32, np.int32, np.ndarray]:
    """``(keep, mask, tags)`` of the compiled link for a fleet of ``n_uavs``: the power's bits to keep, the tag
    bits, and UAV j's tag ``mask - j`` (all 0 for a fleet too large to tag)."""
    tag_bits = RadioModel.tag_bits(n_uavs)
    mask = np.int32((1 << tag_bits) - 1)
    tags = mask - np.arange(n_uavs, dtype=np.int32) if tag_bits else np.zeros(n_uavs, np.int32)
    tags.flags.writeable = False
    return np.int32(~mask), mask, tags


_SCRATCH = threading.local()


def _scratch(n_worlds: int, n_uavs: int, n_users: int, chunk: int) -> tuple[np.ndarray, ...]:
    """The compiled link's temporaries for this shape, made once per thread and reused: UAV features, the two
    limits, the distance buffer of one chunk, the connected users' ``1 + sinr`` and indices, and all-active."""
    cache = _SCRATCH.__dict__.setdefault("buffers", {})
    key = (n_worlds, n_uavs, n_users, chunk)
    if key not in cache:
        if len(cache) > 8:  # a handful of shapes in one process; drop the oldest rather than grow
            cache.pop(next(iter(cache)))
        f32, b, n = np.float32, n_worlds, n_uavs
        all_on = np.ones((b, n), dtype=bool)
        all_on.flags.writeable = False
        cache[key] = (np.empty((b, n, 4), f32), np.empty((b, n), f32), np.empty((b, n), f32),
                      np.empty((chunk, n, n_users), f32), np.empty(b * n_users, f32),
                      np.empty(b * n_users, np.intp), all_on)
    return cache[key]


def _chunk_worlds(n_uavs: int, n_users: int) -> int:
    """Worlds per chunk: small enough to keep the [chunk, N, U] temporaries in cache."""
    return max(1, _CHUNK_ELEMENTS // max(1, n_uavs * n_users))


@functools.lru_cache(maxsize=64)
def _count_offsets(n_worlds: int, n_uavs: int) -> np.ndarray:
    """``[B, 1]`` intp ``world * (N + 1) + 1``: the bincount key of world ``b``'s UAV 0 (a third of a one-world
    step's count when made anew each time)."""
    offsets = np.arange(n_worlds, dtype=np.intp)[:, None] * (n_uavs + 1) + 1
    offsets.flags.writeable = False
    return offsets


def user_features(users: np.ndarray) -> np.ndarray:
    """``[B, 4, U]`` float32 rows (x, y, x^2 + y^2, 1) from user positions ``[B, 2, U]`` (passed through if built)."""
    if users.shape[-2] == 4:
        return users
    feat = np.empty(users.shape[:-2] + (4, users.shape[-1]), dtype=np.float32)
    feat[..., :2, :] = users
    update_user_norms(feat)
    feat[..., 3, :] = 1.0
    return feat


def update_user_norms(feat: np.ndarray) -> None:
    """Refresh row 2 (x^2 + y^2) of user features after the positions in rows 0-1 moved."""
    np.square(feat[..., 0, :], out=feat[..., 2, :])
    feat[..., 2, :] += np.square(feat[..., 1, :])
