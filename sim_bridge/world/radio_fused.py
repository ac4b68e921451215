"""The radio's reductions over the UAVs in one compiled pass (numba), when numba is installed.

:meth:`~sim_bridge.world.radio.RadioModel.link` turns squared distances ``d2 [c, N, U]`` into the serving UAV and
the SINR of every user. In numpy that is a dozen passes over ``[c, N, U]`` (gain, tags, on/off, max, sum) and,
for one world, a dozen calls of a few microseconds each; :func:`serve_and_sinr` does it in one pass per world,
with the same float32 operations in the same order (IEEE division, multiplication and addition are exact to
round, so the numbers are the same bit for bit: tests/test_radio.py compares both paths). The rest of the link
(matrix product, log2, counts) stays in numpy, whose float32 log2 and product may differ from a compiled one.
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
    row = np.empty(u, np.float32)
    best = np.empty(u, np.float32)
    total = np.empty(u, np.float32)
    index = np.zeros(u, np.int32)
    zero, one = np.float32(0.0), np.float32(1.0)
    for b in range(c):
        for j in range(n):
            dist2 = d2[b, j]  # a 1-D view: plain unit-stride loops the compiler vectorises
            lo, on, tag = lobe_limit[b, j], on_limit[b, j], tags[j]
            for k in range(u):
                d = dist2[k]
                p = rx / d
                p = p * side_gain if d > lo else p
                p = _from_bits((_to_bits(p) & keep) | tag)
                row[k] = p if d <= on else zero
            if j == 0:
                best[:] = row
                total[:] = row
                index[:] = 0
            else:
                for k in range(u):
                    p = row[k]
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
    flat_rate = rate.reshape(-1)
    connected = np.zeros(b * u, np.bool_)
    for c in range(where.size):
        k = where[c]
        flat_rate[k] = log2_one_plus[c] * bandwidth
        connected[k] = True
    for w in range(b):  # row by row: no division per user to find its world
        row, count, base = served_by[w], counts[w], w * u
        for k in range(u):
            s = row[k] if connected[base + k] else -1
            row[k] = s
            count[s + 1] += 1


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



def _define_bit_casts() -> None:
    """The float32 <-> int32 bit casts the loops use, as numba intrinsics (defined when numba is first needed)."""
    global _to_bits, _from_bits
    if _to_bits is not None:
        return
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


_to_bits = _from_bits = None  # set by _define_bit_casts
serve_and_sinr = jit(_serve_and_sinr, _define_bit_casts)
prepare, finish, scatter_rate = jit(_prepare), jit(_finish), jit(_scatter_rate)
trial_sinr = jit(_trial_sinr)
