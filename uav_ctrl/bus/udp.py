"""The default neighbour bus: UDP multicast, no broker.

Every agent binds the group's port (SO_REUSEADDR + SO_REUSEPORT, so many agents share one host) and joins the
group on one interface, 127.0.0.1 by default so that it works where loopback is the only interface. TTL 1 keeps
datagrams on the link; IP_MULTICAST_LOOP delivers them to the agents of this host too (and to the sender, whose
own messages the table drops). Binding the group address, not INADDR_ANY, keeps unicast and other groups out.
"""

from __future__ import annotations

import asyncio
import ipaddress
import logging
import socket
import struct
from typing import Any, Self

from mavlink_common.ratelimit import LogLimiter
from mavlink_common.receive import fit_receive_size

from .base import NeighbourBus
from .message import NeighbourMessage, encode
from .table import NeighbourTable

logger = logging.getLogger(__name__)

DEFAULT_GROUP = "239.255.76.68"  # administratively scoped (RFC 2365), site-local
DEFAULT_PORT = 14499
DEFAULT_IFACE = "127.0.0.1"
# Datagrams queued in the transport beyond this are dropped (counted): stale positions are worth nothing.
MAX_SEND_BUFFER_BYTES = 64 * 1024


def multicast_socket(group: str, port: int, iface: str) -> socket.socket:
    """A non-blocking UDP socket bound to ``group:port``, joined on ``iface``, sending there with TTL 1."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        sock.bind((group, port))
        group_b, iface_b = socket.inet_aton(group), socket.inet_aton(iface)
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, struct.pack("4s4s", group_b, iface_b))
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, iface_b)
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
        sock.setblocking(False)
    except BaseException:
        sock.close()
        raise
    return sock


def _is_ipv4(text: str) -> bool:
    try:
        ipaddress.IPv4Address(text)
    except ValueError:
        return False
    return True


class _Protocol(asyncio.DatagramProtocol):
    def __init__(self, bus: UdpMulticastBus):
        self._bus = bus

    def datagram_received(self, data: bytes, addr) -> None:
        if data == self._bus.last_sent:  # our own, looped back (every agent of a host binds the group's port)
            self._bus.table.counters["own"] += 1  # as the table counts it: not decoded only to be dropped
            return
        self._bus.table.offer(data, source=f"{addr[0]}:{addr[1]}")

    def error_received(self, exc: OSError) -> None:
        self._bus._send_failed(exc)

    def connection_lost(self, exc: Exception | None) -> None:
        if exc is not None:
            logger.warning("neighbour bus socket on %s closed: %s", self._bus.where, exc)


class UdpMulticastBus(NeighbourBus):
    def __init__(self, *, own_sysid: int, key: bytes | None = None, stale_s: float = 2.0,
                 group: str = DEFAULT_GROUP, port: int = DEFAULT_PORT, iface: str = DEFAULT_IFACE, **table: Any):
        if not _is_ipv4(group) or not ipaddress.IPv4Address(group).is_multicast:
            raise ValueError(f"multicast group must be an IPv4 address in 224.0.0.0/4, got {group!r}")
        if not _is_ipv4(iface):
            raise ValueError(f"iface must be the IPv4 address of a local interface (e.g. 127.0.0.1), got {iface!r}")
        if isinstance(port, bool) or not isinstance(port, int) or not 1 <= port <= 65535:
            raise ValueError(f"port must be an integer in 1..65535, got {port!r}")
        super().__init__(NeighbourTable(own_sysid, key=key, stale_s=stale_s, **table))
        self.group, self.port, self.iface = group, port, iface
        self.where = f"udp://{group}:{port}?iface={iface}"
        self._key = key
        self._transport: asyncio.DatagramTransport | None = None
        self._log = LogLimiter(logger)
        self.last_sent = b""  # the datagram we sent last

    async def __aenter__(self) -> Self:
        try:
            sock = multicast_socket(self.group, self.port, self.iface)
        except OSError as exc:
            raise OSError(exc.errno, f"cannot open the neighbour bus {self.where}: {exc.strerror} "
                                     f"(iface must be the address of a local, multicast-capable interface)") from exc
        loop = asyncio.get_running_loop()
        try:
            self._transport, _ = await loop.create_datagram_endpoint(lambda: _Protocol(self), sock=sock)
            fit_receive_size(self._transport)
        except BaseException:
            sock.close()
            raise
        logger.info("neighbour bus open on %s", self.where)
        return self

    async def __aexit__(self, exc_type, exc, tb) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None
            logger.info("neighbour bus closed on %s", self.where)

    async def publish(self, msg: NeighbourMessage) -> None:
        self.publish_nowait(msg)

    def publish_nowait(self, msg: NeighbourMessage) -> None:
        self._check_outgoing(msg)
        if self._transport is None:
            raise RuntimeError(f"neighbour bus {self.where} is not open (use it as `async with`)")
        if self._transport.get_write_buffer_size() > MAX_SEND_BUFFER_BYTES:
            self._send_failed(BlockingIOError("send buffer full"))
            return
        errors_before = self.counters["send_errors"]
        self.last_sent = encode(msg, self._key)
        self._transport.sendto(self.last_sent, (self.group, self.port))
        if self.counters["send_errors"] == errors_before:  # sendto reports immediate errors via error_received
            self.counters["sent"] += 1

    def _send_failed(self, exc: OSError) -> None:
        self.counters["send_errors"] += 1
        self._log.warning("send", "neighbour bus %s: send failed: %s", self.where, exc)
