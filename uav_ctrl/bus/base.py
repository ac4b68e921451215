"""The contract every neighbour-bus transport keeps."""

from __future__ import annotations

import abc
import collections
from typing import Self

from .message import NeighbourMessage
from .table import NeighbourTable


class NeighbourBus(abc.ABC):
    """A transport that carries one agent's ``NeighbourMessage`` to the others and fills ``table`` with theirs.

    Use it as an async context manager: it owns its sockets and background tasks from ``__aenter__`` to
    ``__aexit__``. ``publish`` and ``publish_nowait`` never raise for network trouble: they count it in
    ``counters`` (``sent``, ``send_errors``, and per transport more) and go on. Publishing a message of another
    sysid, or on a bus that is not open, is a programming error and raises.
    """

    table: NeighbourTable
    counters: collections.Counter

    def __init__(self, table: NeighbourTable):
        self.table = table
        self.counters = collections.Counter({"sent": 0, "send_errors": 0})

    @abc.abstractmethod
    async def __aenter__(self) -> Self: ...

    @abc.abstractmethod
    async def __aexit__(self, exc_type, exc, tb) -> None: ...

    @abc.abstractmethod
    async def publish(self, msg: NeighbourMessage) -> None:
        """Send ``msg`` to the other agents (waits at most a short, bounded time)."""

    @abc.abstractmethod
    def publish_nowait(self, msg: NeighbourMessage) -> None:
        """Send or queue ``msg`` without awaiting (for the decision loop's hot path)."""

    def _check_outgoing(self, msg: NeighbourMessage) -> None:
        if not isinstance(msg, NeighbourMessage):
            raise TypeError(f"publish takes a NeighbourMessage, got {type(msg).__name__}")
        if msg.sysid != self.table.own_sysid:
            raise ValueError(f"this bus belongs to sysid {self.table.own_sysid}; cannot publish for sysid {msg.sysid}")
        if msg.fleet != self.table.fleet:
            raise ValueError(f"this bus belongs to fleet {self.table.fleet!r}; cannot publish for fleet {msg.fleet!r}")
        self.table.own_boot = msg.boot
