"""A batch of worlds split over threads: contiguous ranges of worlds stepped at once, each by the same code.

Every world's numbers depend on that world alone, and the batched world's compiled passes (numba, ``nogil``) and
numpy's ufuncs and matrix products release the GIL, so the ranges run in parallel and give the numbers one thread
gives, bit for bit (the tests step both). The first range runs in the calling thread, the others on a pool of
``threads - 1`` workers kept for the process. Draws from the world's generator stay in the calling thread, in the
order one thread takes them.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

__all__ = ["MIN_WORLDS_PER_THREAD", "one_range", "world_ranges", "over_worlds"]

# Fewer worlds than this per thread and handing the work over costs more than it saves.
MIN_WORLDS_PER_THREAD = 64

_POOLS: dict[int, ThreadPoolExecutor] = {}
_POOLS_LOCK = threading.Lock()


def _parts(n_worlds: int, threads: int) -> int:
    return max(1, min(threads, n_worlds // MIN_WORLDS_PER_THREAD))


def one_range(n_worlds: int, threads: int) -> bool:
    """Whether :func:`world_ranges` gives one range, all the worlds: then a caller passes its whole arrays, not
    views of them (on one world, the views cost more than the passes)."""
    return _parts(n_worlds, threads) == 1


def world_ranges(n_worlds: int, threads: int) -> list[slice]:
    """``n_worlds`` in at most ``threads`` contiguous ranges of at least :data:`MIN_WORLDS_PER_THREAD` (one range
    for a small batch)."""
    parts = _parts(n_worlds, threads)
    edges = [n_worlds * k // parts for k in range(parts + 1)]
    return [slice(lo, hi) for lo, hi in zip(edges, edges[1:], strict=False)]


def over_worlds(work: Callable[[slice], None], n_worlds: int, threads: int) -> None:
    """``work(rows)`` for every range of :func:`world_ranges`, at once; an exception in any is raised here."""
    ranges = world_ranges(n_worlds, threads)
    if len(ranges) == 1:
        work(ranges[0])
        return
    futures = [_pool(len(ranges) - 1).submit(work, rows) for rows in ranges[1:]]
    try:
        work(ranges[0])
    finally:
        for future in futures:
            future.result()


def _pool(workers: int) -> ThreadPoolExecutor:
    with _POOLS_LOCK:
        if workers not in _POOLS:
            _POOLS[workers] = ThreadPoolExecutor(workers, thread_name_prefix="worlds")
        return _POOLS[workers]
