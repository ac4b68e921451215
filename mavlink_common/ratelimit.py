"""Log lines about input a daemon may see thousands of times a second: rate-limited, never lost count.

One limiter for every tool (the simulated vehicles' links, the agents' bus, the MAVLink client): the first line
of each kind goes out at once, then at most one per ``interval_s``, which says how many more came since the last
such line. A flood of forged packets thus costs a few lines, and a rare error is still seen when it happens; the
counts themselves live in the callers' counters.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

__all__ = ["LogLimiter"]


class LogLimiter:
    """``log(level, kind, fmt, *args)`` (and ``warning(kind, fmt, *args)``) logs the first line of each kind, then
    at most one per ``interval_s``; each returns whether the line went out."""

    def __init__(self, logger: logging.Logger, interval_s: float = 10.0, clock: Callable[[], float] = time.monotonic):
        self._logger = logger
        self._interval_s = interval_s
        self._clock = clock
        self._last_s: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    def log(self, level: int, kind: str, fmt: str, *args: object, exc_info: bool = False) -> bool:
        now_s = self._clock()
        last_s = self._last_s.get(kind)
        if last_s is not None and now_s - last_s < self._interval_s:
            self._suppressed[kind] = self._suppressed.get(kind, 0) + 1
            return False
        self._last_s[kind] = now_s
        suppressed = self._suppressed.pop(kind, 0)
        if suppressed:
            fmt += " (%d more since the last such line)"
            args = (*args, suppressed)
        self._logger.log(level, fmt, *args, exc_info=exc_info)
        return True

    def warning(self, kind: str, fmt: str, *args: object) -> bool:
        return self.log(logging.WARNING, kind, fmt, *args)
