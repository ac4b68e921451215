"""The optional compiler of the world's fused loops: numba where installed (extra ``fast``), else nothing.

:func:`jit` turns a loop written in plain Python and numpy scalars into a function that compiles it on its first
call (importing numba then, not when the world is imported: a process that never takes a compiled path, such as
``uav-sim``, does not pay numba's start-up); without numba :data:`AVAILABLE` is False and every caller keeps its
numpy path, which gives the same numbers. numba's numpy error model is used: a division by zero gives inf as in
numpy, instead of a check per division that would stop the loop from being vectorised.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Callable
from typing import Any

__all__ = ["AVAILABLE", "jit"]

AVAILABLE = importlib.util.find_spec("numba") is not None


def jit(function: Callable[..., Any], before: Callable[[], None] | None = None) -> Callable[..., Any]:
    """``function``, compiled on its first call (cached on disk, GIL released); ``before`` runs first, once (to
    define the compiled helpers ``function`` calls)."""
    compiled: list[Callable[..., Any]] = []

    def call(*args: Any) -> Any:
        if not compiled:
            import numba

            if before is not None:
                before()
            compiled.append(numba.njit(cache=True, nogil=True, error_model="numpy")(function))
        return compiled[0](*args)

    call.__doc__, call.__name__ = function.__doc__, function.__name__.lstrip("_")
    return call
