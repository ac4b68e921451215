"""Log lines about network input, at most one per kind per interval, so a flood cannot flood the log too."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable


class LogLimiter:
    """``warning(kind, fmt, *args)`` logs the first line of each kind, then at most one per ``interval_s``, and says
    how many were suppressed in between."""

    def __init__(self, logger: logging.Logger, interval_s: float = 10.0, clock: Callable[[], float] = time.monotonic):
        self._logger = logger
        self._interval_s = interval_s
        self._clock = clock
        self._last_s: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    def log(self, level: int, kind: str, fmt: str, *args) -> None:
        now_s = self._clock()
        last_s = self._last_s.get(kind)
        if last_s is not None and now_s - last_s < self._interval_s:
            self._suppressed[kind] = self._suppressed.get(kind, 0) + 1
            return
        self._last_s[kind] = now_s
        suppressed = self._suppressed.pop(kind, 0)
        if suppressed:
            fmt += " (%d more like it since the last such line)"
            args = (*args, suppressed)
        self._logger.log(level, fmt, *args)

    def warning(self, kind: str, fmt: str, *args) -> None:
        self.log(logging.WARNING, kind, fmt, *args)
