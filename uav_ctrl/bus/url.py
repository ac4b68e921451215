"""``open_bus(url)``: one string picks the transport and its address, as the agent's ``--bus`` option gives it."""

from __future__ import annotations

from typing import Any
from urllib.parse import unquote, urlsplit

from . import mqtt, udp
from .base import NeighbourBus

ALLOWED = ("'udp' (group 239.255.76.68:14499 on 127.0.0.1), 'udp://GROUP:PORT[?iface=ADDR]', "
           "'mqtt://[USER:PASS@]HOST[:PORT][?topic=PREFIX]'")


def redact_url(url: str) -> str:
    """``url`` with its password (if any) shown as ``***``."""
    parts = urlsplit(url)
    return url.replace(f":{parts.password}@", ":***@") if parts.password else url


def _query(url: str, query: str, allowed: set[str]) -> dict[str, str]:
    # Not parse_qsl: it would read '+' (an MQTT wildcard) as a space.
    pairs = [item.partition("=") for item in query.split("&")] if query else []
    if any(not name or not sep for name, sep, _ in pairs):
        raise ValueError(f"bus URL {url!r}: the query must be KEY=VALUE pairs joined by '&'; allowed: {ALLOWED}")
    names = [unquote(name) for name, _, _ in pairs]
    unknown = sorted(set(names) - allowed)
    if unknown or len(set(names)) != len(names):
        raise ValueError(f"bus URL {url!r}: query keys must be distinct and among {sorted(allowed)}, got {names}")
    return {name: unquote(value) for name, (_, _, value) in zip(names, pairs, strict=True)}


def open_bus(url: str, *, own_sysid: int, key: bytes | None = None, stale_s: float = 2.0,
             username: str | None = None, password: str | None = None, **table: Any) -> NeighbourBus:
    """The (not yet open) bus that ``url`` names; ValueError naming what is allowed if it names none.

    ``table``: the neighbour table's keywords (``fleet``, ``max_age_s``, ``limits``, ``clock``, ``wall_clock``)."""
    if not isinstance(url, str):
        raise ValueError(f"bus URL must be a string; allowed: {ALLOWED}")
    if url == "udp":
        return udp.UdpMulticastBus(own_sysid=own_sysid, key=key, stale_s=stale_s, **table)
    parts = urlsplit(url)
    if parts.scheme not in ("udp", "mqtt") or not url.startswith(f"{parts.scheme}://"):
        raise ValueError(f"unsupported bus URL {url!r}; allowed: {ALLOWED}")
    if parts.path not in ("", "/") or parts.fragment:
        raise ValueError(f"bus URL {url!r} has a path or fragment; allowed: {ALLOWED}")
    try:
        port = parts.port
    except ValueError:
        raise ValueError(f"bus URL {url!r}: the port must be an integer in 1..65535; allowed: {ALLOWED}") from None
    if port == 0:
        raise ValueError(f"bus URL {url!r}: the port must be an integer in 1..65535; allowed: {ALLOWED}")
    if parts.scheme == "udp":
        if "@" in parts.netloc:
            raise ValueError(f"bus URL {url!r}: udp takes no user name or password; allowed: {ALLOWED}")
        query = _query(url, parts.query, {"iface"})
        return udp.UdpMulticastBus(own_sysid=own_sysid, key=key, stale_s=stale_s,
                                   group=parts.hostname or udp.DEFAULT_GROUP, port=port or udp.DEFAULT_PORT,
                                   iface=query.get("iface", udp.DEFAULT_IFACE), **table)
    if not parts.hostname:
        raise ValueError(f"bus URL {url!r} names no MQTT broker host; allowed: {ALLOWED}")
    if parts.username is not None:
        if username is not None or (password is not None and parts.password is not None):
            raise ValueError(f"bus URL {redact_url(url)!r} carries credentials, and username/password were given too: "
                             "give them once")
        username = unquote(parts.username)
        if parts.password is not None:
            password = unquote(parts.password)  # else the one given (e.g. --bus-password-file) goes with the URL's user
    query = _query(url, parts.query, {"topic"})
    return mqtt.MqttBus(own_sysid=own_sysid, host=parts.hostname, port=port or mqtt.DEFAULT_PORT, key=key,
                        stale_s=stale_s, username=username, password=password,
                        topic_prefix=query.get("topic", mqtt.DEFAULT_TOPIC_PREFIX), **table)
