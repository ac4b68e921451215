"""What ``uav-agent`` and ``uav-fleet`` check on this host before the network: the sockets the agents will open,
and which option a refusal is about.

Binding a ``udpin`` address and joining the bus's multicast group are tried here and closed again, so that a busy
port, an address this host does not have or an interface without multicast is refused in one line naming the
option, before a vehicle is waited for.
"""

from __future__ import annotations

import contextlib
import errno
import socket
from collections.abc import Iterator

from mavlink_common.link import LinkAddress

from .bus.udp import UdpMulticastBus, multicast_socket

__all__ = ["OptionError", "check_bus_opens", "check_udpin", "naming"]


class OptionError(ValueError):
    """A command-line option that cannot be used, naming it and what is wrong."""


@contextlib.contextmanager
def naming(option: str) -> Iterator[None]:
    """Any refusal raised inside names ``option``: the user sees which option to fix."""
    try:
        yield
    except OSError as exc:  # a file or socket: its reason, without errno and Python's quoting
        where = f" ({exc.filename})" if exc.filename else ""
        raise OptionError(f"{option}: {exc.strerror or exc}{where}") from None
    except OptionError:
        raise
    except ValueError as exc:  # LinkError, CheckpointError, the bus URL's and key files' refusals
        raise OptionError(f"{option}: {exc}") from None


def check_udpin(address: LinkAddress) -> None:
    """Bind (then close) a ``udpin`` address, as the link will; other kinds open nothing before the network."""
    if address.kind != "udpin":
        return
    family, kind, proto, _, where = socket.getaddrinfo(address.host, address.port, type=socket.SOCK_DGRAM)[0]
    with socket.socket(family, kind, proto) as sock:
        try:
            sock.bind(where)
        except OSError as exc:
            why = "in use (another agent or ground station?)" if exc.errno == errno.EADDRINUSE else exc.strerror
            raise OSError(exc.errno, f"cannot listen on {address}: {why}") from None


def check_bus_opens(bus: object) -> None:
    """Open (then close) a UDP bus's multicast socket: joining the group on an interface this host does not have
    fails here, not after the vehicle's heartbeat. An MQTT bus is judged by its broker, later."""
    if not isinstance(bus, UdpMulticastBus):
        return
    try:
        multicast_socket(bus.group, bus.port, bus.iface).close()
    except OSError as exc:
        raise OSError(exc.errno, f"cannot open the neighbour bus {bus.where}: {exc.strerror} (iface must be the "
                                 "address of a local, multicast-capable interface)") from None
