"""MAVFTP on a simulated vehicle, answered as ArduPilot's GCS_FTP answers it: the packed parameter file, read only.

Every request gets its reply to its sender (system and component): sequence number + 1, the request's session byte
(payload[2]: MAVProxy and pymavlink's MAVFTP route replies by it), the request's opcode as ``req_opcode``, and ACK
(128) or NAK (129) with the error code in ``data[0]`` (and the errno in ``data[1]`` for FailErrno, two bytes then).

Files. ``@PARAM/param.pck`` is ArduPilot's packed parameter list, the download MAVProxy and QGroundControl use at
connect (``?start=N&count=C`` a slice, ``?withdefaults=1`` the defaults too). Header ``<HHH``: magic 0x671b (0x671c
with defaults), the parameters in the file, the parameters in all. Then per parameter: a byte of type (ArduPilot's:
INT8 1, INT16 2, INT32 3, FLOAT 4) with flags in the high nibble (bit 0: a default follows the value), a byte of
the name bytes shared with the previous name (low nibble, at most 15) and the name bytes that follow minus one (high
nibble), those bytes, the value, little-endian (then the default). Zero bytes before an entry are padding: the
file is packed for the read size of the handle's first read (every later read must have that size, as ArduPilot
requires), and a value is padded into one read block so that a block fetched again cannot split it. The file is
packed at the first read, so a download is one snapshot of the table. The open's ACK carries the size of the file
packed for full (239-byte) reads. A listing of ``/`` shows ``@PARAM``, one of ``@PARAM`` shows ``param.pck``.
Anything else is not found; writes are refused (read-only file system: uploads of ``param.pck`` too).

Opcodes: None (ACK), TerminateSession, ResetSessions (every session of the sender), ListDirectory, OpenFileRO,
ReadFile, BurstReadFile (packets until a short one, then a NAK EndOfFile, as ArduPilot); the writing ones NAK
FailErrno EROFS (WriteFile FileNotFound: nothing is open for writing); CalcFileCRC32 and the rest NAK Fail.

Sessions, as GCS_FTP keeps them: at most five, each the sender's (system, component) and session byte; a request of
a new session takes the one idle longest, or is refused NoSessionsAvailable while every one was active in the last
3 s of wall time; a session idle for 20 s is closed. A request repeated with the sequence number of the last one
gets the same reply again (the client's retry of a lost reply).
"""

from __future__ import annotations

import errno
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .params import ParamTable

__all__ = ["FtpServer", "PackedParams", "pack_params", "PARAM_FILE", "Op", "Err"]

DATA_LEN = 239  # payload bytes after the 12-byte header
_HEADER = struct.Struct("<HBBBBBxI")  # seq, session, opcode, size, req_opcode, burst_complete, (pad), offset
PARAM_DIR, PARAM_NAME = "@PARAM", "param.pck"
PARAM_FILE = f"{PARAM_DIR}/{PARAM_NAME}"
MAGIC, MAGIC_WITH_DEFAULTS = 0x671B, 0x671C
BURST_PACKETS = 2000  # ArduPilot's packets per burst at most
MAX_SESSIONS = 5
SESSION_BUSY_S = 3.0  # a session active this recently is not taken over
SESSION_KILL_S = 20.0  # a session idle this long is closed


class Op:
    NONE, TERMINATE_SESSION, RESET_SESSIONS, LIST_DIRECTORY, OPEN_FILE_RO, READ_FILE = 0, 1, 2, 3, 4, 5
    CREATE_FILE, WRITE_FILE, REMOVE_FILE, CREATE_DIRECTORY, REMOVE_DIRECTORY, OPEN_FILE_WO = 6, 7, 8, 9, 10, 11
    TRUNCATE_FILE, RENAME, CALC_FILE_CRC32, BURST_READ_FILE = 12, 13, 14, 15
    ACK, NAK = 128, 129


class Err:
    FAIL, FAIL_ERRNO, INVALID_DATA_SIZE, INVALID_SESSION, NO_SESSIONS_AVAILABLE, EOF = 1, 2, 3, 4, 5, 6
    UNKNOWN_COMMAND, FILE_EXISTS, FILE_PROTECTED, FILE_NOT_FOUND = 7, 8, 9, 10


_WRITING = {Op.CREATE_FILE, Op.REMOVE_FILE, Op.CREATE_DIRECTORY, Op.REMOVE_DIRECTORY, Op.OPEN_FILE_WO, Op.RENAME}
# MAV_PARAM_TYPE -> ArduPilot's AP_Param type number and the value's struct format
_AP_TYPES = {mavlink.MAV_PARAM_TYPE_INT8: (1, "<b"), mavlink.MAV_PARAM_TYPE_INT16: (2, "<h"),
             mavlink.MAV_PARAM_TYPE_INT32: (3, "<i"), mavlink.MAV_PARAM_TYPE_REAL32: (4, "<f")}


# -- the packed parameter file ---------------------------------------------------------------------------------
def _value_bytes(fmt: str, value: float) -> bytes:
    return struct.pack(fmt, value if fmt == "<f" else int(round(value)))


def pack_params(table: ParamTable, read_size: int = DATA_LEN, *, start: int = 0, count: int = 0,
                with_defaults: bool = False) -> bytes:
    """``@PARAM/param.pck`` of ``table`` for reads of ``read_size`` bytes (``count`` 0: to the end)."""
    names = list(table.params)
    chosen = names[start:start + count] if count else names[start:]
    out = bytearray(struct.pack("<HHH", MAGIC_WITH_DEFAULTS if with_defaults else MAGIC, len(chosen), len(names)))
    last = b""
    for name in chosen:
        p = table.params[name]
        ap_type, fmt = _AP_TYPES[p.type]
        raw = name.encode("ascii")
        common = 0
        while common < min(len(raw) - 1, len(last), 15) and raw[common] == last[common]:
            common += 1
        suffix = raw[common:]  # 1..16 bytes: the name is at most 16
        has_default = with_defaults and p.value != p.default
        value = _value_bytes(fmt, p.value) + (_value_bytes(fmt, p.default) if has_default else b"")
        value_at = len(out) + 2 + len(suffix)
        block_end = (value_at // read_size + 1) * read_size
        if len(value) <= read_size and value_at + len(value) > block_end:
            out += bytes(block_end - value_at)  # pad: the value starts the next block
        out += bytes([ap_type | (int(has_default) << 4), common | ((len(suffix) - 1) << 4)]) + suffix + value
        last = raw
    return bytes(out)


@dataclass
class PackedParams:
    """One open ``@PARAM/param.pck``: packed at its first read, for that read's size."""

    table: ParamTable
    start: int = 0
    count: int = 0
    with_defaults: bool = False
    read_size: int | None = None
    data: bytes = b""

    @classmethod
    def open(cls, table: ParamTable, query: str) -> PackedParams:
        """The file for ``query`` (``start=N&count=C&withdefaults=0|1``); ValueError for a bad one."""
        f = cls(table)
        for item in filter(None, query.split("&")):
            key, _, text = item.partition("=")
            if key not in ("start", "count", "withdefaults") or not text.isdigit():
                raise ValueError(item)
            value = int(text)
            if (key == "withdefaults" and value > 1) or value >= 0xFFFF:
                raise ValueError(item)
            if key == "withdefaults":
                f.with_defaults = value == 1
            else:
                setattr(f, key, value)
        if f.start >= len(table):
            raise ValueError(f"start={f.start}")
        return f

    def size_estimate(self) -> int:
        return len(pack_params(self.table, DATA_LEN, start=self.start, count=self.count,
                               with_defaults=self.with_defaults))

    def read(self, offset: int, size: int) -> bytes | None:
        """``size`` bytes at ``offset`` (fewer at the end, none past it); None for a read of another size."""
        if self.read_size is None:
            self.read_size = size
            self.data = pack_params(self.table, size, start=self.start, count=self.count,
                                    with_defaults=self.with_defaults)
        if size != self.read_size:
            return None
        return self.data[offset:offset + size]


# -- the protocol ----------------------------------------------------------------------------------------------
@dataclass
class Request:
    seq: int
    session: int
    opcode: int
    size: int
    req_opcode: int
    burst_complete: int
    offset: int
    data: bytes

    @classmethod
    def parse(cls, payload: Any) -> Request:
        raw = bytes(payload)[:_HEADER.size + DATA_LEN].ljust(_HEADER.size + DATA_LEN, b"\0")
        return cls(*_HEADER.unpack_from(raw), raw[_HEADER.size:])

    def path(self) -> str | None:
        """The NUL-terminated name in ``data``, or None when ``size`` does not match it (as ArduPilot checks)."""
        name = self.data[:DATA_LEN].split(b"\0", 1)[0]
        if self.size == 0 or not (len(name) == self.size or len(name) + 1 == self.size):
            return None
        return name.decode("ascii", "replace")


@dataclass
class Reply:
    seq: int
    session: int
    req_opcode: int
    opcode: int = Op.ACK
    size: int = 0
    burst_complete: bool = False
    offset: int = 0
    data: bytes = b""

    def nak(self, error: int, errno_value: int | None = None) -> Reply:
        self.opcode = Op.NAK
        self.data = bytes([error]) if errno_value is None else bytes([error, errno_value & 0xFF])
        self.size = len(self.data)
        return self

    def payload(self) -> list[int]:
        head = _HEADER.pack(self.seq & 0xFFFF, self.session, self.opcode, self.size, self.req_opcode,
                            int(self.burst_complete), self.offset & 0xFFFFFFFF)
        return list(head + self.data[:DATA_LEN].ljust(DATA_LEN, b"\0"))


@dataclass
class Session:
    key: tuple[int, int, int]  # (system, component, session byte) of the client
    last_active_s: float = 0.0  # 0: idle (closed, or terminated)
    file: PackedParams | None = None
    last_reply: Reply | None = None

    def close(self) -> None:
        self.file = None
        self.last_active_s = 0.0


@dataclass
class FtpServer:
    """The MAVFTP server of one vehicle over its parameter table; :meth:`handle` returns the replies."""

    params: ParamTable
    clock: Callable[[], float] = time.monotonic  # wall time: sessions are the link's, not the vehicle clock's
    sessions: list[Session] = field(default_factory=list)

    def handle(self, msg: Any, mav: mavlink.MAVLink) -> list[Any]:
        sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
        request = Request.parse(msg.payload)
        now = self.clock()
        for s in self.sessions:
            if s.last_active_s and now - s.last_active_s > SESSION_KILL_S:
                s.close()
        replies = self._replies(request, sysid, compid, now)
        return [mav.file_transfer_protocol_encode(0, sysid, compid, r.payload()) for r in replies]

    def _replies(self, request: Request, sysid: int, compid: int, now: float) -> list[Reply]:
        reply = Reply(request.seq + 1, request.session, request.opcode)
        if request.opcode in (Op.ACK, Op.NAK):
            return []  # not a request: eaten, as ArduPilot does
        if request.opcode == Op.RESET_SESSIONS:
            for s in self.sessions:
                if s.key[:2] == (sysid, compid):
                    s.close()
            return [reply]
        session = self._session((sysid, compid, request.session), now)
        if session is None:
            return [reply.nak(Err.NO_SESSIONS_AVAILABLE)]
        last = session.last_reply
        if last is not None and last.seq == reply.seq and last.req_opcode == request.opcode:
            session.last_active_s = now
            return [last]  # a retry of a request whose reply was lost
        replies = self._dispatch(session, request, reply, now)
        session.last_reply = replies[-1]
        session.last_active_s = 0.0 if request.opcode == Op.TERMINATE_SESSION else now
        return replies

    def _session(self, key: tuple[int, int, int], now: float) -> Session | None:
        for s in self.sessions:
            if s.key == key:
                return s
        if len(self.sessions) < MAX_SESSIONS:
            self.sessions.append(Session(key))
            return self.sessions[-1]
        oldest = min(self.sessions, key=lambda s: s.last_active_s)
        if oldest.last_active_s and now - oldest.last_active_s < SESSION_BUSY_S:
            return None
        oldest.close()
        oldest.key, oldest.last_reply = key, None
        return oldest

    def _dispatch(self, s: Session, request: Request, reply: Reply, now: float) -> list[Reply]:
        op = request.opcode
        if request.size > DATA_LEN:
            return [reply.nak(Err.INVALID_DATA_SIZE)]
        if op == Op.NONE:
            return [reply]
        if op == Op.TERMINATE_SESSION:
            s.close()
            return [reply]
        if op == Op.LIST_DIRECTORY:
            return [self._list(request, reply)]
        if op == Op.OPEN_FILE_RO:
            return [self._open(s, request, reply, now)]
        if op == Op.READ_FILE:
            return [self._read(s, request, reply)]
        if op == Op.BURST_READ_FILE:
            return self._burst(s, request, reply)
        if op == Op.WRITE_FILE:
            return [reply.nak(Err.FILE_NOT_FOUND)]
        if op in _WRITING:
            return [reply.nak(Err.FAIL_ERRNO, errno.EROFS)]
        return [reply.nak(Err.FAIL)]  # CalcFileCRC32, TruncateFile and opcodes this server does not know

    def _list(self, request: Request, reply: Reply) -> Reply:
        reply.offset = request.offset
        path = request.path()
        if path is None:
            return reply.nak(Err.INVALID_DATA_SIZE)
        path = path.rstrip("/") if len(path) > 1 else path
        if path in ("", "/"):
            entries = [f"D{PARAM_DIR}"]
        elif path == PARAM_DIR:
            entries = [f"F{PARAM_NAME}\t{PackedParams(self.params).size_estimate()}"]
        else:
            return reply.nak(Err.FILE_NOT_FOUND)
        data = bytearray()
        for entry in entries[request.offset:]:
            encoded = entry.encode("ascii") + b"\0"
            if len(data) + len(encoded) >= DATA_LEN:
                break
            data += encoded
        if not data:
            return reply.nak(Err.EOF)
        reply.data, reply.size = bytes(data), len(data)
        return reply

    def _open(self, s: Session, request: Request, reply: Reply, now: float) -> Reply:
        if s.file is not None and now - s.last_active_s > SESSION_BUSY_S:
            s.file = None  # the client gave up on the open's reply: a new open may start over
        if s.file is not None:
            return reply.nak(Err.FAIL)
        path = request.path()
        if path is None:
            return reply.nak(Err.INVALID_DATA_SIZE)
        name, _, query = path.partition("?")
        if name.lstrip("/") != PARAM_FILE:
            return reply.nak(Err.FILE_NOT_FOUND)
        try:
            s.file = PackedParams.open(self.params, query)
        except ValueError:
            return reply.nak(Err.FAIL_ERRNO, errno.EINVAL)
        reply.data, reply.size = struct.pack("<I", s.file.size_estimate()), 4
        return reply

    def _read(self, s: Session, request: Request, reply: Reply) -> Reply:
        if s.file is None:
            return reply.nak(Err.FILE_NOT_FOUND)
        data = s.file.read(request.offset, min(DATA_LEN, request.size))
        if data is None:
            return reply.nak(Err.FAIL_ERRNO, errno.EINVAL)
        if not data:
            return reply.nak(Err.EOF)
        reply.offset, reply.data, reply.size = request.offset, data, len(data)
        return reply

    def _burst(self, s: Session, request: Request, reply: Reply) -> list[Reply]:
        if s.file is None:
            return [reply.nak(Err.FILE_NOT_FOUND)]
        block = min(request.size or DATA_LEN, DATA_LEN)
        out: list[Reply] = []
        offset, seq = request.offset, reply.seq
        for i in range(BURST_PACKETS):
            data = s.file.read(offset, block)
            packet = Reply(seq, reply.session, reply.req_opcode, offset=offset)
            if data is None:
                out.append(packet.nak(Err.FAIL_ERRNO, errno.EINVAL))
                break
            if not data:
                out.append(packet.nak(Err.EOF))  # after the short packet, or at an offset past the end
                break
            packet.data, packet.size = data, len(data)
            packet.burst_complete = len(data) < block or i == BURST_PACKETS - 1
            out.append(packet)
            offset, seq = offset + len(data), seq + 1
        return out
