"""``uav-sim`` (also ``python -m sim_bridge``): host the simulated fleet, one MAVLink 2 endpoint per vehicle.

It prints one line per vehicle, ``vehicle J udpout:HOST:PORT``: J its system id, then the address a client gives
pymavlink, MAVProxy (``--master``) or MAVSDK to reach it (the vehicle listens; the client sends first). With ``--gcs
udp:HOST:PORT`` (repeatable; ``--out`` is its old name) the fleet has one more socket, its endpoint for ground
stations that listen there (QGroundControl on 14550, ``mavproxy.py --master udp:HOST:PORT``): every vehicle streams
to each such address from that one socket, and what the ground station sends back is routed to the vehicle it
names; a line ``gcs udp:HOST:PORT from HOST:PORT`` per address says where the fleet's datagrams come from.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import math
import signal
import sys
from pathlib import Path

from mavlink_common.link import LinkError, parse_udp_endpoint, signing_key_option
from mavlink_common.outputs import check_output_file
from mavlink_common.ports import DEFAULT_BASE_PORT, PORT_STRIDE
from mavlink_common.version import add_version_argument
from sim_bridge.mavlink import FleetError, SimFleet
from sim_bridge.mavlink.fleet import check_sysids
from sim_bridge.world import ScenarioError, add_scenario_arguments, positive_seconds, scenario_from_args, world_seed

__all__ = ["main"]

log = logging.getLogger("uav-sim")


def _udp(text: str) -> tuple[str, int]:
    try:
        return parse_udp_endpoint(text)
    except LinkError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _speedup(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number above 0 (vehicle seconds per wall second)")
    return value


def _stride(text: str) -> int:
    if not text.isdigit() or int(text) < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: allowed an integer of at least 1 (ports between vehicles)")
    return int(text)


def _sysids(text: str) -> list[int]:
    ids = []
    for part in text.split(","):
        if not part.strip().isdigit():
            raise argparse.ArgumentTypeError(f"{part.strip()!r} is not a system id: give integers 1..255 separated "
                                             "by commas, like 1,2,3")
        ids.append(int(part))
    return ids


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uav-sim", description="Simulated ArduPilot-like quadrotors over MAVLink/UDP, "
                                "flying in the MAD-DDQN world.")
    add_version_argument(p)
    add_scenario_arguments(p, "number of vehicles")
    p.add_argument("--host", default="127.0.0.1", metavar="ADDRESS", help="address to listen on [127.0.0.1]")
    p.add_argument("--base-port", type=int, default=DEFAULT_BASE_PORT, metavar="PORT",
                   help=f"UDP port of the first vehicle [{DEFAULT_BASE_PORT}]")
    p.add_argument("--port-stride", type=_stride, default=PORT_STRIDE, metavar="N",
                   help=f"port step between vehicles, as SITL [{PORT_STRIDE}]")
    p.add_argument("--sysid-base", type=int, default=1, metavar="ID", help="system id of the first vehicle [1]")
    p.add_argument("--sysids", type=_sysids, metavar="ID,...",
                   help="explicit comma-separated system ids, one per vehicle [--sysid-base on]")
    p.add_argument("--gcs", action="append", type=_udp, default=[], metavar="udp:HOST:PORT",
                   help="a ground station listening at this address (QGroundControl: 14550): the whole fleet streams "
                   "there from one socket, which routes its replies to the vehicles they name; repeatable")
    p.add_argument("--out", action="append", type=_udp, default=[], metavar="udp:HOST:PORT",
                   help="old name of --gcs (deprecated); not a folder")
    p.add_argument("--tlog-dir", type=Path, metavar="DIR",
                   help="write each vehicle's MAVLink stream, sent and received, to DIR/vehicle-J.tlog")
    p.add_argument("--speedup", type=_speedup, default=1.0, metavar="X", help="vehicle time per wall second [1]")
    p.add_argument("--lockstep", action="store_true",
                   help="advance one world step when every controller has sent its target (or on timeout)")
    p.add_argument("--signing-key", type=Path, metavar="FILE",
                   help="file holding the 32-byte MAVLink 2 signing key (raw, or hex) [none: unsigned]")
    p.add_argument("--record", type=Path, metavar="FILE", help="write one JSON line per world step to this file [none]")
    p.add_argument("--duration", type=positive_seconds, metavar="SECONDS",
                   help="stop after this many seconds of vehicle time [until stopped]")
    p.add_argument("--seed", type=world_seed, default=0, metavar="S",
                   help="seed of the world (start positions, users) [0]")
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def _checked_sysids(args: argparse.Namespace, n: int) -> list[int]:
    """The vehicles' system ids, refused naming --sysids or --sysid-base."""
    if args.sysids is not None:
        try:
            return check_sysids(n, args.sysids)
        except FleetError as exc:
            raise FleetError(f"--sysids {','.join(map(str, args.sysids))}: {exc}") from None
    ids = list(range(args.sysid_base, args.sysid_base + n))
    if not (ids[0] >= 1 and ids[-1] <= 255):
        raise FleetError(f"--sysid-base {args.sysid_base}: {n} vehicles need system ids {ids[0]}..{ids[-1]}; allowed "
                         f"--sysid-base 1..{256 - n}")
    return ids


async def _serve(fleet: SimFleet, duration: float | None) -> None:
    try:
        lines = await fleet.start()
    except FleetError as exc:
        print(f"uav-sim: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    for line in lines:
        print(line, flush=True)
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, fleet.stop)
    try:
        await fleet.run(duration)
    finally:
        c = fleet.counters()
        await fleet.close()
        episode = f"{fleet.steps} steps" if fleet.started else "episode not started: the fleet never deployed"
        old = c["refused_old_timestamp"] + c["refused_old_new_stream"]
        unsigned = c["refused_signature"] - old - c["refused_replayed"] - c["refused_bad_signature"]
        log.info("stopped at t=%.1f s (%s); targets on time %d, late %d; sent %d; datagrams %d, accepted %d, "
                 "malformed %d, unknown %d, other system %d, refused signature %d (unsigned %d, replayed %d, "
                 "old %d, bad %d), handler errors %d, socket errors %d, peers refused %d, expired %d",
                 fleet.vehicle_s, episode, fleet.targets_on_time, fleet.targets_late, c["sent"], c["datagrams"],
                 c["accepted"], c["malformed"], c["unknown"], c["other_system"], c["refused_signature"], unsigned,
                 c["refused_replayed"], old, c["refused_bad_signature"], c["handler_errors"], c["socket_errors"],
                 c["peers_refused"], c["peers_expired"])


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, format="%(name)s: %(message)s")
    if args.out:
        log.warning("--out is deprecated: it is --gcs now (one endpoint for the whole fleet)")
    try:
        scenario = scenario_from_args(args)
        n = scenario.uav.count
        sysids = _checked_sysids(args, n)
        key = signing_key_option(args.signing_key)
        if args.record is not None:
            check_output_file(args.record, "--record")
        fleet = SimFleet(scenario, host=args.host, base_port=args.base_port, port_stride=args.port_stride,
                         sysids=sysids, speedup=args.speedup, lockstep=args.lockstep, gcs=args.gcs + args.out,
                         signing_key=key, record=args.record, seed=args.seed, tlog_dir=args.tlog_dir)
    except (ScenarioError, FleetError, ValueError, OSError) as exc:
        print(f"uav-sim: {exc}", file=sys.stderr)
        return 2
    try:
        asyncio.run(_serve(fleet, args.duration))
    except SystemExit as exc:
        return int(exc.code or 0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
