"""The table of neighbours an agent hears: every received datagram goes through ``offer``, which never raises.

What a message must pass, in order: its fleet (another fleet's is ``other_fleet``), its signature, its fields'
types and ranges (``malformed``), freshness (``expired``: sent more than ``max_age_s`` from the receiver's wall
clock, either way: a capture of an earlier run replayed), the order of its sender's messages (``replayed``,
``out_of_order``) and plausibility against this world (``implausible``: outside the area plus a margin, serving
more users than there are, or a world step far from the receiver's).

Order per sysid: messages of one boot must have growing ``seq``. A message of another boot displaces the live one
only if it was sent later than the live boot's latest message (by the senders' wall clocks): a restarted agent
takes over at once, but a replayed old boot never silences the live agent, even within the freshness window. A
displaced boot is remembered, so its later messages are ``replayed``.
"""

from __future__ import annotations

import collections
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from mavlink_common.ratelimit import LogLimiter

from .message import DEFAULT_FLEET, BusMessageError, NeighbourMessage, check_fleet, check_key, decode

logger = logging.getLogger(__name__)

COUNTERS = ("accepted", "own", "other_fleet", "oversized", "malformed", "version", "unsigned", "forged", "expired",
            "replayed", "out_of_order", "implausible", "stale_dropped", "table_full", "internal_errors")
# Boots of one sysid remembered after a newer boot replaced them (a replay of an older one would pass as new).
MAX_SUPERSEDED_BOOTS = 64
DEFAULT_MAX_AGE_S = 5.0  # wall s a message may be old (or ahead: clocks of two hosts differ) and still be fresh


@dataclass(frozen=True)
class WorldLimits:
    """What a neighbour of this world can plausibly report (from the scenario the agent flies)."""

    size_x_m: float  # area extent north (m); positions may lie up to margin_m outside it
    size_y_m: float  # area extent east (m)
    max_altitude_m: float  # highest altitude a UAV may reach (m)
    max_served: int  # ground users in the world
    margin_m: float = 500.0  # m around the area (GPS error, a vehicle flown outside by hand)
    max_step_skew: int = 100  # world steps between a neighbour's step and ours (a genuine one is within a few)

    def problem(self, msg: NeighbourMessage, own_step: int | None) -> str | None:
        """Why ``msg`` cannot come from a UAV of this world, or None."""
        x, y, h = msg.pos_m
        m = self.margin_m
        if not (-m <= x <= self.size_x_m + m and -m <= y <= self.size_y_m + m and -m <= h <= self.max_altitude_m + m):
            return (f"position ({x:.6g}, {y:.6g}, {h:.6g}) m outside the area {self.size_x_m:g} x {self.size_y_m:g} m "
                    f"up to {self.max_altitude_m:g} m, plus {m:g} m")
        if msg.served > self.max_served:
            return f"serves {msg.served} users, and this world has {self.max_served}"
        if msg.step is not None and own_step is not None and abs(msg.step - own_step) > self.max_step_skew:
            return f"world step {msg.step}, ours is {own_step} (at most {self.max_step_skew} apart)"
        return None


@dataclass
class Neighbour:
    sysid: int
    boot: str
    seq: int
    t_s: float  # the sender's vehicle time of the step the message describes
    pos_m: tuple[float, float, float]  # x north, y east, h up, area frame
    served: int
    received_s: float  # table clock (monotonic wall time) at receipt
    step: int | None = None  # the world's step index the message describes
    sent_s: float = 0.0  # the sender's Unix time at sending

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
    """Neighbours heard recently, at most one entry per sysid (its latest message); see the module's docstring.

    Entries are dropped once older than ``stale_s`` (``clock``, monotonic); the order history outlives them.
    ``own_boot`` (set by the bus when it publishes) lets the table warn when another agent uses our sysid;
    ``own_step`` (set by the agent at each world step) is what ``limits`` compares a neighbour's step with.
    """

    def __init__(self, own_sysid: int, key: bytes | None = None, stale_s: float = 2.0,
                 clock: Callable[[], float] = time.monotonic, max_neighbours: int = 256, *,
                 fleet: str = DEFAULT_FLEET, max_age_s: float = DEFAULT_MAX_AGE_S,
                 wall_clock: Callable[[], float] = time.time, limits: WorldLimits | None = None):
        if isinstance(own_sysid, bool) or not isinstance(own_sysid, int) or not 1 <= own_sysid <= 255:
            raise ValueError(f"own_sysid must be an integer in 1..255, got {own_sysid!r}")
        for name, value in (("stale_s", stale_s), ("max_age_s", max_age_s)):
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) or value <= 0:
                raise ValueError(f"{name} must be a positive number of seconds, got {value!r}")
        if isinstance(max_neighbours, bool) or not isinstance(max_neighbours, int) or max_neighbours < 1:
            raise ValueError(f"max_neighbours must be a positive integer, got {max_neighbours!r}")
        self.own_sysid = own_sysid
        self.fleet = check_fleet(fleet)
        self.stale_s = float(stale_s)
        self.max_age_s = float(max_age_s)
        self.max_neighbours = max_neighbours
        self.limits = limits
        self.own_boot: str | None = None
        self.own_step: int | None = None
        self.counters: collections.Counter = collections.Counter(dict.fromkeys(COUNTERS, 0))
        self._key = check_key(key)
        self._clock = clock
        self._wall_clock = wall_clock
        self._entries: dict[int, Neighbour] = {}
        self._latest: dict[int, tuple[str, int, float]] = {}  # sysid -> (boot, seq, sent_s) last accepted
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
            msg = decode(data, self._key, self.fleet)
        except BusMessageError as exc:
            self._drop(exc.reason, "dropped neighbour message from %s: %s", source, exc)
            return None
        if msg.sysid == self.own_sysid:
            self.counters["own"] += 1  # multicast loops back and MQTT echoes: expected
            if self.own_boot is not None and msg.boot != self.own_boot:
                self._log.warning("sysid_clash", "another agent (boot %s, from %s) sends as our sysid %d: "
                                  "system ids must be unique in the fleet", msg.boot, source, msg.sysid)
            return None
        age_s = self._wall_clock() - msg.sent_s
        if abs(age_s) > self.max_age_s:
            self._drop("expired", "dropped neighbour message from sysid %d (boot %s, seq %d) from %s: sent %.1f s "
                       "%s our clock, more than %.1f s (a replay, or clocks not synchronised)", msg.sysid, msg.boot,
                       msg.seq, source, abs(age_s), "before" if age_s > 0 else "ahead of", self.max_age_s)
            return None
        verdict = self._order(msg)
        if verdict is not None:
            self._drop(verdict, "dropped %s neighbour message from sysid %d (boot %s, seq %d) from %s",
                       verdict, msg.sysid, msg.boot, msg.seq, source)
            return None
        problem = self.limits.problem(msg, self.own_step) if self.limits is not None else None
        if problem is not None:
            self._drop("implausible", "dropped neighbour message from sysid %d from %s: %s", msg.sysid, source, problem)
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
                          served=msg.served, received_s=now_s, step=msg.step, sent_s=msg.sent_s)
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
        if latest is None:
            return None  # first message heard from this sysid
        if latest[0] != msg.boot:  # a restarted agent, if it started after the live boot's latest message
            return None if msg.sent_s > latest[2] else "replayed"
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
        self._latest[msg.sysid] = (msg.boot, msg.seq, msg.sent_s)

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
