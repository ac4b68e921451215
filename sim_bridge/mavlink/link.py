"""The UDP side of one simulated vehicle: a MAVLink 2 endpoint built on pymavlink's codec and asyncio.

Like ArduPilot's SITL, the vehicle sends to every peer it has heard from in the last ``peer_timeout_s`` seconds
and to any fixed ``--out`` address, and answers each request to its sender. The peer table holds at most
``max_peers`` addresses (a UDP source address costs an attacker nothing): silent peers expire, and while the table
is full of live ones a newcomer gets answers but no streams. A MAVLink frame never spans UDP datagrams, so every
datagram is parsed from a clean parser: a truncated or garbage datagram cannot swallow the next one.

Nothing a client sends can raise out of here: malformed datagrams, unknown messages, messages for other systems
and, with signing on, unsigned, forged or replayed packets (:mod:`.signing`) are dropped and counted in
:attr:`VehicleLink.counters`.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .copter import SimCopter
from .logs import RateLimitedLog
from .signing import RecentSignatures, SigningParser, StreamGuard, mavlink_timestamp_now

__all__ = ["VehicleLink", "mavlink_timestamp_now", "CONTROL_MESSAGES"]

log = logging.getLogger(__name__)

# Messages that make their sender the vehicle's controller (its silence then triggers the failsafe).
# (MISSION_ITEM with current = 2 is a guided goto, as DroneKit's simple_goto sends it.)
CONTROL_MESSAGES = {"SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT", "MISSION_ITEM",
                    "MISSION_ITEM_INT"}
CONTROL_COMMANDS = {mavlink.MAV_CMD_DO_REPOSITION}


@dataclass
class Peer:
    last_heard_wall_s: float
    controller: bool = False


class VehicleLink(asyncio.DatagramProtocol):
    def __init__(self, copter: SimCopter, vehicle_time: Callable[[], float], peer_timeout_s: float,
                 outs: list[tuple[str, int]] | None = None, signing_key: bytes | None = None, *,
                 max_peers: int = 32, recent_signatures: RecentSignatures | None = None):
        self.copter = copter
        self.vehicle_time = vehicle_time
        self.peer_timeout_s = peer_timeout_s
        self.max_peers = max_peers
        self.outs = list(outs or [])
        self.peers: dict[tuple[str, int], Peer] = {}
        self.counters: Counter[str] = Counter()
        self.transport: asyncio.DatagramTransport | None = None
        self.mav = mavlink.MAVLink(None, srcSystem=copter.sysid, srcComponent=1)
        self.signing_key = signing_key
        self.guard: StreamGuard | None = None
        if signing_key is not None:
            self.mav.signing.secret_key = signing_key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = 0
            self.mav.signing.timestamp = mavlink_timestamp_now()
            self.guard = StreamGuard(signing_key, recent_signatures or RecentSignatures(65536))
            self.parser: mavlink.MAVLink = SigningParser(self.guard, copter.sysid)
        else:
            self.parser = mavlink.MAVLink(None, srcSystem=copter.sysid, srcComponent=1)
        self.parser.robust_parsing = True
        self.on_control: Callable[[SimCopter], None] | None = None  # lockstep clock hook
        self.log = RateLimitedLog(log, copter.scenario.vehicle.log_interval_s)

    # -- asyncio protocol ------------------------------------------------------------------------------------
    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def error_received(self, exc: Exception) -> None:  # e.g. a send the system refuses, or ICMP unreachable
        self.counters["socket_errors"] += 1
        self.log("socket", logging.WARNING, "vehicle %d: socket error: %s (%d so far)", self.copter.sysid, exc,
                 self.counters["socket_errors"])

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.counters["datagrams"] += 1
        try:
            self._receive(data, addr)
        except Exception:  # a daemon never dies of its input: count, log now and then, go on
            self.counters["handler_errors"] += 1
            self.log("handler", logging.ERROR, "vehicle %d: error handling a datagram from %s (%d so far)",
                     self.copter.sysid, addr, self.counters["handler_errors"], exc_info=True)

    def _malformed(self, addr: tuple[str, int]) -> None:
        self.counters["malformed"] += 1
        self.log("malformed", logging.INFO, "vehicle %d: dropped a malformed datagram from %s (%d so far)",
                 self.copter.sysid, addr, self.counters["malformed"])

    def _refused(self, addr: tuple[str, int]) -> None:
        self.counters["refused_signature"] += 1
        r = self.guard.refusals if self.guard is not None else Counter()
        self.log("signature", logging.WARNING, "vehicle %d: refused a packet from %s on the signed link (%d so far: "
                 "unsigned %d, bad signature %d, old %d, replayed %d)", self.copter.sysid, addr,
                 self.counters["refused_signature"], self.counters["refused_signature"] - r.total(),
                 r["bad_signature"], r["old_timestamp"] + r["old_new_stream"], r["replayed"])

    def _parse(self, data: bytes, addr: tuple[str, int]) -> list[Any]:
        """The frames of one datagram, from a clean parser; a trailing partial frame counts as malformed."""
        p = self.parser
        p.buf, p.buf_index, p.expected_length, p.have_prefix_error = bytearray(), 0, mavlink.HEADER_LEN_V1 + 2, False
        try:
            messages = p.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some corrupt input even in robust mode
            self._malformed(addr)
            return []
        if p.buf_len() > 0:
            self._malformed(addr)  # truncated: the rest of that frame will never come
        return messages

    def _receive(self, data: bytes, addr: tuple[str, int]) -> None:
        for msg in self._parse(data, addr):
            kind = msg.get_type()
            if kind == "BAD_DATA":
                reason = str(getattr(msg, "reason", ""))
                if "signature" in reason.lower():
                    self._refused(addr)
                else:
                    self._malformed(addr)
                continue
            if kind.startswith("UNKNOWN"):
                self.counters["unknown"] += 1
                continue
            target = getattr(msg, "target_system", 0)
            component = getattr(msg, "target_component", 0)
            if (target not in (0, self.copter.sysid)) or (component not in (0, 1)):
                self.counters["other_system"] += 1
                continue
            self.counters["accepted"] += 1
            peer = self._peer(addr)
            now = self.vehicle_time()
            if kind in CONTROL_MESSAGES or (kind in ("COMMAND_LONG", "COMMAND_INT")
                                            and int(msg.command) in CONTROL_COMMANDS):
                peer.controller = True
            if peer.controller:
                self.copter.last_controller_s = now
            accepted_before = self.copter.targets_accepted
            replies = self.copter.handle(msg, self.mav, now)
            if self.copter.targets_accepted != accepted_before and self.on_control is not None:
                self.on_control(self.copter)  # only a target the vehicle took counts for the lockstep clock
            for reply in replies:
                self.send(reply, [addr])

    def _peer(self, addr: tuple[str, int]) -> Peer:
        """The peer at ``addr``, heard now; a newcomer joins the table only if there is room after expiry."""
        wall = time.monotonic()
        peer = self.peers.get(addr)
        if peer is None:
            peer = Peer(wall)
            self._expire(wall)
            if len(self.peers) < self.max_peers:
                self.peers[addr] = peer
            else:
                self.counters["peers_refused"] += 1
        peer.last_heard_wall_s = wall
        return peer

    def _expire(self, wall_s: float) -> None:
        cutoff = wall_s - self.peer_timeout_s
        for addr in [a for a, p in self.peers.items() if p.last_heard_wall_s < cutoff]:
            del self.peers[addr]
            self.counters["peers_expired"] += 1

    # -- sending ---------------------------------------------------------------------------------------------
    def destinations(self) -> list[tuple[str, int]]:
        self._expire(time.monotonic())
        live = list(self.peers)
        return live + [o for o in self.outs if o not in self.peers]

    def send(self, msg: Any, addrs: list[tuple[str, int]] | None = None) -> None:
        if self.transport is None:
            return
        if self.guard is not None:  # never sign behind the clock, nor behind a timestamp accepted from a client
            self.mav.signing.timestamp = max(self.mav.signing.timestamp, mavlink_timestamp_now(), self.guard.latest)
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        for addr in self.destinations() if addrs is None else addrs:
            self.transport.sendto(buf, addr)
        self.counters["sent"] += 1

    def broadcast(self, messages: list[Any]) -> None:
        if not messages:
            return
        addrs = self.destinations()
        if not addrs:
            return
        for msg in messages:
            self.send(msg, addrs)
