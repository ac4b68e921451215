"""One run seed, independent random streams: the worlds', exploration's, replay sampling's and a baseline's.

Seeding two consumers with the same integer gives them the same stream: a random baseline seeded like the world
would replay the world's own draws. numpy's ``SeedSequence`` spawns children whose streams are independent of each
other and of the parent; child ``k`` of ``SeedSequence(seed)`` is ``SeedSequence(seed, spawn_key=(k,))`` and its
child ``e`` has ``spawn_key (k, e)``. They are built here from those keys directly, so that a resumed run finds
episode ``e``'s world without replaying the spawns before it. A stream's key is its position in :data:`STREAMS`:
append new streams, never reorder (that would change every run's history).
"""

from __future__ import annotations

import numpy as np

__all__ = ["STREAMS", "derive_seed"]

STREAMS = ("world", "exploration", "replay", "baseline")


def derive_seed(seed: int, stream: str, *index: int) -> int:
    """The 64-bit integer seed of ``stream`` (and sub-stream ``index``, e.g. an episode) of run ``seed``."""
    if stream not in STREAMS:
        raise ValueError(f"unknown random stream {stream!r}; streams: {', '.join(STREAMS)}")
    if seed < 0 or any(i < 0 for i in index):
        raise ValueError(f"seeds and stream indices must be non-negative integers, got {seed} and {index}")
    sequence = np.random.SeedSequence(seed, spawn_key=(STREAMS.index(stream), *index))
    return int(sequence.generate_state(1, np.uint64)[0])
