"""MAVLink 2 over asyncio for the agent: pymavlink's generated codec fed from a transport, no ``mavutil`` thread.

Addresses are written as pymavlink writes them:

- ``udpout:HOST:PORT`` send to a vehicle listening there (uav-sim, SITL's ``--out`` ports); it answers to our
  source port, so we speak first (our heartbeat). The socket is connected to HOST:PORT, so the kernel delivers
  datagrams from that address only; until the vehicle is up, its ICMP port-unreachable replies are counted
  (``unreachable``) and the link stays open.
- ``udpin:HOST:PORT`` (or ``udp:``) listen there; the link locks onto the source of the first datagram holding an
  autopilot's HEARTBEAT and answers there; datagrams from any other source are dropped unparsed
  (``foreign_source``). :meth:`MavLink.close` then :meth:`MavLink.open`, or :meth:`MavLink.release_source`,
  releases the lock (a restarted SITL's ``udpclient`` speaks from a new port).
- ``tcp:HOST:PORT`` connect to a TCP server (ArduPilot SITL's 5760).

A MAVLink frame never spans UDP datagrams, so each datagram is parsed on its own: a truncated or garbage datagram
cannot swallow the next valid one. A TCP stream keeps its partial frame across segments, as it must.

Signing (``signing_key``): outgoing frames are signed; incoming unsigned or forged frames are refused. The
signature is checked *before* the stream's timestamp advances (pymavlink 2.4's ``check_signature`` stores the
timestamp first, so one forged frame with a timestamp near 2^48 would lock out every later genuine one).
Nothing the vehicle side sends can raise out of here: what cannot be used is counted in :attr:`MavLink.counters`.
"""

from __future__ import annotations

import asyncio
import ipaddress
import logging
import socket
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .ratelimit import LogLimiter
from .receive import fit_receive_size
from .signing import GuardedCodec, StreamGuard, mavlink_timestamp_now

__all__ = ["LinkAddress", "LinkError", "MavLink", "parse_address", "parse_udp_endpoint", "read_signing_key",
           "signing_key_option",
           "mavlink_timestamp_now"]

log = logging.getLogger(__name__)

_AUTOPILOT_COMPONENT = mavlink.MAV_COMP_ID_AUTOPILOT1
RECEIVE_BUFFER_BYTES = 4 * 1024 * 1024  # a UDP link's socket buffer (see _grow_receive_buffer)


class LinkError(ValueError):
    """An address or key that cannot be used, and why."""


@dataclass(frozen=True)
class LinkAddress:
    kind: str  # "udpout", "udpin" or "tcp"
    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.kind}:{self.host}:{self.port}"


def parse_address(text: str) -> LinkAddress:
    """``udpout:HOST:PORT``, ``udpin:HOST:PORT`` (``udp:`` too) or ``tcp:HOST:PORT``."""
    kind, sep, rest = text.partition(":")
    kind = {"udp": "udpin"}.get(kind, kind)
    host, sep2, port = rest.rpartition(":")
    if not sep or not sep2 or kind not in ("udpout", "udpin", "tcp") or not port.isdigit() \
            or not 0 < int(port) < 65536:
        raise LinkError(f"{text!r} is not a MAVLink address; use udpout:HOST:PORT, udpin:HOST:PORT or tcp:HOST:PORT")
    return LinkAddress(kind, host or ("0.0.0.0" if kind == "udpin" else "127.0.0.1"), int(port))


def parse_udp_endpoint(text: str) -> tuple[str, int]:
    """``(host, port)`` of a ground station's address as every tool takes it: ``udp:HOST:PORT`` (``udpout:`` and a
    bare ``HOST:PORT`` too; no host: 127.0.0.1)."""
    host, sep, port = text.removeprefix("udp:").removeprefix("udpout:").rpartition(":")
    if not sep or not port.isdigit() or not 0 < int(port) < 65536:
        raise LinkError(f"{text!r} is not udp:HOST:PORT (e.g. udp:127.0.0.1:14550 for QGroundControl)")
    return host or "127.0.0.1", int(port)


def read_signing_key(path: Any) -> bytes:
    """A 32-byte MAVLink 2 signing key from a file: 32 raw bytes exactly as stored (whitespace bytes are key bytes
    too), or 64 hex digits (whitespace around or between them allowed). The one reader of every tool."""
    raw = open(path, "rb").read()
    if len(raw) == 32:
        return raw
    try:
        key = bytes.fromhex(raw.decode("ascii").strip())
    except (UnicodeDecodeError, ValueError):
        key = b""
    if len(key) != 32:
        raise LinkError(f"signing key in {path} must be 32 raw bytes or 64 hex digits, got {len(raw)} bytes that "
                        "are neither")
    return key


def signing_key_option(path: Any, option: str = "--signing-key") -> bytes | None:
    """The key of a command line's ``--signing-key FILE`` (None without one); a :class:`LinkError` naming the
    option if the file cannot be read or holds no key."""
    if path is None:
        return None
    try:
        return read_signing_key(path)
    except OSError as exc:
        raise LinkError(f"{option} {path}: {exc.strerror or exc}") from None
    except LinkError as exc:
        raise LinkError(f"{option}: {exc}") from None


class MavLink:
    """One MAVLink connection to a vehicle; every decoded message goes to ``on_message(msg, rx_ns)``.

    ``rx_ns`` is ``time.perf_counter_ns()`` when the datagram holding the message arrived (the agent measures its
    decision latency from it). ``send`` packs and writes at once and returns the ``perf_counter_ns`` after the write.
    """

    def __init__(self, address: LinkAddress | str, on_message: Callable[[Any, int], None], *,
                 source_system: int = 255, source_component: int = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER,
                 signing_key: bytes | None = None, link_id: int = 0):
        self.address = parse_address(address) if isinstance(address, str) else address
        self.on_message = on_message
        self.counters: Counter[str] = Counter()
        self.signing_key = signing_key
        self.mav = self._codec(source_system, source_component)
        if signing_key is not None:
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = link_id
        # Message ids worth decoding (None: all). A datagram holding exactly one MAVLink 2 frame of another id is
        # dropped from its header alone: vehicles stream far more than an agent reads.
        self.wanted: set[int] | None = None
        self._transport: asyncio.BaseTransport | None = None
        # The only address datagrams are taken from: udpout's peer (the kernel filters too), udpin's locked source.
        self._source: tuple[str, int] | None = None
        self._log = LogLimiter(log)  # a flood of bad input costs a few lines; the counters keep the count

    def _codec(self, source_system: int, source_component: int) -> mavlink.MAVLink:
        """A codec: it signs what it sends, and (as a parser) checks signatures with a fresh :class:`StreamGuard`."""
        if self.signing_key is None:
            codec = mavlink.MAVLink(None, srcSystem=source_system, srcComponent=source_component)
        else:
            codec = GuardedCodec(StreamGuard(self.signing_key), source_system, source_component)
            codec.signing.timestamp = mavlink_timestamp_now()
        codec.robust_parsing = True
        return codec

    def set_source(self, system: int, component: int) -> None:
        """Our identity on the link (an onboard computer takes its vehicle's system id once it knows it)."""
        self.mav.srcSystem, self.mav.srcComponent = system, component

    @property
    def is_open(self) -> bool:
        return self._transport is not None and not self._transport.is_closing()

    # -- lifecycle -------------------------------------------------------------------------------------------
    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        # A transport closed just before releases its socket on the loop's next turn: let it, so that a udpin
        # address can be bound again at once.
        await asyncio.sleep(0)
        a = self.address
        self._parser = self._codec(self.mav.srcSystem, self.mav.srcComponent)  # fresh replay state per connection
        if a.kind == "tcp":
            self._transport, _ = await loop.create_connection(lambda: _StreamProtocol(self), a.host, a.port)
        elif a.kind == "udpout":
            # Connected: the kernel drops datagrams from any other address, so a local process cannot inject
            # telemetry into the agent's port. A loopback peer gets a loopback-only local address as well.
            self._transport, _ = await loop.create_datagram_endpoint(
                lambda: _DatagramProtocol(self), remote_addr=(a.host, a.port), family=socket.AF_INET,
                local_addr=("127.0.0.1", 0) if _is_loopback(a.host) else None)
            self._source = self._transport.get_extra_info("peername")  # as recvfrom reports it (0.0.0.0 is 127.0.0.1)
        else:
            self._source = None
            self._transport, _ = await loop.create_datagram_endpoint(lambda: _DatagramProtocol(self),
                                                                     local_addr=(a.host, a.port))
        fit_receive_size(self._transport)
        if a.kind != "tcp":
            _grow_receive_buffer(self._transport.get_extra_info("socket"))

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
        self._transport = None
        self._source = None

    @property
    def source(self) -> tuple[str, int] | None:
        """The address telemetry is taken from: udpout's peer, udpin's locked source (None: not locked yet)."""
        return self._source

    def release_source(self) -> None:
        """udpin: forget the locked source, so that the next autopilot heard takes it (after a silence: a vehicle
        restarted behind a new source port). A no-op on other links, whose peer is fixed."""
        if self.address.kind == "udpin" and self._source is not None:
            self.counters["source_released"] += 1
            self._source = None

    # -- receiving -------------------------------------------------------------------------------------------
    def _datagram(self, data: bytes, addr: tuple[str, int], rx_ns: int) -> None:
        self.counters["datagrams"] += 1
        if self._source is not None and addr != self._source:
            self._foreign(addr)  # before parsing: nobody else's frames cost a decode or reach the handler
            return
        locking = self._source is None and self.address.kind == "udpin"
        # While unlocked a HEARTBEAT is decoded whatever is wanted: it is what takes the lock.
        frames, rest = _split_frames(data, self.wanted, locking)
        if not frames and not rest:
            if self.wanted is not None:
                self.counters["skipped"] += 1  # a stream for other clients (ATTITUDE, VFR_HUD, ...): not decoded
            return
        messages = self._decode_frames(frames)
        if messages is None:
            return
        if rest:  # not whole MAVLink 2 frames: the byte parser sorts it out (and counts it); a frame never spans
            parser = self._parser  # datagrams, so it starts empty
            parser.buf, parser.buf_index = bytearray(), 0
            more = self._parse_buffer(rest)
            if more is None:
                return
            messages += more
        self._deliver(messages, rx_ns, addr if locking else None)

    def _decode_frames(self, frames: list[bytearray]) -> list[Any] | None:
        """The messages of whole MAVLink 2 frames, decoded one by one with the codec's ``decode`` (what its byte
        parser calls per frame, without feeding it byte by byte); a frame it refuses becomes BAD_DATA as the
        parser makes it. None (counted) if the codec raised anything else: the datagram is dropped."""
        parser, messages = self._parser, []
        try:
            for frame in frames:
                if frame[2] & ~mavlink.MAVLINK_IFLAG_SIGNED:  # as the parser refuses it, before decoding
                    messages.append(mavlink.MAVLink_bad_data(frame, f"invalid incompat_flags 0x{frame[2]:x}"))
                    continue
                try:
                    messages.append(parser.decode(frame))
                except mavlink.MAVError as reason:
                    messages.append(mavlink.MAVLink_bad_data(frame, reason.message))
        except Exception:  # pymavlink raises on some corrupt input even in robust mode
            self.counters["malformed"] += 1
            return None
        return messages

    def _foreign(self, addr: tuple[str, int]) -> None:
        n = self.counters["foreign_source"] = self.counters["foreign_source"] + 1
        self._log.warning("foreign", "%s: dropped %d datagram(s) from sources other than %s:%d (latest from %s:%d)",
                          self.address, n, *self._source, *addr)

    def _stream(self, data: bytes, rx_ns: int) -> None:
        self.counters["segments"] += 1
        messages = self._parse_buffer(data)
        if messages is not None:
            self._deliver(messages, rx_ns)

    def _parse_buffer(self, data: bytes) -> list[Any] | None:
        """The messages the codec's byte parser completes with ``data``; None (counted, the parser emptied) if it
        raised."""
        try:
            return self._parser.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some corrupt input even in robust mode
            self.counters["malformed"] += 1
            self._parser.buf, self._parser.buf_index = bytearray(), 0
            return None

    def _deliver(self, messages: list[Any], rx_ns: int, lock_from: tuple[str, int] | None = None) -> int:
        used = 0
        for msg in messages:
            kind = msg.get_type()
            if kind == "BAD_DATA":
                reason = str(getattr(msg, "reason", "")).lower()
                self.counters["refused_signature" if "signature" in reason else "malformed"] += 1
                continue
            if kind.startswith("UNKNOWN"):
                self.counters["unknown"] += 1
                continue
            # Locked on an autopilot's HEARTBEAT only (component 1, an autopilot type), before it is handled: that
            # is what both owners (the agent's Vehicle, the payload's Autopilot) take as their vehicle, and they
            # ignore everything until they have it. Locking on any frame would let a ground station's or a stray
            # sender's first datagram deafen the link to the vehicle until it is reopened.
            if lock_from is not None and kind == "HEARTBEAT" and msg.get_srcComponent() == _AUTOPILOT_COMPONENT \
                    and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID:
                self._source, lock_from = lock_from, None
                self.counters["source_locks"] += 1
                log.info("%s: vehicle heard from %s:%d; other sources are dropped", self.address, *self._source)
            self.counters["messages"] += 1
            used += 1
            try:
                self.on_message(msg, rx_ns)
            except Exception:  # the agent's handler must never take the link down
                self.counters["handler_errors"] += 1
                self._log.log(logging.ERROR, "handler", "%s: error handling %s (%d so far)", self.address, kind,
                              self.counters["handler_errors"], exc_info=True)
        return used

    def _error(self, exc: Exception) -> None:
        # ICMP port unreachable on the connected udpout socket: the vehicle is not up (yet, or again). Our next
        # heartbeat gets through once it is, so this is counted, not fatal.
        self.counters["unreachable" if isinstance(exc, ConnectionRefusedError) else "socket_errors"] += 1

    # -- sending ---------------------------------------------------------------------------------------------
    def send(self, msg: Any) -> int:
        """Pack ``msg`` (a ``MAVLink_*_message``) and write it; returns ``perf_counter_ns`` after the write."""
        t = self._transport
        if t is None or t.is_closing():
            self.counters["send_dropped"] += 1
            return time.perf_counter_ns()
        if self.signing_key is not None:
            self.mav.signing.timestamp = max(self.mav.signing.timestamp, mavlink_timestamp_now())
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        try:
            kind = self.address.kind
            if kind == "udpout":
                t.sendto(buf)  # type: ignore[attr-defined]  # connected: no address (asyncio refuses another)
            elif kind == "udpin":
                if self._source is None:
                    self.counters["send_dropped"] += 1  # udpin: no vehicle heard yet
                else:
                    t.sendto(buf, self._source)  # type: ignore[attr-defined]
            else:
                t.write(buf)  # type: ignore[attr-defined]
        except OSError as exc:
            self._error(exc)
        self.counters["sent"] += 1
        return time.perf_counter_ns()


def _is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


def _grow_receive_buffer(sock: socket.socket | None) -> None:
    """A receive buffer of RECEIVE_BUFFER_BYTES (the kernel caps it at net.core.rmem_max): a vehicle streams
    hundreds of datagrams a second at a speed-up, and the default ~200 kB (about 250 datagrams of kernel
    bookkeeping) overflows when the agent is held up for half a second: a world step's SERVED would be lost."""
    if sock is None:
        return
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)
    except OSError:
        pass  # best effort: the default still works on an idle machine


def _split_frames(data: bytes, wanted: set[int | None] | None, heartbeat: bool) -> tuple[list[bytearray], bytes]:
    """``(frames, rest)``: the whole MAVLink 2 frames of ``data`` whose message id is ``wanted`` (all if ``wanted``
    is None; HEARTBEATs too if ``heartbeat``), in order, and from where ``data`` stops being whole MAVLink 2 frames,
    the rest as it is if ``wanted`` is None or holds ``None`` (the parser sorts it out and counts it), else b"".

    A vehicle packs a tick's stream into one datagram (ArduPilot's UDP ports, uav-sim): only the frames the owner
    reads are decoded, the rest (another client's ATTITUDE, VFR_HUD, ...) cost a slice, not a decode."""
    end, i = len(data), 0
    frames: list[bytearray] = []
    buf = None  # a bytearray copy of data, made once a frame is kept (the codec's decode appends to its slices)
    while i < end:
        size = data[i + 1] + 12 + (13 if data[i + 2] & 0x01 else 0) if end - i >= 12 else 0
        if data[i] != 0xFD or not size or i + size > end:
            return frames, data[i:] if wanted is None or None in wanted else b""
        msg_id = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
        if wanted is None or msg_id in wanted or (heartbeat and msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT):
            buf = bytearray(data) if buf is None else buf
            frames.append(buf if size == end else buf[i:i + size])  # one frame, the common case: no slice
        i += size
    return frames, b""


class _DatagramProtocol(asyncio.DatagramProtocol):
    def __init__(self, link: MavLink):
        self.link = link

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.link._datagram(data, addr, time.perf_counter_ns())

    def error_received(self, exc: Exception) -> None:  # ICMP port unreachable while the vehicle is down
        self.link._error(exc)


class _StreamProtocol(asyncio.Protocol):
    def __init__(self, link: MavLink):
        self.link = link

    def data_received(self, data: bytes) -> None:
        self.link._stream(data, time.perf_counter_ns())

    def connection_lost(self, exc: Exception | None) -> None:
        self.link.counters["disconnects"] += 1
        self.link._transport = None
