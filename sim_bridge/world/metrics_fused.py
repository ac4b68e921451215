"""A step's fleet metrics and the episode's running totals in one compiled pass each (numba), when installed.

:meth:`~sim_bridge.world.metrics.StepMetrics.compute` and :meth:`~sim_bridge.world.metrics.EpisodeMetrics.add`
are a dozen small numpy calls; for one world they cost more than the sums. Here the sums run as numpy's own
(its pairwise summation, the same additions in the same order, so the same float64 bits), and
the sum of squares behind Jain's index stays numpy's ``einsum`` (whose SIMD order depends on the CPU), so the
metrics are the same bit for bit (tests/unit/test_env.py compares whole episodes of both paths).
"""

from __future__ import annotations

import numpy as np

from .compiled import AVAILABLE, jit

__all__ = ["AVAILABLE", "episode_add", "step_metrics"]

_PAIRWISE_BLOCK = 128  # numpy's PW_BLOCKSIZE


def _block(a, lo, n):
    """numpy's pairwise sum of ``a[lo:lo + n]``, ``n <= 128``, as float64: sequential below 8 terms, else eight
    running sums, combined pairwise, then the rest (numpy/_core/src/umath/loops_utils.h.src)."""
    if n < 8:
        res = 0.0
        for i in range(n):
            res += np.float64(a[lo + i])
        return res
    r = np.empty(8)
    for j in range(8):
        r[j] = np.float64(a[lo + j])
    i = 8
    while i < n - n % 8:
        for j in range(8):
            r[j] += np.float64(a[lo + i + j])
        i += 8
    res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]))
    while i < n:
        res += np.float64(a[lo + i])
        i += 1
    return res


def _pairwise(a, lo, n):
    """numpy's pairwise sum of ``a[lo:lo + n]``: blocks of at most 128, above that the halves (cut at a multiple
    of 8) summed on their own and added. numpy recurses; this walks the same tree with a stack of its own (a
    recursive function does not survive numba's cache)."""
    if n <= _PAIRWISE_BLOCK:
        return _block_jit(a, lo, n)
    depth = 64
    los, ns = np.empty(depth, np.int64), np.empty(depth, np.int64)
    right_pending, left = np.zeros(depth, np.bool_), np.empty(depth)
    top, value, done = 0, 0.0, False
    los[0], ns[0] = lo, n
    while True:
        if done:  # ``value`` is the sum of the frame just popped: its parent is ``top``
            if top < 0:
                return value
            if right_pending[top]:
                half = ns[top] // 2 - (ns[top] // 2) % 8
                left[top], right_pending[top], done = value, False, False
                top += 1
                los[top], ns[top] = los[top - 1] + half, ns[top - 1] - half
            else:
                value = left[top] + value
                top -= 1
            continue
        m = ns[top]
        if m <= _PAIRWISE_BLOCK:
            value, done = _block_jit(a, los[top], m), True
            top -= 1
            continue
        right_pending[top] = True
        top += 1
        los[top], ns[top] = los[top - 1], m // 2 - (m // 2) % 8


def _step_metrics(rate, energy, served, square, dt, bits, energy_sum, ee, outage, jain):
    """StepMetrics.compute of ``rate [B, U]`` float32, ``energy [B, N]``, ``served [B, N]`` and the rates' sum
    of squares ``square [B]`` (numpy's einsum), into the five ``[B]`` outputs."""
    b, u = rate.shape
    n = energy.shape[1]
    for w in range(b):
        total = 0.0 + _pairwise_jit(rate[w], 0, u)  # a reduction starts from its identity, 0
        bits[w] = total * dt
        e = 0.0 + _pairwise_jit(energy[w], 0, n)
        energy_sum[w] = e
        ee[w] = bits[w] / e if e > 0 else 0.0
        count = 0
        for j in range(n):
            count += served[w, j]
        outage[w] = 1.0 - count / u
        jain[w] = total * total / (u * square[w]) if square[w] > 0 else 0.0


def _episode_add(bits, energy, outage, ee, rate, dt32, sum_bits, sum_energy, sum_outage, sum_ee, user_bits):
    """EpisodeMetrics.add: the step's ``[B]`` metrics onto the running sums, ``rate * dt`` (float32, as numpy
    multiplies a float32 array by a Python float) onto each user's bits ``[B, U]``."""
    b, u = rate.shape
    for w in range(b):
        sum_bits[w] += bits[w]
        sum_energy[w] += energy[w]
        sum_outage[w] += outage[w]
        sum_ee[w] += ee[w]
        for k in range(u):
            user_bits[w, k] += rate[w, k] * dt32


def _define_pairwise() -> None:
    global _block_jit, _pairwise_jit
    if _pairwise_jit is None:
        import numba

        compile_ = numba.njit(cache=True, nogil=True, error_model="numpy")
        _block_jit = compile_(_block)
        _pairwise_jit = compile_(_pairwise)


_block_jit = _pairwise_jit = None  # set by _define_pairwise
step_metrics, episode_add = jit(_step_metrics, _define_pairwise), jit(_episode_add)
