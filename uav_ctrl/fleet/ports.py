"""The ports a fleet takes: a block of UDP ports for the vehicles (the first free one, or the one asked for) and
the live map's TCP port, each checked by binding it now."""

from __future__ import annotations

import errno
import ipaddress
import socket

from mavlink_common.ports import DEFAULT_BASE_PORT, PORT_STRIDE

from .options import OptionError

__all__ = ["check_web", "free_port_block", "pick_base_port", "udp_port_free"]


def udp_port_free(port: int, host: str = "127.0.0.1") -> bool:
    """Whether UDP ``port`` can be bound on ``host`` now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def _busy_udp_port(base: int, n: int, offsets: tuple[int, ...] = (0,)) -> int | None:
    """The first of the fleet's UDP ports (``base + i * PORT_STRIDE + offset``) taken on 127.0.0.1, or None."""
    for i in range(n):
        for offset in offsets:
            port = base + i * PORT_STRIDE + offset
            if not udp_port_free(port):
                return port
    return None


def pick_base_port(explicit: int | None, n: int, notes: list[str], offsets: tuple[int, ...] = (0,)) -> int:
    """The vehicles' first UDP port: ``explicit`` (--base-port) if its block is allowed and free, else the first free
    block from the default, with a note in ``notes`` when that is not the default one."""
    span = (n - 1) * PORT_STRIDE + max(offsets)
    if explicit is not None:
        if not 1024 <= explicit <= 65535 - span:
            raise OptionError(f"--base-port {explicit}: {n} vehicles need ports {explicit}..{explicit + span}; "
                              f"allowed: 1024..{65535 - span}")
        busy = _busy_udp_port(explicit, n, offsets)
        if busy is not None:
            raise OptionError(f"--base-port {explicit}: UDP port {busy} on 127.0.0.1 is in use (another uav-sim or "
                              f"SITL?); choose another --base-port or leave it out to take a free block")
        return explicit
    base = free_port_block(n, DEFAULT_BASE_PORT, offsets)
    if base is None:
        raise OptionError("no free block of UDP ports for the vehicles on 127.0.0.1; pass --base-port")
    if base != DEFAULT_BASE_PORT:
        notes.append(f"UDP ports from {DEFAULT_BASE_PORT} are in use: the vehicles listen on {base}, "
                     f"+{PORT_STRIDE} each (--base-port {base})")
    return base


def free_port_block(n: int, start: int, offsets: tuple[int, ...] = (0,)) -> int | None:
    """The first base port from ``start`` (in blocks of ``n`` vehicles) whose fleet ports are all free, or None."""
    span = (n - 1) * PORT_STRIDE + max(offsets)
    for base in range(start, 65535 - span, n * PORT_STRIDE):
        if _busy_udp_port(base, n, offsets) is None:
            return base
    return None


def check_web(text: str, public: bool = False, option: str = "--web") -> tuple[str, int]:
    """``(host, port)`` of ``[HOST:]PORT`` (``[::1]:PORT`` for IPv6), refused unless loopback (or ``public``) and
    free now; port 0 means any free port, picked when the server binds."""
    host, sep, port_text = text.rpartition(":")
    host = host.strip("[]") if sep else "127.0.0.1"
    port_text = port_text if sep else text
    if not host or not port_text.isdigit() or int(port_text) > 65535:
        raise OptionError(f"{option} {text!r}: allowed [HOST:]PORT with PORT 0..65535 (0: any free port), e.g. "
                          f"{option} 8765 or {option} 127.0.0.1:8765")
    port = int(port_text)
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except (OSError, UnicodeError) as exc:
        raise OptionError(f"{option} {text}: cannot resolve {host!r} ({exc})") from None
    addresses = sorted({(info[0], info[4][0]) for info in infos})
    remote = [addr for _, addr in addresses if not ipaddress.ip_address(addr.split("%")[0]).is_loopback]
    if remote and not public:
        raise OptionError(f"{option} {text}: {host} is not a loopback address ({', '.join(remote)}); the page has no "
                          f"login, so anyone who reaches it sees the fleet: serve it on 127.0.0.1, or pass "
                          f"--web-public to serve it there")
    for family, addr in addresses:
        with socket.socket(family, socket.SOCK_STREAM) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the server binds (a TIME_WAIT port is free)
            try:
                s.bind((addr, port))
            except OSError as exc:
                why = "is in use" if exc.errno == errno.EADDRINUSE else f"cannot be bound ({exc.strerror})"
                raise OptionError(f"{option} {text}: TCP port {port} on {addr} {why}; choose another port (0: any "
                                  "free one)") from None
    return host, port
