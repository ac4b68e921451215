"""The UDP side of one simulated vehicle: a MAVLink 2 endpoint built on pymavlink's codec and asyncio.

Like ArduPilot's SITL, the vehicle sends to every peer it has heard from in the last ``peer_timeout_s`` seconds
and to any fixed ``--out`` address, and answers each request to its sender. Each peer gets its own parser (UDP
datagrams from different clients must not be spliced together). Nothing a client sends can raise out of here:
malformed datagrams, unknown messages, messages for other systems and, with signing on, unsigned, forged or
replayed packets are dropped and counted in :attr:`VehicleLink.counters`.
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

__all__ = ["VehicleLink", "mavlink_timestamp_now", "CONTROL_MESSAGES"]

log = logging.getLogger(__name__)

# Messages that make their sender the vehicle's controller (its silence then triggers the failsafe).
CONTROL_MESSAGES = {"SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT"}
CONTROL_COMMANDS = {mavlink.MAV_CMD_DO_REPOSITION}
_EPOCH_2015 = 1_420_070_400


def mavlink_timestamp_now() -> int:
    """MAVLink 2 signing timestamp: units of 10 microseconds since 2015-01-01 UTC."""
    return int((time.time() - _EPOCH_2015) * 100_000)


@dataclass
class Peer:
    parser: mavlink.MAVLink
    last_heard_wall_s: float
    controller: bool = False


class VehicleLink(asyncio.DatagramProtocol):
    def __init__(self, copter: SimCopter, vehicle_time: Callable[[], float], peer_timeout_s: float,
                 outs: list[tuple[str, int]] | None = None, signing_key: bytes | None = None):
        self.copter = copter
        self.vehicle_time = vehicle_time
        self.peer_timeout_s = peer_timeout_s
        self.outs = list(outs or [])
        self.peers: dict[tuple[str, int], Peer] = {}
        self.counters: Counter[str] = Counter()
        self.transport: asyncio.DatagramTransport | None = None
        self.mav = mavlink.MAVLink(None, srcSystem=copter.sysid, srcComponent=1)
        self.signing_key = signing_key
        self._incoming_signing = None
        if signing_key is not None:
            self.mav.signing.secret_key = signing_key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = 0
            self.mav.signing.timestamp = mavlink_timestamp_now()
            # One signing state for every peer of this vehicle, so that a packet replayed from another address
            # is still seen as old; it starts at the current time, so packets captured earlier are refused.
            self._incoming_signing = mavlink.MAVLinkSigning()
            self._incoming_signing.secret_key = signing_key
            self._incoming_signing.timestamp = mavlink_timestamp_now()
            self._incoming_signing.allow_unsigned_callback = lambda mav, msg_id: False
        self.on_control: Callable[[SimCopter], None] | None = None  # lockstep clock hook

    # -- asyncio protocol ------------------------------------------------------------------------------------
    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def error_received(self, exc: Exception) -> None:  # e.g. ICMP port unreachable from a client that left
        self.counters["socket_errors"] += 1

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.counters["datagrams"] += 1
        try:
            self._receive(data, addr)
        except Exception:  # a daemon never dies of its input: count, log once in a while, go on
            self.counters["handler_errors"] += 1
            if self.counters["handler_errors"] <= 5:
                log.exception("vehicle %d: error handling a datagram from %s", self.copter.sysid, addr)

    def _receive(self, data: bytes, addr: tuple[str, int]) -> None:
        peer = self.peers.get(addr)
        if peer is None:
            parser = mavlink.MAVLink(None, srcSystem=self.copter.sysid, srcComponent=1)
            parser.robust_parsing = True
            if self._incoming_signing is not None:
                parser.signing = self._incoming_signing
            peer = Peer(parser, 0.0)
        try:
            messages = peer.parser.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some corrupt input even in robust mode
            self.counters["malformed"] += 1
            peer.parser.buf = bytearray()
            peer.parser.buf_index = 0
            return
        for msg in messages:
            kind = msg.get_type()
            if kind == "BAD_DATA":
                reason = str(getattr(msg, "reason", ""))
                self.counters["refused_signature" if "signature" in reason.lower() else "malformed"] += 1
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
            if addr not in self.peers:
                self.peers[addr] = peer
            peer.last_heard_wall_s = time.monotonic()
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

    # -- sending ---------------------------------------------------------------------------------------------
    def destinations(self) -> list[tuple[str, int]]:
        cutoff = time.monotonic() - self.peer_timeout_s
        live = [addr for addr, p in self.peers.items() if p.last_heard_wall_s >= cutoff]
        return live + [o for o in self.outs if o not in live]

    def send(self, msg: Any, addrs: list[tuple[str, int]] | None = None) -> None:
        if self.transport is None:
            return
        if self.signing_key is not None:
            self.mav.signing.timestamp = max(self.mav.signing.timestamp, mavlink_timestamp_now())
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
