"""``uav-payload`` (also ``python -m sim_bridge.payload``): the world as a payload for autopilots flown elsewhere.

    uav-payload --uavs 2 --vehicles udpin:127.0.0.1:14561,udpin:127.0.0.1:14571 --record run/record.jsonl

One address per UAV, in fleet order, as pymavlink writes them (``udpin:HOST:PORT`` where SITL's
``--serial1 udpclient:HOST:PORT`` sends, ``tcp:127.0.0.1:5762`` for SITL's SERIAL1, ``udpout:...``). It prints one
line per vehicle, ``vehicle J home LAT,LON,ALT,0 link ADDRESS`` (where that UAV starts: the ``--home`` of its SITL),
then ``vehicle J ready sysid S`` when its autopilot is first heard, and steps the world once every vehicle is
deployed (see :mod:`.world`).
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import signal
import sys
from collections import Counter
from pathlib import Path

from mavlink_common.link import LinkError, parse_address, signing_key_option
from mavlink_common.outputs import check_output_file
from mavlink_common.version import add_version_argument
from sim_bridge.world import ScenarioError, add_scenario_arguments, positive_seconds, scenario_from_args, world_seed

from .sitl import write_sitl_parameters
from .world import PayloadError, PayloadWorld

__all__ = ["main"]

log = logging.getLogger("uav-payload")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uav-payload", description="The MAD-DDQN world (users, radio, metrics) as the "
                                "radio payload of autopilots whose physics runs elsewhere (ArduPilot SITL, real "
                                "drones): reads their positions and batteries, sends each its users served.")
    add_version_argument(p)
    add_scenario_arguments(p, "number of vehicles")
    p.add_argument("--vehicles", required=True, metavar="ADDRESS,...",
                   help="one MAVLink address per UAV: udpin:HOST:PORT, udpout:HOST:PORT or tcp:HOST:PORT")
    p.add_argument("--seed", type=world_seed, default=0, metavar="S",
                   help="seed of the world (start positions, users) [0]")
    p.add_argument("--record", type=Path, metavar="FILE", help="write one JSON line per world step to this file [none]")
    p.add_argument("--duration", type=positive_seconds, metavar="SECONDS",
                   help="stop after this many seconds of vehicle time from the release [until stopped]")
    p.add_argument("--signing-key", type=Path, metavar="FILE",
                   help="MAVLink 2 signing key file (32 bytes raw, or 64 hex digits) [none: unsigned]")
    p.add_argument("--anywhere", action="store_true",
                   help="the vehicles' homes are not the environment's starts: the episode starts when all are "
                        "in GUIDED at the start altitude, wherever they are")
    p.add_argument("--sitl-params", type=Path, metavar="FILE",
                   help="write the ArduCopter parameters that make SITL fly this scenario's kinematics, and go on")
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def _vehicle_addresses(text: str) -> list[str]:
    """The --vehicles addresses, each a MAVLink address and none twice."""
    addresses = [a.strip() for a in text.split(",") if a.strip()]
    if not addresses:
        raise LinkError("--vehicles needs at least one address (udpin:HOST:PORT, udpout:HOST:PORT or tcp:HOST:PORT)")
    for address in addresses:
        try:
            parse_address(address)
        except LinkError as exc:
            raise LinkError(f"--vehicles: {exc}") from None
    twice = sorted({a for a in addresses if addresses.count(a) > 1})
    if twice:
        raise LinkError(f"--vehicles names {twice[0]} twice; each vehicle needs a link of its own")
    return addresses


async def _serve(payload: PayloadWorld, duration: float | None) -> None:
    await payload.start()
    for ap, (lat, lon, amsl) in zip(payload.autopilots, payload.homes(), strict=True):
        print(f"vehicle {ap.index + 1} home {lat:.7f},{lon:.7f},{amsl:.2f},0 link {ap.address}", flush=True)
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, payload.stop)
    try:
        await payload.run(duration, on_heard=lambda ap: print(f"vehicle {ap.index + 1} ready sysid {ap.sysid}",
                                                              flush=True))
    finally:
        payload.close()
        c = payload.counters
        links = sum((ap.link.counters for ap in payload.autopilots), start=Counter())
        log.info("stopped after %d world steps (%s); energy estimated %d times; reboots %d; link: %s",
                 max(payload.steps, 0), "released" if payload.released else "the fleet never deployed",
                 c["energy_estimated"], c["reboots"], dict(links))


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, format="%(name)s: %(message)s")
    try:
        addresses = _vehicle_addresses(args.vehicles)
        extra = {"uav.count": len(addresses)} if args.uavs is None else None
        scenario = scenario_from_args(args, extra)
        key = signing_key_option(args.signing_key)
        for option, path in (("--record", args.record), ("--sitl-params", args.sitl_params)):
            if path is not None:
                check_output_file(path, option)
        if args.sitl_params is not None:
            write_sitl_parameters(scenario, args.sitl_params)
        payload = PayloadWorld(scenario, addresses, seed=args.seed, record=args.record, signing_key=key,
                               hold_at_starts=not args.anywhere)
    except (ScenarioError, PayloadError, LinkError, ValueError, OSError) as exc:
        print(f"uav-payload: {exc}", file=sys.stderr)
        return 2
    try:
        asyncio.run(_serve(payload, args.duration))
    except PayloadError as exc:
        print(f"uav-payload: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
