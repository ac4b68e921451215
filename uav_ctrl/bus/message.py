"""The neighbour message: what each agent tells the others once per decision step, and its wire format.

Wire format (version 1): compact UTF-8 JSON with fixed keys, e.g.
``{"v":1,"sysid":3,"seq":7,"boot":"9f0c...","t_s":12.5,"pos_m":[100.0,250.0,60.0],"served":12}``.
With a key, ``#`` and the 64 lowercase hex digits of HMAC-SHA256(key, json) follow the JSON. A JSON object ends
with ``}``, so the two forms cannot be confused. A receiver without a key ignores a signature it cannot check (it
accepts unsigned messages anyway); a receiver with a key refuses unsigned and wrongly signed messages.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import math
import operator
import os
import re
from dataclasses import dataclass

BUS_VERSION = 1
MAX_MESSAGE_BYTES = 512  # larger datagrams/payloads are dropped ("oversized")
MIN_KEY_BYTES = 16

REASONS = frozenset({"oversized", "malformed", "version", "unsigned", "forged"})
_FIELDS = ("v", "sysid", "seq", "boot", "t_s", "pos_m", "served")
_SIG_SEP = b"#"
_SIG_HEX_LEN = 2 * hashlib.sha256().digest_size
_BOOT_RE = re.compile(r"[0-9a-f]{16}")
_HEX_RE = re.compile(rb"[0-9a-f]+")
_MAX_SEQ = 2**63 - 1
_MAX_SERVED = 2**31 - 1


class BusMessageError(ValueError):
    """A received message was refused; ``reason`` is one of ``REASONS``, ``text`` says what was wrong."""

    def __init__(self, reason: str, text: str):
        if reason not in REASONS:
            raise ValueError(f"unknown BusMessageError reason {reason!r}; allowed: {sorted(REASONS)}")
        super().__init__(f"{reason}: {text}")
        self.reason = reason
        self.text = text


def _int_field(name: str, value, lo: int, hi: int) -> int:
    if isinstance(value, bool):
        raise ValueError(f"{name} must be an integer in {lo}..{hi}, not a bool")
    try:
        number = operator.index(value)  # ints and numpy ints; refuses 3.0 and "3"
    except TypeError:
        raise ValueError(f"{name} must be an integer in {lo}..{hi}, got {value!r}") from None
    if not lo <= number <= hi:
        raise ValueError(f"{name} must be in {lo}..{hi}, got {number}")
    return number


def _finite_field(name: str, value) -> float:
    if isinstance(value, bool | str | bytes):  # float() would take "1.5" and True
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a finite number, got {value!r}") from None
    if not math.isfinite(number):
        raise ValueError(f"{name} must be a finite number, got {number}")
    return number


@dataclass(frozen=True)
class NeighbourMessage:
    """One agent's state at one decision step. Fields are checked (and coerced to int/float) on construction."""

    sysid: int  # MAVLink system id of the sender's vehicle, 1..255
    seq: int  # 0, 1, 2, ... per boot of the sending agent
    boot: str  # 16 lowercase hex chars, random per agent start, so a restarted agent is not taken for a replay
    t_s: float  # time of the step it describes: the vehicle's (time_boot_ms / 1000) where the fleet shares one
    # clock (uav-sim); the world's step index x dt where the payload world tells the index (autopilots' own clocks)
    pos_m: tuple[float, float, float]  # x north, y east, h up, in the area frame (metres)
    served: int  # ground users it serves

    def __post_init__(self):
        set_ = object.__setattr__  # frozen: coerce once here
        set_(self, "sysid", _int_field("sysid", self.sysid, 1, 255))
        set_(self, "seq", _int_field("seq", self.seq, 0, _MAX_SEQ))
        if not isinstance(self.boot, str) or not _BOOT_RE.fullmatch(self.boot):
            raise ValueError(f"boot must be 16 lowercase hex characters, got {self.boot!r}")
        set_(self, "t_s", _finite_field("t_s", self.t_s))
        try:
            coords = tuple(self.pos_m)
        except TypeError:
            raise ValueError(f"pos_m must be 3 finite numbers (x, y, h), got {self.pos_m!r}") from None
        if len(coords) != 3:
            raise ValueError(f"pos_m must be 3 finite numbers (x, y, h), got {len(coords)}")
        set_(self, "pos_m", tuple(_finite_field(f"pos_m[{i}]", c) for i, c in enumerate(coords)))
        set_(self, "served", _int_field("served", self.served, 0, _MAX_SERVED))


def new_boot() -> str:
    """A fresh boot nonce (16 lowercase hex characters) for an agent that starts."""
    return os.urandom(8).hex()


def check_key(key: bytes | None) -> bytes | None:
    """The key itself if usable (None, or bytes of at least MIN_KEY_BYTES); a clear ValueError otherwise."""
    if key is None:
        return None
    if not isinstance(key, bytes | bytearray):
        raise ValueError(f"bus key must be bytes or None, got {type(key).__name__}")
    if len(key) < MIN_KEY_BYTES:
        raise ValueError(f"bus key has {len(key)} bytes; at least {MIN_KEY_BYTES} are needed")
    return bytes(key)


def _tag(key: bytes, body: bytes) -> bytes:
    return hmac.new(key, body, hashlib.sha256).hexdigest().encode("ascii")


def encode(msg: NeighbourMessage, key: bytes | None = None) -> bytes:
    """The datagram/payload for ``msg``; signed when a key is given."""
    body = json.dumps(
        {"v": BUS_VERSION, "sysid": msg.sysid, "seq": msg.seq, "boot": msg.boot, "t_s": msg.t_s,
         "pos_m": list(msg.pos_m), "served": msg.served},
        separators=(",", ":"), allow_nan=False,
    ).encode("utf-8")
    data = body if key is None else body + _SIG_SEP + _tag(key, body)
    if len(data) > MAX_MESSAGE_BYTES:  # cannot happen with checked fields; guards future fields
        raise ValueError(f"encoded message has {len(data)} bytes, more than MAX_MESSAGE_BYTES={MAX_MESSAGE_BYTES}")
    return data


def _split_signature(data: bytes) -> tuple[bytes, bytes | None]:
    """(body, hex tag or None) of a datagram."""
    cut = len(data) - _SIG_HEX_LEN - 1
    if cut > 0 and data[cut:cut + 1] == _SIG_SEP and _HEX_RE.fullmatch(data, cut + 1):
        return data[:cut], data[cut + 1:]
    return data, None


def decode(data: bytes, key: bytes | None = None) -> NeighbourMessage:
    """The message in ``data``; BusMessageError(reason, text) if it is refused."""
    if not isinstance(data, bytes | bytearray | memoryview):
        raise BusMessageError("malformed", f"expected bytes, got {type(data).__name__}")
    data = bytes(data)
    if len(data) > MAX_MESSAGE_BYTES:
        raise BusMessageError("oversized", f"{len(data)} bytes, more than {MAX_MESSAGE_BYTES}")
    body, tag = _split_signature(data)
    if key is not None:
        if tag is None:
            raise BusMessageError("unsigned", "no HMAC-SHA256 signature, and this bus requires one")
        if not hmac.compare_digest(tag, _tag(key, body)):
            raise BusMessageError("forged", "HMAC-SHA256 signature does not match the bus key")
    try:
        obj = json.loads(body.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise BusMessageError("malformed", f"not UTF-8 JSON: {exc}") from None
    if not isinstance(obj, dict):
        raise BusMessageError("malformed", f"expected a JSON object, got {type(obj).__name__}")
    if "v" not in obj:
        raise BusMessageError("malformed", "no version field 'v'")
    if type(obj["v"]) is not int or obj["v"] != BUS_VERSION:
        raise BusMessageError("version", f"version {obj['v']!r}; this bus speaks version {BUS_VERSION}")
    if set(obj) != set(_FIELDS):
        missing, unknown = sorted(set(_FIELDS) - set(obj)), sorted(set(obj) - set(_FIELDS))
        raise BusMessageError("malformed", f"missing fields {missing}, unknown fields {unknown}; "
                                           f"version {BUS_VERSION} has {list(_FIELDS)}")
    try:
        return NeighbourMessage(sysid=obj["sysid"], seq=obj["seq"], boot=obj["boot"], t_s=obj["t_s"],
                                pos_m=obj["pos_m"], served=obj["served"])
    except ValueError as exc:
        raise BusMessageError("malformed", str(exc)) from None
