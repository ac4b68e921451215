"""The UDP side of the simulated fleet: each vehicle's MAVLink 2 endpoint, and the fleet's one ground-station endpoint.

Both are built on pymavlink's codec and asyncio. A MAVLink frame never spans UDP datagrams, so every datagram is
parsed from a clean parser: a truncated or garbage datagram cannot swallow the next one. Streams go out coalesced:
a vehicle's messages of one tick share datagrams of up to ``MAX_DATAGRAM_BYTES`` (a world step's STEP and SERVED
share one too: an agent wakes once at the step). Nothing a client sends can
raise out of here: malformed datagrams, unknown messages, messages for other systems and, with signing on,
unsigned, forged or replayed packets (:mod:`.signing`) are dropped and counted in ``counters``.

:class:`VehicleLink`, one per vehicle on its own port. Like ArduPilot's SITL, the vehicle sends its streams to every
peer it has heard from in the last ``peer_timeout_s`` seconds, and answers each request to its sender. The peer
table holds at most ``max_peers`` addresses (a UDP source address costs an attacker nothing): silent peers expire,
and while the table is full of live ones a newcomer gets answers but no streams.

:class:`GcsLink`, the fleet's one endpoint for ground stations (``--gcs ADDRESS``), as a MAVLink router's: one
socket from which every vehicle's streams go to each ground-station address, so that a ground station sees the
whole fleet behind one address (and answers that one address). Every datagram that comes back to that socket is
parsed once, its signature checked once (the endpoint is a signed link of its own), and each message goes to the
vehicle its ``target_system`` names, to every vehicle for target 0 or a message with no target (a ground station's
HEARTBEAT), and nowhere (counted as other system) for a system the fleet does not have. The vehicle answers through
the same socket, to the address the message came from.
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

from mavlink_common.ratelimit import LogLimiter
from mavlink_common.signing import GuardedCodec, RecentSignatures, StreamGuard, mavlink_timestamp_now

from . import handlers
from .copter import SimCopter
from .tlog import Tlog

# The largest datagram a stream coalesces into: under an Ethernet MTU's UDP payload (1472 bytes), so that a ground
# station on another host gets whole datagrams, unfragmented.
MAX_DATAGRAM_BYTES = 1400

__all__ = ["VehicleLink", "GcsLink", "mavlink_timestamp_now", "CONTROL_MESSAGES"]

log = logging.getLogger(__name__)

# Messages that make their sender the vehicle's controller (its silence then triggers the failsafe).
# (MISSION_ITEM with current = 2 is a guided goto, as DroneKit's simple_goto sends it.)
CONTROL_MESSAGES = {"SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT", "MISSION_ITEM",
                    "MISSION_ITEM_INT"}
CONTROL_COMMANDS = {mavlink.MAV_CMD_DO_REPOSITION}

Address = tuple[str, int]
StreamTargets = tuple[list[Address], "GcsLink | None"]  # a vehicle socket's peers, and the ground-station endpoint


@dataclass
class Peer:
    last_heard_wall_s: float
    controller: bool = False


class _Endpoint(asyncio.DatagramProtocol):
    """A MAVLink 2 UDP socket: a clean parse of every datagram, counters, and rate-limited lines about bad input."""

    def __init__(self, name: str, signing_key: bytes | None, recent: RecentSignatures | None, sysid: int,
                 log_interval_s: float):
        self.name = name
        self.counters: Counter[str] = Counter()
        self.transport: asyncio.DatagramTransport | None = None
        self.guard: StreamGuard | None = None
        if signing_key is not None:
            self.guard = StreamGuard(signing_key, recent or RecentSignatures(65536))
            self.parser: mavlink.MAVLink = GuardedCodec(self.guard, sysid, 1)
        else:
            self.parser = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.parser.robust_parsing = True
        self.log = LogLimiter(log, log_interval_s)

    # -- asyncio protocol ------------------------------------------------------------------------------------
    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def error_received(self, exc: Exception) -> None:  # e.g. a send the system refuses, or ICMP unreachable
        self.counters["socket_errors"] += 1
        self.log.log(logging.WARNING, "socket", "%s: socket error: %s (%d so far)", self.name, exc,
                 self.counters["socket_errors"])

    def datagram_received(self, data: bytes, addr: Address) -> None:
        self.counters["datagrams"] += 1
        try:
            for msg in self._parse(data, addr):
                self._message(msg, addr)
        except Exception:  # a daemon never dies of its input: count, log now and then, go on
            self.counters["handler_errors"] += 1
            self.log.log(logging.ERROR, "handler", "%s: error handling a datagram from %s (%d so far)", self.name, addr,
                     self.counters["handler_errors"], exc_info=True)

    def _message(self, msg: Any, addr: Address) -> None:
        raise NotImplementedError

    # -- input -----------------------------------------------------------------------------------------------
    def _malformed(self, addr: Address) -> None:
        self.counters["malformed"] += 1
        self.log.log(logging.INFO, "malformed", "%s: dropped a malformed datagram from %s (%d so far)", self.name, addr,
                 self.counters["malformed"])

    def _refused(self, addr: Address) -> None:
        self.counters["refused_signature"] += 1
        r = self.guard.refusals if self.guard is not None else Counter()
        self.log.log(logging.WARNING, "signature", "%s: refused a packet from %s on the signed link (%d so far: "
                 "unsigned %d, bad signature %d, old %d, replayed %d)", self.name, addr,
                 self.counters["refused_signature"], self.counters["refused_signature"] - r.total(),
                 r["bad_signature"], r["old_timestamp"] + r["old_new_stream"], r["replayed"])

    def _parse(self, data: bytes, addr: Address) -> list[Any]:
        """The known messages of one datagram, from a clean parser; bad frames are counted (a trailing partial
        frame as malformed), unknown messages too."""
        p = self.parser
        p.buf, p.buf_index, p.expected_length, p.have_prefix_error = bytearray(), 0, mavlink.HEADER_LEN_V1 + 2, False
        try:
            frames = p.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some corrupt input even in robust mode
            self._malformed(addr)
            return []
        if p.buf_len() > 0:
            self._malformed(addr)  # truncated: the rest of that frame will never come
        messages = []
        for msg in frames:
            kind = msg.get_type()
            if kind == "BAD_DATA":
                if "signature" in str(getattr(msg, "reason", "")).lower():
                    self._refused(addr)
                else:
                    self._malformed(addr)
            elif kind.startswith("UNKNOWN"):
                self.counters["unknown"] += 1
            else:
                messages.append(msg)
        return messages


class VehicleLink(_Endpoint):
    def __init__(self, copter: SimCopter, vehicle_time: Callable[[], float], peer_timeout_s: float,
                 signing_key: bytes | None = None, *, max_peers: int = 32,
                 recent_signatures: RecentSignatures | None = None, gcs: GcsLink | None = None,
                 tlog: Tlog | None = None):
        super().__init__(f"vehicle {copter.sysid}", signing_key, recent_signatures, copter.sysid,
                         copter.scenario.vehicle.log_interval_s)
        self.copter = copter
        self.vehicle_time = vehicle_time
        self.peer_timeout_s = peer_timeout_s
        self.max_peers = max_peers
        self.peers: dict[Address, Peer] = {}  # heard on this vehicle's own port: they get its streams
        self.gcs_peers: dict[Address, Peer] = {}  # heard through the ground-station endpoint (streamed by it)
        self.gcs = gcs
        self.tlog = tlog
        self.mav = mavlink.MAVLink(None, srcSystem=copter.sysid, srcComponent=1)
        if signing_key is not None:
            self.mav.signing.secret_key = signing_key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = 0
            self.mav.signing.timestamp = mavlink_timestamp_now()
        self.on_control: Callable[[SimCopter], None] | None = None  # lockstep clock hook

    # -- input -----------------------------------------------------------------------------------------------
    def _message(self, msg: Any, addr: Address) -> None:
        self.accept(msg, addr)

    def accept(self, msg: Any, addr: Address, via_gcs: bool = False) -> None:
        """Handle one decoded message from ``addr`` (on this vehicle's port, or routed by the ground-station
        endpoint, ``via_gcs``) and answer it the way it came."""
        target = getattr(msg, "target_system", 0)
        component = getattr(msg, "target_component", 0)
        if (target not in (0, self.copter.sysid)) or (component not in (0, 1)):
            self.counters["other_system"] += 1
            return
        self.counters["accepted"] += 1
        if self.tlog is not None:
            self.tlog.write(msg.get_msgbuf())
        peer = self._peer(addr, self.gcs_peers if via_gcs else self.peers)
        now = self.vehicle_time()
        kind = msg.get_type()
        if kind in CONTROL_MESSAGES or (kind in ("COMMAND_LONG", "COMMAND_INT")
                                        and int(msg.command) in CONTROL_COMMANDS):
            peer.controller = True
        if peer.controller:
            self.copter.last_controller_s = now
        accepted_before = self.copter.targets_accepted
        replies = handlers.handle(self.copter, msg, self.mav, now)  # the replies
        if self.copter.targets_accepted != accepted_before and self.on_control is not None:
            self.on_control(self.copter)  # only a target the vehicle took counts for the lockstep clock
        for reply in replies:
            if via_gcs and self.gcs is not None:
                self.gcs.sendto(self.pack(reply), addr)
            else:
                self.send(reply, [addr])

    def _peer(self, addr: Address, table: dict[Address, Peer]) -> Peer:
        """The peer at ``addr``, heard now; a newcomer joins the table only if there is room after expiry."""
        wall = time.monotonic()
        peer = table.get(addr)
        if peer is None:
            peer = Peer(wall)
            self._expire(wall, table)
            if len(table) < self.max_peers:
                table[addr] = peer
            else:
                self.counters["peers_refused"] += 1
        peer.last_heard_wall_s = wall
        return peer

    def _expire(self, wall_s: float, table: dict[Address, Peer] | None = None) -> None:
        cutoff = wall_s - self.peer_timeout_s
        table = self.peers if table is None else table
        for addr in [a for a, p in table.items() if p.last_heard_wall_s < cutoff]:
            del table[addr]
            self.counters["peers_expired"] += 1

    # -- sending ---------------------------------------------------------------------------------------------
    def destinations(self) -> list[Address]:
        """Where this vehicle's own socket sends its streams (the ground-station endpoint streams it too)."""
        if not self.peers:  # most vehicles of a fleet have none: they stream through the ground-station endpoint
            return []
        self._expire(time.monotonic())
        return list(self.peers)

    def pack(self, msg: Any) -> bytes:
        """The packet of ``msg``: the next sequence number, signed when signing is on; logged to the tlog."""
        if self.guard is not None:  # never sign behind the clock, nor behind a timestamp accepted from a client
            latest = self.guard.latest
            if self.gcs is not None and self.gcs.guard is not None:
                latest = max(latest, self.gcs.guard.latest)
            self.mav.signing.timestamp = max(self.mav.signing.timestamp, mavlink_timestamp_now(), latest)
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.counters["sent"] += 1
        if self.tlog is not None:
            self.tlog.write(buf)
        return buf

    def send(self, msg: Any, addrs: list[Address] | None = None) -> None:
        """``msg`` to ``addrs`` from this vehicle's socket, or (None) as a stream: to its peers and the ground
        stations."""
        if self.transport is None:
            return
        buf = self.pack(msg)
        for addr in self.destinations() if addrs is None else addrs:
            self.transport.sendto(buf, addr)
        if addrs is None and self.gcs is not None:
            self.gcs.stream(buf)

    def stream_targets(self) -> StreamTargets | None:
        """Where this vehicle's streams go now: its own socket's peers and the ground-station endpoint (None:
        nowhere, so that nothing is packed and no sequence number is spent)."""
        if self.transport is None:
            return None
        addrs = self.destinations()
        gcs = self.gcs if self.gcs is not None and self.gcs.addresses else None
        return (addrs, gcs) if addrs or gcs is not None else None

    def send_stream(self, packets: list[bytes], targets: StreamTargets) -> None:
        """``packets`` to ``targets`` (:meth:`stream_targets`), as few datagrams as fit them (:func:`coalesce`)."""
        addrs, gcs = targets
        for datagram in coalesce(packets):
            for addr in addrs:
                self.transport.sendto(datagram, addr)
            if gcs is not None:
                gcs.stream(datagram)


def coalesce(packets: list[bytes], limit: int = MAX_DATAGRAM_BYTES) -> list[bytes]:
    """Consecutive packets joined into datagrams of at most ``limit`` bytes (a packet longer than that alone).

    One tick's stream of a vehicle is a few hundred bytes: one datagram instead of one per message saves most of
    the sender's system calls and wakes each receiver once, as ArduPilot's UDP ports send their output. Receivers
    parse every frame of a datagram (a frame still never spans two)."""
    if sum(map(len, packets)) <= limit:  # a tick's stream: most often one datagram
        return [b"".join(packets)] if packets else []
    datagrams: list[bytes] = []
    run: list[bytes] = []
    size = 0
    for packet in packets:
        if run and size + len(packet) > limit:
            datagrams.append(b"".join(run))
            run, size = [], 0
        run.append(packet)
        size += len(packet)
    if run:
        datagrams.append(b"".join(run))
    return datagrams


class GcsLink(_Endpoint):
    """The fleet's one ground-station endpoint: streams of every vehicle out to ``addresses``, messages routed in."""

    def __init__(self, addresses: list[Address], signing_key: bytes | None = None, *,
                 recent_signatures: RecentSignatures | None = None, log_interval_s: float = 10.0):
        super().__init__("ground-station endpoint", signing_key, recent_signatures, 0, log_interval_s)
        self.addresses = list(addresses)
        self.vehicles: dict[int, VehicleLink] = {}

    def add(self, link: VehicleLink) -> None:
        self.vehicles[link.copter.sysid] = link
        link.gcs = self

    def _message(self, msg: Any, addr: Address) -> None:
        target = getattr(msg, "target_system", 0)
        if not target:
            for link in self.vehicles.values():
                link.accept(msg, addr, via_gcs=True)
            return
        link = self.vehicles.get(target)
        if link is None:
            self.counters["other_system"] += 1
            return
        link.accept(msg, addr, via_gcs=True)

    def stream(self, packet: bytes) -> None:
        if self.transport is None:
            return
        for addr in self.addresses:
            self.transport.sendto(packet, addr)

    def sendto(self, packet: bytes, addr: Address) -> None:
        if self.transport is not None:
            self.transport.sendto(packet, addr)
