"""The CONNECTING phase: open the link (again and again while nothing listens) and wait for the autopilot."""

from __future__ import annotations

import asyncio
import logging
from collections import Counter

from .options import AgentExit, AgentOptions, pause
from .vehicle import Vehicle

__all__ = ["connect"]

log = logging.getLogger("uav-agent")


async def connect(vehicle: Vehicle, opts: AgentOptions, counters: Counter, stopping: asyncio.Event) -> bool:
    """Open the link and wait for the autopilot's heartbeat, re-opening it between tries (a log line each);
    False when we gave up or are stopping."""
    tries = 0
    if not await _open_link(vehicle, opts, counters, stopping):
        return False
    while not stopping.is_set():
        if await vehicle.wait_heartbeat(opts.heartbeat_timeout_s):
            t = vehicle.t
            log.info("heartbeat from system %d on %s: %s, %s", t.sysid, opts.connect, t.mode,
                     "armed" if t.armed else "disarmed")
            return True
        tries += 1
        log.warning("no heartbeat on %s within %.1f s (try %d%s)", opts.connect, opts.heartbeat_timeout_s, tries,
                    f" of {opts.connect_tries}" if opts.connect_tries else "")
        if opts.connect_tries and tries >= opts.connect_tries:
            log.error("giving up: no vehicle on %s", opts.connect)
            return False
        vehicle.close()
        if not await _open_link(vehicle, opts, counters, stopping):
            return False
    return False


async def _open_link(vehicle: Vehicle, opts: AgentOptions, counters: Counter, stopping: asyncio.Event) -> bool:
    """Open the link; a TCP vehicle that is not listening yet (SITL boots after us as often as not), or a
    udpout one without a route yet (its socket is connected), is tried again every ``connect_retry_s`` with one
    log line per try. A udpin address that cannot be bound is final."""
    tries = 0
    while not stopping.is_set():
        try:
            await vehicle.open()
            if tries:
                log.info("connected to %s after %d refused tries", opts.connect, tries)
            return True
        except OSError as exc:
            vehicle.close()
            if vehicle.link.address.kind == "udpin":
                raise AgentExit(f"cannot open {opts.connect}: {exc.strerror or exc}") from None
            tries += 1
            counters["connect_refused"] += 1
            last = bool(opts.connect_tries) and tries >= opts.connect_tries
            log.warning("cannot connect to %s: %s (try %d%s)%s", opts.connect, exc.strerror or exc, tries,
                        f" of {opts.connect_tries}" if opts.connect_tries else "",
                        "" if last else f"; trying again in {opts.connect_retry_s:g} s")
            if last:
                log.error("giving up: nothing listens on %s", opts.connect)
                return False
            await pause(stopping, opts.connect_retry_s)
    return False
