"""asyncio's transports with a receive buffer the size of the largest datagram, not 256 KiB.

asyncio's selector transports read with ``recvfrom(256 * 1024)`` (``recv`` for a stream): a fresh 256 KiB buffer
per datagram, past glibc's mmap threshold, so each one is mapped, faulted in and unmapped again. Here that cost
about 23 µs of CPU per datagram (a 200-byte datagram: 31 µs through asyncio's UDP endpoint, 8.5 µs with a 64 KiB
buffer), more than decoding a MAVLink tick or a neighbour message. Every endpoint of ours goes through
:func:`fit_receive_size`, whose buffer still holds the largest UDP payload there is, so nothing is ever cut.
"""

from __future__ import annotations

import asyncio

__all__ = ["MAX_UDP_PAYLOAD_BYTES", "fit_receive_size"]

MAX_UDP_PAYLOAD_BYTES = 65_507  # 65,535 - 8 (UDP header) - 20 (IPv4 header): the largest datagram IPv4 carries


def fit_receive_size(transport: asyncio.BaseTransport) -> asyncio.BaseTransport:
    """``transport``, reading at most :data:`MAX_UDP_PAYLOAD_BYTES` at a time (a whole datagram; a stream reads on
    at its next turn)."""
    if isinstance(getattr(transport, "max_size", None), int):  # the selector loop's transports (CPython 3.4+)
        transport.max_size = MAX_UDP_PAYLOAD_BYTES
    return transport
