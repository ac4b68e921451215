"""Log lines about bad input that a daemon may see thousands of times a second: rate-limited, never lost count.

A vehicle counts every refused, malformed or failed datagram (:attr:`VehicleLink.counters`, printed at exit);
the log gets the first of each kind at once, then at most one line per kind every ``interval_s``, which says how
many more came since the last line. A flood of forged packets thus costs a few lines, and a rare error is still
seen when it happens.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass

__all__ = ["RateLimitedLog"]


@dataclass
class _Kind:
    last_line_s: float
    unlogged: int = 0


class RateLimitedLog:
    def __init__(self, logger: logging.Logger, interval_s: float, clock: Callable[[], float] = time.monotonic):
        self.logger = logger
        self.interval_s = interval_s
        self.clock = clock
        self._kinds: dict[str, _Kind] = {}

    def __call__(self, kind: str, level: int, msg: str, *args: object, exc_info: bool = False) -> bool:
        """Log ``msg % args`` unless a line of ``kind`` went out less than ``interval_s`` ago; whether it did."""
        now = self.clock()
        state = self._kinds.get(kind)
        if state is not None and now - state.last_line_s < self.interval_s:
            state.unlogged += 1
            return False
        if state is not None and state.unlogged:
            msg += f" ({state.unlogged} more since the last such line)"
        self._kinds[kind] = _Kind(now)
        self.logger.log(level, msg, *args, exc_info=exc_info)
        return True
