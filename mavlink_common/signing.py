"""MAVLink 2 signing as both ends check it: verify first, then advance the stream; and, for a fleet, refuse replays
fleet-wide. One copy for the simulated vehicles (``sim_bridge``) and the agent's and payload world's client link.

The signing spec (mavlink.io, "Message Signing"): a signed frame ends in link id, a 48-bit timestamp (10 us since
2015-01-01) and the first 6 bytes of sha256(key + frame up to the timestamp). Timestamps increase per *stream*,
the tuple (link id, system, component): a frame of a known stream must be newer than the last one accepted; a new
stream is accepted if it is at most one minute behind the vehicle's clock. pymavlink 2.4.x's ``check_signature``
stores a frame's timestamp before checking its signature, so one wrong-key frame with a far-future timestamp locks
the stream's owner out; :class:`StreamGuard` checks the signature first and changes nothing for a frame that fails.

Each receiver keeps its own streams (a ground station that opens one connection per vehicle with the same link id
runs an independent clock on each). A frame accepted by one vehicle and replayed to another (a command to system
0, say) is new to the second vehicle's streams, so the fleet also shares :class:`RecentSignatures`: the signatures
of the last ``capacity`` frames any vehicle accepted; two genuine frames differ in timestamp or content, so their
signatures differ (a 48-bit hash).
"""

from __future__ import annotations

import hashlib
import hmac
import struct
import time
from collections import Counter, deque

from pymavlink.dialects.v20 import ardupilotmega as mavlink

__all__ = ["GuardedCodec", "RecentSignatures", "StreamGuard", "mavlink_timestamp_now"]

_EPOCH_2015 = 1_420_070_400
_NEW_STREAM_MAX_AGE = 60 * 100_000  # one minute in 10 us units (the spec's rule for a stream not seen before)
_TIMESTAMP = struct.Struct("<IH")


def mavlink_timestamp_now() -> int:
    """MAVLink 2 signing timestamp: units of 10 microseconds since 2015-01-01 UTC."""
    return int((time.time() - _EPOCH_2015) * 100_000)


class RecentSignatures:
    """The signatures of the last ``capacity`` frames accepted anywhere in the fleet (a bounded FIFO set)."""

    def __init__(self, capacity: int):
        self.capacity = capacity
        self._seen: set[bytes] = set()
        self._order: deque[bytes] = deque()

    def __contains__(self, signature: bytes) -> bool:
        return signature in self._seen

    def add(self, signature: bytes) -> None:
        self._seen.add(signature)
        self._order.append(signature)
        while len(self._order) > self.capacity:
            self._seen.discard(self._order.popleft())


class StreamGuard:
    """One receiver's incoming signing state: its streams' timestamps, its clock, and (for a fleet of vehicles) the
    fleet's recent set."""

    def __init__(self, key: bytes, recent: RecentSignatures | None = None):
        self.key = key
        self.recent = recent
        self.streams: dict[tuple[int, int, int], int] = {}
        self.latest = 0  # the largest timestamp accepted (the vehicle's clock never runs behind it)
        self.refusals: Counter[str] = Counter()  # signed frames refused, by reason

    def accept(self, frame: bytes | bytearray, src_system: int, src_component: int) -> bool:
        """Whether a signed frame is genuine and fresh; only then its stream and the fleet's set advance."""
        signature = bytes(frame[-6:])
        if not hmac.compare_digest(hashlib.sha256(self.key + bytes(frame[:-6])).digest()[:6], signature):
            self.refusals["bad_signature"] += 1
            return False
        low, high = _TIMESTAMP.unpack(bytes(frame[-12:-6]))
        timestamp = low + (high << 32)
        stream = (frame[-13], src_system, src_component)
        last = self.streams.get(stream)
        if last is not None and timestamp <= last:
            self.refusals["old_timestamp"] += 1
            return False
        if last is None and timestamp + _NEW_STREAM_MAX_AGE < max(self.latest, mavlink_timestamp_now()):
            self.refusals["old_new_stream"] += 1
            return False
        if self.recent is not None and signature in self.recent:
            self.refusals["replayed"] += 1
            return False
        self.streams[stream] = timestamp
        self.latest = max(self.latest, timestamp)
        if self.recent is not None:
            self.recent.add(signature)
        return True


class GuardedCodec(mavlink.MAVLink):
    """pymavlink's codec with :class:`StreamGuard` in place of its own signature check; unsigned frames refused."""

    def __init__(self, guard: StreamGuard, src_system: int, src_component: int):
        super().__init__(None, srcSystem=src_system, srcComponent=src_component)
        self.guard = guard
        self.signing.secret_key = guard.key  # makes decode() check every frame's signature
        self.signing.allow_unsigned_callback = lambda mav, msg_id: False

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:  # noqa: N803
        return self.guard.accept(msgbuf, srcSystem, srcComponent)
