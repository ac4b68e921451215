"""What an agent is asked to do (:class:`AgentOptions`, from ``uav-agent``'s command line) and how it refuses."""

from __future__ import annotations

import asyncio
from dataclasses import dataclass
from pathlib import Path

from .bus import DEFAULT_FLEET
from .bus.table import DEFAULT_MAX_AGE_S

__all__ = ["AgentExit", "AgentOptions", "pause"]


class AgentExit(Exception):
    """The agent cannot fly this vehicle (wrong type, no usable policy): exit with this message and code 2."""


@dataclass
class AgentOptions:
    connect: str
    policy_path: Path
    agent_index: int | None = None
    sysid: int | None = None
    bus_url: str = "udp"
    bus_key: bytes | None = None
    bus_stale_s: float = 2.0
    fleet: str = DEFAULT_FLEET  # the fleet on the bus: other fleets' messages are dropped
    bus_max_age_s: float = DEFAULT_MAX_AGE_S  # wall s a neighbour message may be old (or ahead) and still count
    bus_username: str | None = None
    bus_password: str | None = None
    signing_key: bytes | None = None
    origin_deg: tuple[float, float] | None = None
    on_exit: str = "brake"
    decide_on: str = "served"
    log_path: Path | None = None
    summary_path: Path | None = None
    heartbeat_timeout_s: float = 5.0
    connect_tries: int = 0  # 0: forever
    silence_s: float = 3.0
    neighbour_wait_s: float = 0.020  # wall s a spec-2 decision waits at most for the neighbours' step messages
    takeoff_tolerance_m: float = 0.1
    take_over: bool = False  # switch a vehicle found flying in another mode (BRAKE, LOITER, ...) to GUIDED
    connect_retry_s: float = 2.0  # wall s between two tries to open a TCP link that was refused


async def pause(stopping: asyncio.Event, seconds: float) -> None:
    """Sleep ``seconds``, or less if ``stopping`` is set meanwhile."""
    try:
        await asyncio.wait_for(stopping.wait(), seconds)
    except TimeoutError:
        pass
