"""The shared bus key, read from a file: raw bytes, or hex digits (whitespace around them is ignored)."""

from __future__ import annotations

import os
import re

from .message import MIN_KEY_BYTES

_MAX_FILE_BYTES = 8192  # a key is tens of bytes; a big file is the wrong file
_HEX_TEXT = re.compile(rb"\s*([0-9a-fA-F]+)\s*")


def read_bus_key(path: str | os.PathLike) -> bytes:
    """The key in ``path``: hex-decoded if the file holds only hex digits, else its raw bytes; at least 16 bytes."""
    try:
        with open(path, "rb") as f:
            data = f.read(_MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ValueError(f"cannot read bus key file {os.fspath(path)!r}: {exc.strerror}") from None
    if len(data) > _MAX_FILE_BYTES:
        raise ValueError(f"bus key file {os.fspath(path)!r} is over {_MAX_FILE_BYTES} bytes: is it the right file?")
    hex_match = _HEX_TEXT.fullmatch(data)
    if hex_match:
        digits = hex_match.group(1)
        if len(digits) % 2:
            raise ValueError(f"bus key file {os.fspath(path)!r} looks like hex but has an odd number of digits "
                             f"({len(digits)})")
        key = bytes.fromhex(digits.decode("ascii"))
    else:
        key = data
    if len(key) < MIN_KEY_BYTES:
        raise ValueError(f"bus key file {os.fspath(path)!r} holds a {len(key)}-byte key; at least {MIN_KEY_BYTES} "
                         f"bytes are needed (raw bytes, or {2 * MIN_KEY_BYTES}+ hex digits), e.g. "
                         f"`python -c \"import os; print(os.urandom(32).hex())\" > {os.fspath(path)}`")
    return key
