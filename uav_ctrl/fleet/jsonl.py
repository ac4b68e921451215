"""JSON-lines files that other processes write: follow them while they grow, or read them whole afterwards; and
the JSON documents they rewrite (an agent's summary), read as they may be caught.

The simulator's record and the agents' decision logs are appended to by their own processes; a reader may see the
last line half-written, so :class:`JsonlTail` hands out complete lines only and keeps the rest for the next read.
Lines that are not JSON objects are counted, never raised: a log is evidence, not input to trust.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, BinaryIO

__all__ = ["JsonlTail", "read_json", "read_jsonl"]


def _parse(line: bytes) -> dict[str, Any] | None:
    try:
        obj = json.loads(line)
    except ValueError:  # includes UnicodeDecodeError
        return None
    return obj if isinstance(obj, dict) else None


class JsonlTail:
    """Follow a JSON-lines file from its start; :meth:`read` returns the objects of the lines completed since."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.bad_lines = 0
        self._fh: BinaryIO | None = None
        self._partial = b""

    def read(self) -> list[dict[str, Any]]:
        if self._fh is None:
            try:
                self._fh = self.path.open("rb")
            except FileNotFoundError:
                return []  # not written yet
        data = self._fh.read()
        if not data:
            return []
        lines = (self._partial + data).split(b"\n")
        self._partial = lines.pop()
        out = []
        for line in lines:
            if not line.strip():
                continue
            obj = _parse(line)
            if obj is None:
                self.bad_lines += 1
            else:
                out.append(obj)
        return out

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None


def read_jsonl(path: str | Path) -> tuple[list[dict[str, Any]], int]:
    """Every object in a finished JSON-lines file and the number of unreadable lines (``[]`` if it is absent).

    A last line cut short by a killed writer is one of the unreadable lines.
    """
    try:
        raw = Path(path).read_bytes()
    except FileNotFoundError:
        return [], 0
    rows, bad = [], 0
    for line in raw.split(b"\n"):
        if not line.strip():
            continue
        obj = _parse(line)
        if obj is None:
            bad += 1
        else:
            rows.append(obj)
    return rows, bad


def read_json(path: Path) -> dict[str, Any] | None:
    """The JSON object in ``path``, or None when it is absent, caught half-written or not an object."""
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None  # absent, or caught half-written: the next read will do
    return data if isinstance(data, dict) else None
