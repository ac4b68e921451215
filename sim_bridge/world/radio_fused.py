"""The radio's reductions over the UAVs in one compiled pass (numba), when numba is installed.

:meth:`~sim_bridge.world.radio.RadioModel.link` turns squared distances ``d2 [c, N, U]`` into the serving UAV and
the SINR of every user. In numpy that is a dozen passes over ``[c, N, U]`` (gain, tags, on/off, max, sum) and,
for one world, a dozen calls of a few microseconds each; :func:`serve_and_sinr` does it in one pass per world,
with the same float32 operations in the same order (IEEE division, multiplication and addition are exact to
round, so the numbers are the same bit for bit: tests/unit/test_radio.py compares both paths), gathering the
connected users as it goes; :func:`finish` writes their rates and counts the users per UAV. The matrix product and
log2 stay numpy's, whose float32 results a compiled loop may not match.
Without numba, :data:`AVAILABLE` is False and the radio uses its numpy path.
"""

from __future__ import annotations

import numpy as np

from .compiled import AVAILABLE, jit

__all__ = ["AVAILABLE", "finish", "prepare", "scatter_rate", "serve_and_sinr", "trial_sinr"]


def _serve_and_sinr(d2, lobe_limit, side_gain, on_limit, rx, keep, tags, tag_mask, noise, served_by, sinr,
                    threshold, one_plus, where, base, count):
    """For each world b and user k of ``d2 [c, N, U]`` (float32): UAV j's power ``rx / d2``, times ``side_gain``
    beyond ``lobe_limit[b, j]``, its low bits replaced (``& keep | tags[j]``), zero beyond ``on_limit[b, j]``;
    then the strongest (its UAV from the tag, or the first largest when ``tag_mask`` is 0), the sum in UAV order
    and ``sinr = best / ((sum - best) + noise)``, written to ``served_by [c, U]`` and ``sinr [c, U]``. The users
    above ``threshold`` append their ``1 + sinr`` and flat index (``base`` + b U + k) to ``one_plus`` and ``where``
    from position ``count`` on (log2 is then taken of those alone: the others' rate is 0); returns the new count."""
    c, n, u = d2.shape
    best = np.empty(u, np.float32)
    total = np.empty(u, np.float32)
    index = np.zeros(u, np.int32)
    zero, one = np.float32(0.0), np.float32(1.0)
    for b in range(c):
        # One loop per UAV that folds its power straight into the strongest and the sum (1-D views: plain
        # unit-stride loops the compiler vectorises); the index of the strongest is kept only where no tag holds it.
        for j in range(n):
            dist2 = d2[b, j]
            lo, on, tag = lobe_limit[b, j], on_limit[b, j], tags[j]
            if j == 0:
                for k in range(u):
                    p = _power(dist2[k], rx, lo, side_gain, keep, tag, on, zero)
                    best[k], total[k] = p, p
                index[:] = 0
            elif tag_mask:
                for k in range(u):
                    p = _power(dist2[k], rx, lo, side_gain, keep, tag, on, zero)
                    best[k] = p if p > best[k] else best[k]
                    total[k] += p
            else:
                for k in range(u):
                    p = _power(dist2[k], rx, lo, side_gain, keep, tag, on, zero)
                    bigger = p > best[k]
                    best[k] = p if bigger else best[k]
                    index[k] = j if bigger else index[k]
                    total[k] += p
        out_served, out_sinr = served_by[b], sinr[b]
        for k in range(u):
            out_served[k] = tag_mask - (_to_bits(best[k]) & tag_mask) if tag_mask else index[k]
            interference = total[k] - best[k]
            interference += noise
            out_sinr[k] = best[k] / interference
        for k in range(u):  # branch-free compaction: always write, advance only past a connected user
            one_plus[count] = one + out_sinr[k]
            where[count] = base + b * u + k
            count += out_sinr[k] > threshold
    return count



def _prepare(uav_pos_m, ratio2, side_zero, active, uav_feat, lobe_limit, on_limit):
    """Per UAV: the features of the distance product (``-2x, -2y, 1, x^2 + y^2 + h^2``, float32 as numpy rounds
    them), and the two limits :func:`_serve_and_sinr` compares ``d2`` with (``ratio2 < 0``: no cone)."""
    inf, off = np.float32(np.inf), np.float32(-1.0)
    b, n, _ = uav_pos_m.shape
    for w in range(b):
        for j in range(n):
            x, y, h = uav_pos_m[w, j, 0], uav_pos_m[w, j, 1], uav_pos_m[w, j, 2]
            h2 = h * h
            uav_feat[w, j, 0] = -2.0 * x
            uav_feat[w, j, 1] = -2.0 * y
            uav_feat[w, j, 2] = 1.0
            uav_feat[w, j, 3] = x * x + y * y + h2
            cone = np.float32(ratio2 * h2) if ratio2 >= 0 else inf
            if ratio2 >= 0 and side_zero:  # the hard cone edge: nothing beyond it, nothing from an inactive UAV
                lobe_limit[w, j], on_limit[w, j] = inf, cone if active[w, j] else off
            else:
                lobe_limit[w, j], on_limit[w, j] = cone, inf if active[w, j] else off


def _finish(log2_one_plus, where, bandwidth, rate, served_by, counts):
    """``rate`` (zeros) gets ``log2(1 + sinr) * bandwidth`` at the connected users ``where``; the others'
    ``served_by`` becomes -1, and ``counts [B, N + 1]`` the users of each UAV (column 0: none)."""
    b, u = served_by.shape
    flat_rate, flat_served = rate.reshape(-1), served_by.reshape(-1)
    for c in range(where.size):
        k = where[c]
        flat_rate[k] = log2_one_plus[c] * bandwidth
        flat_served[k] = -2 - flat_served[k]  # marks a connected user (below -1) without an array of flags
    local = np.zeros(counts.shape[1], np.int64)
    for w in range(b):  # row by row, counting into a small local histogram: no division to find the world
        row, count = served_by[w], counts[w]
        local[:] = 0
        for k in range(u):
            v = row[k]
            s = -2 - v if v < -1 else -1
            row[k] = s
            local[s + 1] += 1
        for j in range(local.size):
            count[j] += local[j]


def _trial_sinr(power, before, strongest, rows, j, noise, threshold, one_plus, where):
    """A search over UAV j's places: with the fleet's tagged power ``power [B, N, U]``, the sum of its rows before
    j ``before [B, U]`` and the strongest of the others ``strongest [B, U]`` (zeros when there is none), the SINR
    of every user for each of UAV j's trial rows ``rows [B, H, U]``, with the sum in UAV order (before, the trial
    row, then rows j+1..) and the strongest as :meth:`RadioModel.link` takes them. Only the users above the
    threshold get a rate: their ``1 + sinr`` and flat index go to ``one_plus`` and ``where``; returns how many."""
    b, h, u = rows.shape
    n = power.shape[1]
    one = np.float32(1.0)
    total = np.empty(u, np.float32)
    count = 0
    for w in range(b):
        for t in range(h):
            trial = rows[w, t]
            for k in range(u):
                total[k] = before[w, k] + trial[k]
            for i in range(j + 1, n):
                later = power[w, i]
                for k in range(u):
                    total[k] += later[k]
            base = (w * h + t) * u
            for k in range(u):
                best = max(strongest[w, k], trial[k])
                interference = total[k] - best
                interference += noise
                s = best / interference
                if s > threshold:
                    one_plus[count] = one + s
                    where[count] = base + k
                    count += 1
    return count


def _scatter_rate(log2_one_plus, where, bandwidth, rate):
    """``rate`` (flat, zeros) gets ``log2(1 + sinr) * bandwidth`` at the connected users' indices."""
    for c in range(where.size):
        rate[where[c]] = log2_one_plus[c] * bandwidth



def _lobe_power(d, rx, lobe_limit, side_gain, keep, tag, on_limit, zero):
    """One UAV's power at one user (float32): ``rx / d`` (``d`` the squared distance), times ``side_gain`` beyond
    ``lobe_limit``, its low bits replaced by the tag (``& keep | tag``), zero beyond ``on_limit``."""
    p = rx / d
    p = p * side_gain if d > lobe_limit else p
    p = _from_bits((_to_bits(p) & keep) | tag)
    return p if d <= on_limit else zero


def _define_bit_casts() -> None:
    """The float32 <-> int32 bit casts the loops use, as numba intrinsics, and the power of one UAV at one user
    built on them (defined when numba is first needed)."""
    global _to_bits, _from_bits, _power
    if _to_bits is not None:
        return
    import numba
    from llvmlite import ir
    from numba import types
    from numba.extending import intrinsic

    @intrinsic
    def to_bits(typingctx, x):
        """float32 -> its int32 bit pattern (a bitcast, no conversion)."""
        return types.int32(types.float32), lambda ctx, builder, sig, args: builder.bitcast(args[0], ir.IntType(32))

    @intrinsic
    def from_bits(typingctx, x):
        """int32 bit pattern -> the float32 it encodes."""
        return types.float32(types.int32), lambda ctx, builder, sig, args: builder.bitcast(args[0], ir.FloatType())

    _to_bits, _from_bits = to_bits, from_bits
    _power = numba.njit(inline="always", cache=True, error_model="numpy")(_lobe_power)


_to_bits = _from_bits = _power = None  # set by _define_bit_casts
serve_and_sinr = jit(_serve_and_sinr, _define_bit_casts)
prepare, finish, scatter_rate = jit(_prepare), jit(_finish), jit(_scatter_rate)
trial_sinr = jit(_trial_sinr)
