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

try:
    import numba
except ImportError:  # optional: the numpy path gives the same numbers
    numba = None

__all__ = ["AVAILABLE", "serve_and_sinr"]

AVAILABLE = numba is not None


def _serve_and_sinr(d2, lobe_limit, side_gain, on_limit, rx, keep, tags, tag_mask, noise, served_by, sinr):
    """For each world b and user k of ``d2 [c, N, U]`` (float32): UAV j's power ``rx / d2``, times ``side_gain``
    beyond ``lobe_limit[b, j]``, its low bits replaced (``& keep | tags[j]``), zero beyond ``on_limit[b, j]``;
    then the strongest (its UAV from the tag, or the first largest when ``tag_mask`` is 0), the sum in UAV order
    and ``sinr = best / ((sum - best) + noise)``, written to ``served_by [c, U]`` and ``sinr [c, U]``."""
    c, n, u = d2.shape
    row = np.empty(u, np.float32)
    best = np.empty(u, np.float32)
    total = np.empty(u, np.float32)
    index = np.zeros(u, np.int32)
    zero = np.float32(0.0)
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


if AVAILABLE:
    from llvmlite import ir
    from numba import types
    from numba.extending import intrinsic

    @intrinsic
    def _to_bits_intrinsic(typingctx, x):
        """float32 -> its int32 bit pattern (a bitcast, no conversion)."""
        return types.int32(types.float32), lambda ctx, builder, sig, args: builder.bitcast(args[0], ir.IntType(32))

    @intrinsic
    def _from_bits_intrinsic(typingctx, x):
        """int32 bit pattern -> the float32 it encodes."""
        return types.float32(types.int32), lambda ctx, builder, sig, args: builder.bitcast(args[0], ir.FloatType())

    _to_bits, _from_bits = _to_bits_intrinsic, _from_bits_intrinsic
    serve_and_sinr = numba.njit(cache=True, nogil=True, error_model="numpy")(_serve_and_sinr)  # no divide checks
else:
    serve_and_sinr = None
