"""The optional compiler of the world's fused loops: numba where installed (extra ``fast``), else nothing.

:func:`jit` compiles a loop written in plain Python and numpy scalars; without numba it returns None and the
caller keeps its numpy path, which gives the same numbers. numba's numpy error model is used: a division by zero
gives inf as in numpy, instead of a check per division that would stop the loop from being vectorised.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

try:
    import numba
except ImportError:  # optional: every caller has a numpy path
    numba = None

__all__ = ["AVAILABLE", "jit"]

AVAILABLE = numba is not None


def jit(function: Callable[..., Any]) -> Callable[..., Any] | None:
    """``function`` compiled (cached on disk, GIL released), or None without numba."""
    return numba.njit(cache=True, nogil=True, error_model="numpy")(function) if AVAILABLE else None
