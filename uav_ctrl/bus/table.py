"""The table of neighbours an agent hears: every received datagram goes through ``offer``, which never raises."""

from __future__ import annotations

import collections
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from .message import BusMessageError, NeighbourMessage, check_key, decode
from .ratelimit import LogLimiter

logger = logging.getLogger(__name__)

COUNTERS = ("accepted", "own", "oversized", "malformed", "version", "unsigned", "forged", "replayed",
            "out_of_order", "stale_dropped", "table_full", "internal_errors")
# Boots of one sysid remembered after a newer boot replaced them (a replay of an older one would pass as new).
MAX_SUPERSEDED_BOOTS = 64


@dataclass
class Neighbour:
    sysid: int
    boot: str
    seq: int
    t_s: float  # vehicle time of the step the message describes
    pos_m: tuple[float, float, float]  # x north, y east, h up, area frame
    served: int
    received_s: float  # table clock (monotonic wall time) at receipt

    def distance_m(self, pos_m: Sequence[float]) -> float:
        return math.dist(self.pos_m, pos_m)


def _check_pos(pos_m) -> tuple[float, float, float]:
    try:
        coords = tuple(float(c) for c in pos_m)
    except (TypeError, ValueError):
        raise ValueError(f"own_pos_m must be 3 finite numbers (x, y, h), got {pos_m!r}") from None
    if len(coords) != 3 or not all(math.isfinite(c) for c in coords):
        raise ValueError(f"own_pos_m must be 3 finite numbers (x, y, h), got {pos_m!r}")
    return coords


class NeighbourTable:
    """Neighbours heard recently, at most one entry per sysid (its latest message).

    Per sysid, messages of one boot must have growing ``seq`` (a repeated seq is ``replayed``, an older one
    ``out_of_order``); a message of a new boot is accepted and supersedes the old boot, whose later messages are
    ``replayed``. That history outlives the entries, which are dropped once older than ``stale_s``.
    ``own_boot`` (set by the bus when it publishes) lets the table warn when another agent uses our sysid.
    """

    def __init__(self, own_sysid: int, key: bytes | None = None, stale_s: float = 2.0,
                 clock: Callable[[], float] = time.monotonic, max_neighbours: int = 256):
        if isinstance(own_sysid, bool) or not isinstance(own_sysid, int) or not 1 <= own_sysid <= 255:
            raise ValueError(f"own_sysid must be an integer in 1..255, got {own_sysid!r}")
        if not isinstance(stale_s, int | float) or not math.isfinite(stale_s) or stale_s <= 0:
            raise ValueError(f"stale_s must be a positive number of seconds, got {stale_s!r}")
        if isinstance(max_neighbours, bool) or not isinstance(max_neighbours, int) or max_neighbours < 1:
            raise ValueError(f"max_neighbours must be a positive integer, got {max_neighbours!r}")
        self.own_sysid = own_sysid
        self.stale_s = float(stale_s)
        self.max_neighbours = max_neighbours
        self.own_boot: str | None = None
        self.counters: collections.Counter = collections.Counter(dict.fromkeys(COUNTERS, 0))
        self._key = check_key(key)
        self._clock = clock
        self._entries: dict[int, Neighbour] = {}
        self._latest: dict[int, tuple[str, int]] = {}  # sysid -> (boot, seq) last accepted
        self._superseded: dict[int, dict[str, None]] = {}  # sysid -> boots replaced by a newer one, oldest first
        self._log = LogLimiter(logger, clock=clock)
        # Called with every neighbour entry accepted (the agent waits on it for its neighbours' step messages).
        self.on_accept: Callable[[Neighbour], None] | None = None

    def offer(self, data: bytes, source: str | None = None) -> Neighbour | None:
        """Decode and check one datagram/payload; the neighbour entry it updated, or None if it was dropped."""
        try:
            return self._offer(data, source or "?")
        except Exception as exc:  # a bug here must not take the receive path down
            self.counters["internal_errors"] += 1
            self._log.log(logging.ERROR, "internal", "neighbour table failed on a message from %s: %r", source, exc)
            return None

    def _offer(self, data: bytes, source: str) -> Neighbour | None:
        try:
            msg = decode(data, self._key)
        except BusMessageError as exc:
            self._drop(exc.reason, "dropped neighbour message from %s: %s", source, exc)
            return None
        if msg.sysid == self.own_sysid:
            self.counters["own"] += 1  # multicast loops back and MQTT echoes: expected
            if self.own_boot is not None and msg.boot != self.own_boot:
                self._log.warning("sysid_clash", "another agent (boot %s, from %s) sends as our sysid %d: "
                                  "system ids must be unique in the fleet", msg.boot, source, msg.sysid)
            return None
        verdict = self._order(msg)
        if verdict is not None:
            self._drop(verdict, "dropped %s neighbour message from sysid %d (boot %s, seq %d) from %s",
                       verdict, msg.sysid, msg.boot, msg.seq, source)
            return None
        now_s = self._clock()
        if msg.sysid not in self._entries and len(self._entries) >= self.max_neighbours:
            self._drop_stale(now_s)
            if len(self._entries) >= self.max_neighbours:
                self._drop("table_full", "dropped message of sysid %d: table holds max_neighbours=%d",
                           msg.sysid, self.max_neighbours)
                return None
        self._remember(msg)
        entry = Neighbour(sysid=msg.sysid, boot=msg.boot, seq=msg.seq, t_s=msg.t_s, pos_m=msg.pos_m,
                          served=msg.served, received_s=now_s)
        self._entries[msg.sysid] = entry
        self.counters["accepted"] += 1
        if self.on_accept is not None:
            self.on_accept(entry)
        return entry

    def _drop(self, reason: str, fmt: str, *args) -> None:
        self.counters[reason] += 1
        self._log.warning(reason, fmt, *args)

    def _order(self, msg: NeighbourMessage) -> str | None:
        """None if ``msg`` is new; else the counter it falls under."""
        if msg.boot in self._superseded.get(msg.sysid, ()):
            return "replayed"
        latest = self._latest.get(msg.sysid)
        if latest is None or latest[0] != msg.boot:
            return None  # first message heard from this sysid, or a restarted agent
        if msg.seq == latest[1]:
            return "replayed"
        return "out_of_order" if msg.seq < latest[1] else None

    def _remember(self, msg: NeighbourMessage) -> None:
        latest = self._latest.get(msg.sysid)
        if latest is not None and latest[0] != msg.boot:
            old = self._superseded.setdefault(msg.sysid, {})
            old[latest[0]] = None
            while len(old) > MAX_SUPERSEDED_BOOTS:
                del old[next(iter(old))]
        self._latest[msg.sysid] = (msg.boot, msg.seq)

    def _drop_stale(self, now_s: float) -> None:
        for sysid, entry in list(self._entries.items()):
            if now_s - entry.received_s > self.stale_s:
                del self._entries[sysid]
                self.counters["stale_dropped"] += 1

    def all_fresh(self) -> list[Neighbour]:
        """Every neighbour heard within ``stale_s``, by sysid (stale ones are dropped and counted)."""
        self._drop_stale(self._clock())
        return [self._entries[sysid] for sysid in sorted(self._entries)]

    def neighbours(self, own_pos_m: Sequence[float], range_m: float) -> list[Neighbour]:
        """Fresh neighbours within ``range_m`` (3-D distance, inclusive) of ``own_pos_m``, by sysid."""
        pos_m = _check_pos(own_pos_m)
        try:
            limit_m = float(range_m)
        except (TypeError, ValueError):
            limit_m = math.nan
        if isinstance(range_m, bool | str) or not limit_m >= 0:  # NaN fails the comparison
            raise ValueError(f"range_m must be a non-negative number of metres, got {range_m!r}")
        return [n for n in self.all_fresh() if n.distance_m(pos_m) <= limit_m]
