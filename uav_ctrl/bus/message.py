"""The neighbour message: what each agent tells the others once per decision step, and its wire format.

Wire format (version 2): compact UTF-8 JSON with fixed keys, e.g.
``{"v":2,"fleet":"a1b2c3d4","sysid":3,"seq":7,"boot":"9f0c...","sent_s":1797500000.25,"t_s":12.5,"step":4,
"pos_m":[100.0,250.0,60.0],"served":12}``.
With a key, ``#`` and the 64 lowercase hex digits of HMAC-SHA256(key, json) follow the JSON. A JSON object ends
with ``}``, so the two forms cannot be confused. A receiver without a key ignores a signature it cannot check (it
accepts unsigned messages anyway); a receiver with a key refuses unsigned and wrongly signed messages.

``fleet`` names the fleet the message belongs to: a receiver drops another fleet's messages (``other_fleet``)
before it checks the signature, so that two fleets that share a transport count each other as strangers, not as
forgers. ``sent_s`` (the sender's Unix time) lets the receiver refuse what is not fresh and order an agent's boots
(:mod:`.table`); ``t_s`` is the sender's vehicle time of the step, ``step`` the world's step index (None before
the world is released, or from a vehicle without a radio payload).
"""

from __future__ import annotations

import functools
import hashlib
import hmac
import json
import math
import operator
import os
import re
import time
from dataclasses import dataclass, field

BUS_VERSION = 2
MAX_MESSAGE_BYTES = 512  # larger datagrams/payloads are dropped ("oversized")
MIN_KEY_BYTES = 16
DEFAULT_FLEET = "default"  # a standalone agent's fleet; uav-fleet up gives every run its own
MAX_VEHICLE_TIME_S = 0xFFFFFFFF / 1000  # time_boot_ms is a uint32
MAX_STEP = 2**31 - 1

REASONS = frozenset({"oversized", "malformed", "version", "unsigned", "forged", "other_fleet"})
_FIELDS = ("v", "fleet", "sysid", "seq", "boot", "sent_s", "t_s", "step", "pos_m", "served")
_FIELD_SET = frozenset(_FIELDS)
# The wire format's JSON, written without json.dumps: the same bytes (tested against it) at a fraction of the CPU.
# Every field is checked on construction, so nothing needs escaping: fleet and boot are [A-Za-z0-9_.-] and hex, the
# numbers are ints and finite floats, which %d and %r write as json.dumps does (int.__repr__, float.__repr__).
_BODY = ('{"v":%d,"fleet":"%s","sysid":%d,"seq":%d,"boot":"%s","sent_s":%r,"t_s":%r,"step":%s,'
         '"pos_m":[%r,%r,%r],"served":%d}')
_JSON = json.JSONDecoder()  # json.loads without its per-call type checks and decoder lookup
_FLEET_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,31}")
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
    if type(value) is int and lo <= value <= hi:  # what every decoded message holds: the checks below say the same
        return value
    if isinstance(value, bool):
        raise ValueError(f"{name} must be an integer in {lo}..{hi}, not a bool")
    try:
        number = operator.index(value)  # ints and numpy ints; refuses 3.0 and "3"
    except TypeError:
        raise ValueError(f"{name} must be an integer in {lo}..{hi}, got {_short(value)}") from None
    if not lo <= number <= hi:
        raise ValueError(f"{name} must be in {lo}..{hi}, got {_short(number)}")
    return number


def _short(value, limit: int = 40) -> str:
    """``repr(value)``, cut: a 310-digit number in a log line helps nobody."""
    text = repr(value)
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


def check_fleet(fleet: str) -> str:
    """``fleet`` itself if it is a fleet name (1-32 of A-Z a-z 0-9 _ . -, starting with a letter or digit)."""
    if not isinstance(fleet, str) or not _FLEET_RE.fullmatch(fleet):
        raise ValueError(f"fleet must be 1-32 characters of A-Z, a-z, 0-9, '_', '.', '-' starting with a letter or "
                         f"digit, got {_short(fleet)}")
    return fleet


def _checked_fleet(fleet) -> str:
    """:func:`check_fleet`, remembered for strings: a bus hears the same few fleet names in every message."""
    return _checked_fleet_str(fleet) if type(fleet) is str else check_fleet(fleet)


@functools.lru_cache(maxsize=64)
def _checked_fleet_str(fleet: str) -> str:
    return check_fleet(fleet)  # a refusal raises, and is not remembered


def _is_boot(boot) -> bool:
    """Whether ``boot`` is a boot nonce (16 lowercase hex characters), remembered: every agent of a fleet keeps
    its own while it runs."""
    return type(boot) is str and len(boot) == 16 and _is_boot_str(boot)


@functools.lru_cache(maxsize=1024)
def _is_boot_str(boot: str) -> bool:
    return _BOOT_RE.fullmatch(boot) is not None


def _finite_field(name: str, value) -> float:
    if type(value) is float and math.isfinite(value):  # the common case, as below
        return value
    if isinstance(value, bool | str | bytes):  # float() would take "1.5" and True
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    try:
        number = float(value)
    except (TypeError, ValueError, OverflowError):  # OverflowError: a 310-digit integer
        raise ValueError(f"{name} must be a finite number, got {_short(value)}") from None
    if not math.isfinite(number):
        raise ValueError(f"{name} must be a finite number, got {number}")
    return number


@dataclass(frozen=True)
class NeighbourMessage:
    """One agent's state at one decision step. Fields are checked (and coerced to int/float) on construction."""

    sysid: int  # MAVLink system id of the sender's vehicle, 1..255
    seq: int  # 0, 1, 2, ... per boot of the sending agent
    boot: str  # 16 lowercase hex chars, random per agent start, so a restarted agent is not taken for a replay
    t_s: float  # the sender's vehicle time (time_boot_ms / 1000) of the step it describes
    pos_m: tuple[float, float, float]  # x north, y east, h up, in the area frame (metres)
    served: int  # ground users it serves
    step: int | None = None  # the world's step index (NAMED_VALUE_INT STEP); None before the release
    fleet: str = DEFAULT_FLEET
    sent_s: float = field(default_factory=time.time)  # the sender's Unix time (s) when it made the message

    def __post_init__(self):
        set_ = object.__setattr__  # frozen: coerce once here
        set_(self, "fleet", _checked_fleet(self.fleet))
        # What decode and the agent give, checked in one pass: exact ints and floats in range, a finite position
        # (its sum is finite only if each coordinate is). Anything else takes the checks below, which coerce and say
        # what is wrong.
        pos, step = self.pos_m, self.step
        if (type(self.sysid) is int and 1 <= self.sysid <= 255 and type(self.seq) is int and 0 <= self.seq <= _MAX_SEQ
                and type(self.served) is int and 0 <= self.served <= _MAX_SERVED
                and (step is None or type(step) is int and 0 <= step <= MAX_STEP)
                and type(self.t_s) is float and 0.0 <= self.t_s <= MAX_VEHICLE_TIME_S
                and type(self.sent_s) is float and math.isfinite(self.sent_s)
                and (type(pos) is tuple or type(pos) is list) and len(pos) == 3
                and type(pos[0]) is float and type(pos[1]) is float and type(pos[2]) is float
                and math.isfinite(pos[0] + pos[1] + pos[2]) and _is_boot(self.boot)):
            if type(pos) is list:
                set_(self, "pos_m", tuple(pos))
            return
        self._check_and_coerce()

    def _check_and_coerce(self) -> None:
        set_ = object.__setattr__
        set_(self, "sysid", _int_field("sysid", self.sysid, 1, 255))
        set_(self, "seq", _int_field("seq", self.seq, 0, _MAX_SEQ))
        if not _is_boot(self.boot):
            raise ValueError(f"boot must be 16 lowercase hex characters, got {_short(self.boot)}")
        set_(self, "sent_s", _finite_field("sent_s", self.sent_s))
        set_(self, "t_s", _finite_field("t_s", self.t_s))
        if not 0.0 <= self.t_s <= MAX_VEHICLE_TIME_S:
            raise ValueError(f"t_s must be a vehicle time in 0..{MAX_VEHICLE_TIME_S:.3f} s, got {self.t_s}")
        if self.step is not None:
            set_(self, "step", _int_field("step", self.step, 0, MAX_STEP))
        try:
            coords = tuple(self.pos_m)
        except TypeError:
            raise ValueError(f"pos_m must be 3 finite numbers (x, y, h), got {_short(self.pos_m)}") from None
        if len(coords) != 3:
            raise ValueError(f"pos_m must be 3 finite numbers (x, y, h), got {len(coords)}")
        x, y, h = coords
        set_(self, "pos_m", (_finite_field("pos_m[0]", x), _finite_field("pos_m[1]", y), _finite_field("pos_m[2]", h)))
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
    return hmac.digest(key, body, "sha256").hex().encode("ascii")  # one-shot: OpenSSL's HMAC, no hmac.HMAC object


def encode(msg: NeighbourMessage, key: bytes | None = None) -> bytes:
    """The datagram/payload for ``msg``; signed when a key is given."""
    x, y, h = msg.pos_m
    body = (_BODY % (BUS_VERSION, msg.fleet, msg.sysid, msg.seq, msg.boot, msg.sent_s, msg.t_s,
                     "null" if msg.step is None else str(msg.step), x, y, h, msg.served)).encode("ascii")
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


def _json_object(text: str):
    """``json.loads(text)``; a text that is one JSON object and nothing else (what encode writes) skips its
    whitespace scans."""
    if text[:1] == "{":
        obj, end = _JSON.raw_decode(text)
        if end == len(text):
            return obj
    return _JSON.decode(text)  # whitespace around it, or what follows it: as json.loads takes or refuses it


def decode(data: bytes, key: bytes | None = None, fleet: str | None = None) -> NeighbourMessage:
    """The message in ``data``; BusMessageError(reason, text) if it is refused. With ``fleet``, a message of another
    fleet is refused as ``other_fleet`` before its signature is checked (it was signed with another fleet's key)."""
    if not isinstance(data, bytes | bytearray | memoryview):
        raise BusMessageError("malformed", f"expected bytes, got {type(data).__name__}")
    data = bytes(data)
    if len(data) > MAX_MESSAGE_BYTES:
        raise BusMessageError("oversized", f"{len(data)} bytes, more than {MAX_MESSAGE_BYTES}")
    body, tag = _split_signature(data)
    try:
        obj = _json_object(body.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        obj, error = None, f"not UTF-8 JSON: {exc}"
    else:
        error = None if isinstance(obj, dict) else f"expected a JSON object, got {type(obj).__name__}"
    if error is None and fleet is not None and "fleet" in obj and obj["fleet"] != fleet:
        raise BusMessageError("other_fleet", f"a message of fleet {_short(obj['fleet'])}; this is fleet {fleet!r}")
    if key is not None:
        if tag is None:
            raise BusMessageError("unsigned", "no HMAC-SHA256 signature, and this bus requires one")
        if not hmac.compare_digest(tag, _tag(key, body)):
            raise BusMessageError("forged", "HMAC-SHA256 signature does not match the bus key")
    if error is not None:
        raise BusMessageError("malformed", error)
    if "v" not in obj:
        raise BusMessageError("malformed", "no version field 'v'")
    if type(obj["v"]) is not int or obj["v"] != BUS_VERSION:
        raise BusMessageError("version", f"version {_short(obj['v'])}; this bus speaks version {BUS_VERSION}")
    if obj.keys() != _FIELD_SET:
        missing, unknown = sorted(set(_FIELDS) - set(obj)), sorted(set(obj) - set(_FIELDS))
        raise BusMessageError("malformed", f"missing fields {missing}, unknown fields {_short(unknown)}; "
                                           f"version {BUS_VERSION} has {list(_FIELDS)}")
    try:
        return NeighbourMessage(sysid=obj["sysid"], seq=obj["seq"], boot=obj["boot"], t_s=obj["t_s"],
                                pos_m=obj["pos_m"], served=obj["served"], step=obj["step"], fleet=obj["fleet"],
                                sent_s=obj["sent_s"])
    except ValueError as exc:
        raise BusMessageError("malformed", str(exc)) from None
