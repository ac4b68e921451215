"""What makes one ``uav-fleet up`` run a fleet of its own on a shared host: its name, its bus, its secrets.

Each run gets a fleet name (carried in every bus message and MQTT topic: agents drop other fleets' messages), a
multicast group of its own in 239.255.0.0/16 (the IPv4 local scope of RFC 2365) derived from that name, so that
two runs on one host do not even receive each other's datagrams, and a bus key generated for the run. Secrets
(the bus key, a broker password) reach the agents through files of mode 0600 in the run folder, never on a command
line, where every user of the host can read them (``ps``).
"""

from __future__ import annotations

import hashlib
import os
import secrets
from pathlib import Path
from urllib.parse import quote, unquote, urlsplit, urlunsplit

from ..bus.udp import DEFAULT_PORT

__all__ = ["new_fleet_name", "fleet_udp_url", "write_secret", "split_password"]


def new_fleet_name() -> str:
    """A fresh fleet name for one run: ``run-`` and 8 random hex digits."""
    return f"run-{secrets.token_hex(4)}"


def fleet_udp_url(fleet: str, port: int = DEFAULT_PORT) -> str:
    """The multicast bus of ``fleet``: a group in 239.255.1.1 .. 239.255.254.254 picked by hashing its name."""
    digest = hashlib.sha256(fleet.encode()).digest()
    return f"udp://239.255.{1 + digest[0] % 254}.{1 + digest[1] % 254}:{port}"


def write_secret(path: Path, text: str) -> Path:
    """Write ``text`` to a new file readable by its owner alone (0600 from its creation: never briefly open)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text + "\n")
    return path


def split_password(url: str) -> tuple[str, str | None]:
    """``(url without its password, the password or None)`` of a bus URL such as ``mqtt://user:pw@host:port``."""
    parts = urlsplit(url)
    if parts.password is None:
        return url, None
    host = parts.hostname or ""
    host = f"[{host}]" if ":" in host else host  # an IPv6 address keeps its brackets
    netloc = f"{quote(unquote(parts.username or ''), safe='')}@{host}" + (f":{parts.port}" if parts.port else "")
    return urlunsplit((parts.scheme, netloc, parts.path, parts.query, parts.fragment)), unquote(parts.password)
