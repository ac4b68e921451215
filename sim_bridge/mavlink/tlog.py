"""A vehicle's MAVLink stream as a telemetry log (``uav-sim --tlog-dir DIR``: ``DIR/vehicle-J.tlog``).

pymavlink's tlog format, which ``mavlogdump.py``, MAVExplorer and ``mavutil.mavlink_connection(FILE)`` read: each
MAVLink packet as sent or received, preceded by its time as an 8-byte big-endian count of microseconds since the
Unix epoch (wall time, as MAVProxy stamps its own tlogs). A vehicle logs every packet it sends (once, however many
clients it goes to) and every packet it accepts (addressed to it, signature checked), in the order it handles them.

The writes happen at every physics tick for every vehicle, so they are buffered (``buffer_bytes``) and reach the
file when the buffer fills, at :meth:`Tlog.flush` (the fleet flushes about once a second of wall time) and at
:meth:`Tlog.close`.
"""

from __future__ import annotations

import struct
import time
from pathlib import Path

__all__ = ["Tlog", "tlog_name"]

_STAMP = struct.Struct(">Q")


def tlog_name(sysid: int) -> str:
    return f"vehicle-{sysid}.tlog"


class Tlog:
    def __init__(self, path: str | Path, buffer_bytes: int = 1 << 16):
        self.path = Path(path)
        self._file = self.path.open("wb", buffering=buffer_bytes)
        self.packets = 0

    def write(self, packet: bytes | bytearray) -> None:
        self._file.write(_STAMP.pack(int(time.time() * 1e6)) + packet)
        self.packets += 1

    def flush(self) -> None:
        self._file.flush()

    def close(self) -> None:
        self._file.close()
