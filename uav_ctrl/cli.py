"""``uav-agent`` (also ``python -m uav_ctrl``): the MAD-DDQN agent daemon of one UAV, flying it over MAVLink."""

from __future__ import annotations

import argparse
import asyncio
import logging
import re
import sys
from pathlib import Path
from urllib.parse import urlsplit

from mavlink_common.link import LinkError, parse_address, read_signing_key
from mavlink_common.outputs import check_output_file
from mavlink_common.version import add_version_argument

from .agent import Agent, AgentOptions
from .bus import DEFAULT_FLEET, check_fleet, open_bus, read_bus_key
from .bus.table import DEFAULT_MAX_AGE_S
from .checks import OptionError, check_bus_opens, check_udpin, naming
from .policy import CheckpointError, load_agent_policy, resolve_policy_path

__all__ = ["main", "options_from_args", "parse_args"]

log = logging.getLogger("uav-agent")

DEFAULT_UAVS = 6  # the fleet size of the shipped checkpoint flown without --policy or --uavs


def _origin(text: str) -> tuple[float, float]:
    try:
        lat, lon = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not LAT,LON in degrees") from None
    if not (-90 <= lat <= 90 and -180 <= lon <= 180):
        raise argparse.ArgumentTypeError(f"{text!r}: latitude must lie in [-90, 90], longitude in [-180, 180]")
    return lat, lon


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"{text!r} is not a positive number of seconds")
    return value


def _tries(text: str) -> int:
    if not text.isdigit():
        raise argparse.ArgumentTypeError(f"{text!r} is not a count: give 0 (forever) or a positive integer")
    return int(text)


def _join_negative_values(argv: list[str], options: tuple[str, ...] = ("--origin",)) -> list[str]:
    """``--origin -35.36,149.16`` as ``--origin=-35.36,149.16``: argparse reads a value that starts with '-' and is
    not a plain number as an option."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        if argv[i] in options and i + 1 < len(argv) and re.match(r"^-\d", argv[i + 1]):
            out.append(f"{argv[i]}={argv[i + 1]}")
            i += 2
            continue
        out.append(argv[i])
        i += 1
    return out


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uav-agent", description="MAD-DDQN agent of one UAV: flies its vehicle over "
                                "MAVLink with a DDQN policy and shares its connectivity with its neighbours.")
    add_version_argument(p)
    p.add_argument("--connect", required=True, metavar="ADDRESS",
                   help="vehicle address as pymavlink writes it: udpout:HOST:PORT, udpin:HOST:PORT or tcp:HOST:PORT")
    p.add_argument("--policy", type=Path, metavar="FILE",
                   help="checkpoint (.safetensors) [the shipped one for --uavs]")
    p.add_argument("--uavs", type=int, metavar="N",
                   help=f"fleet size of the shipped checkpoint to fly [{DEFAULT_UAVS}]")
    p.add_argument("--fleet-size", type=int, metavar="N", help="old name of --uavs (deprecated)")
    p.add_argument("--agent-index", type=int, metavar="N",
                   help="network of the stacked checkpoint to fly [system id - 1]")
    p.add_argument("--sysid", type=int, metavar="ID",
                   help="fly only the vehicle with this system id [the first autopilot heard]")
    _add_bus_options(p)
    _add_vehicle_options(p)
    p.add_argument("--log", type=Path, metavar="FILE", help="decision log: one JSON line per decision and event [none]")
    p.add_argument("--summary", type=Path, metavar="FILE",
                   help="JSON summary, refreshed every few seconds and written at exit [none]")
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def _add_bus_options(p: argparse.ArgumentParser) -> None:
    """The neighbour bus: where, which fleet, its key, what counts as fresh."""
    p.add_argument("--bus", default="udp", metavar="URL",
                   help="neighbour bus: udp (multicast 239.255.76.68:14499 on loopback), udp://GROUP:PORT[?iface=IP]"
                        " or mqtt://[USER:PASSWORD@]HOST:PORT [udp]")
    p.add_argument("--fleet", default=DEFAULT_FLEET, metavar="NAME",
                   help="the fleet this agent belongs to on the bus: messages of other fleets are dropped (and "
                        "counted); uav-fleet up gives every run its own [default]")
    p.add_argument("--bus-key", type=Path, metavar="FILE",
                   help="file with the key that signs neighbour messages (HMAC-SHA256); "
                   "without it the bus is open to any local process (a warning says so) [none]")
    p.add_argument("--bus-max-age", type=_positive, default=DEFAULT_MAX_AGE_S, metavar="SECONDS",
                   help="neighbour messages sent longer ago (or further ahead, by the senders' clocks) are refused "
                        f"as expired: replays; hosts need synchronised clocks [{DEFAULT_MAX_AGE_S:g}]")
    p.add_argument("--bus-user", metavar="NAME", help="MQTT user name (or in the URL) [none]")
    p.add_argument("--bus-password-file", type=Path, metavar="FILE",
                   help="MQTT password, read from this file (or in the URL) [none]")
    p.add_argument("--neighbour-timeout", type=_positive, default=2.0, metavar="SECONDS",
                   help="seconds (wall clock) after which a silent neighbour is dropped [2]")
    p.add_argument("--neighbour-wait", type=_positive, default=0.020, metavar="SECONDS",
                   help="a policy that observes its neighbours (spec 2) waits at most this long (wall clock) for "
                        "their messages of the step, and never past the vehicle's next physics tick [0.02]")


def _add_vehicle_options(p: argparse.ArgumentParser) -> None:
    """The vehicle's link and how the agent treats it (signing, frames, take-over, exit, step clock, retries)."""
    p.add_argument("--signing-key", type=Path, metavar="FILE",
                   help="MAVLink 2 signing key file (32 bytes raw, or 64 hex digits) [none: unsigned]")
    p.add_argument("--origin", type=_origin, metavar="LAT,LON",
                   help="latitude,longitude of the area's corner (negative values allowed: --origin -35.36,149.16); "
                        "the vehicle's GPS_GLOBAL_ORIGIN is placed in the area from it [the policy scenario's "
                        "vehicle.home_lat_deg, home_lon_deg]")
    p.add_argument("--take-over", action="store_true",
                   help="switch a vehicle found flying in another mode (BRAKE, LOITER, ...) to GUIDED and fly it; "
                        "without it the agent waits until a pilot or ground station selects GUIDED")
    p.add_argument("--on-exit", choices=("brake", "land"), default="brake", help="mode to leave the vehicle in [brake]")
    p.add_argument("--decide-on", choices=("served", "time"), default="served",
                   help="what closes a world step: the radio payload's SERVED message, or the vehicle clock alone "
                        "(a vehicle without the payload) [served]")
    p.add_argument("--heartbeat-timeout", type=_positive, default=5.0, metavar="SECONDS",
                   help="seconds per heartbeat wait [5]")
    p.add_argument("--connect-tries", type=_tries, default=0, metavar="N",
                   help="heartbeat waits (and refused TCP connects) before giving up (0: forever) [0]")


def options_from_args(args: argparse.Namespace) -> AgentOptions:
    """Check everything that can be checked before the network, naming the option at fault: the address (a udpin
    one bound), the policy as the agent will fly it, keys, the bus (its multicast socket opened), output files."""
    with naming("--connect"):
        check_udpin(parse_address(args.connect))
    if args.agent_index is not None and args.agent_index < 0:
        raise OptionError(f"--agent-index must be 0 or more, got {args.agent_index}")
    if args.sysid is not None and not 1 <= args.sysid <= 255:
        raise OptionError(f"--sysid must lie in 1..255, got {args.sysid}")
    policy = _checked_policy(args)
    with naming("--fleet"):
        check_fleet(args.fleet)
    with naming("--bus-password-file"):
        password = args.bus_password_file.read_text().strip() if args.bus_password_file is not None else None
    with naming("--bus-key"):
        bus_key = read_bus_key(args.bus_key) if args.bus_key else None
    with naming("--bus"):
        check_bus_opens(open_bus(args.bus, own_sysid=1, username=args.bus_user, password=password))
    if urlsplit(args.bus).password is not None:
        log.warning("--bus carries a password, which every user of this host can read (ps); give it with "
                    "--bus-password-file FILE (mode 0600) instead")
    with naming("--signing-key"):
        signing_key = read_signing_key(args.signing_key) if args.signing_key else None
    for option, path in (("--log", args.log), ("--summary", args.summary)):
        if path is not None:
            check_output_file(path, option)
    return AgentOptions(
        connect=args.connect, policy_path=policy, agent_index=args.agent_index, sysid=args.sysid, bus_url=args.bus,
        fleet=args.fleet, bus_max_age_s=args.bus_max_age, bus_key=bus_key, bus_stale_s=args.neighbour_timeout,
        bus_username=args.bus_user, bus_password=password,
        signing_key=signing_key, origin_deg=args.origin, on_exit=args.on_exit, decide_on=args.decide_on,
        log_path=args.log, summary_path=args.summary, heartbeat_timeout_s=args.heartbeat_timeout,
        connect_tries=args.connect_tries, neighbour_wait_s=args.neighbour_wait, take_over=args.take_over)


def _checked_policy(args: argparse.Namespace) -> Path:
    """The policy file, loaded as the agent will fly it (network 0; --agent-index checked against its fleet): a
    damaged one is refused now, not after the vehicle's heartbeat."""
    option, uavs = _uavs_option(args)
    with naming("--policy" if args.policy is not None else f"{option} {uavs}"):
        policy = resolve_policy_path(args.policy, uavs)
        if not policy.is_file():
            raise CheckpointError(f"{policy}: no such file")
        n = load_agent_policy(policy, 0).n_agents
    if args.agent_index is not None and args.agent_index >= n:
        raise OptionError(f"--agent-index {args.agent_index}: agent index {args.agent_index} is outside this "
                          f"{n}-agent policy {policy} (allowed 0..{n - 1})")
    return policy


def _uavs_option(args: argparse.Namespace) -> tuple[str, int]:
    """The fleet size and the option that gave it: --uavs, or its old name --fleet-size, or the default."""
    if args.uavs is not None:
        if args.fleet_size is not None and args.fleet_size != args.uavs:
            raise OptionError(f"--uavs {args.uavs} and --fleet-size {args.fleet_size} (its old name) disagree: give "
                              "--uavs only")
        return "--uavs", args.uavs
    if args.fleet_size is not None:
        return "--fleet-size", args.fleet_size
    return "--uavs", DEFAULT_UAVS


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line as ``uav-agent`` reads it (``--origin -35.36,149.16`` included)."""
    return _parser().parse_args(_join_negative_values(sys.argv[1:] if argv is None else list(argv)))


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s uav-agent: %(message)s", datefmt="%H:%M:%S")
    try:
        opts = options_from_args(args)
    except (LinkError, CheckpointError, ValueError, OSError) as exc:
        print(f"uav-agent: {exc}", file=sys.stderr)  # one line: a refusal says only what is wrong
        return 2
    if args.fleet_size is not None:
        log.warning("--fleet-size is deprecated: it is --uavs now (the same fleet size as uav-fleet and uav-sim)")
    try:
        return asyncio.run(Agent(opts).run())
    except KeyboardInterrupt:
        return 0


if __name__ == "__main__":
    sys.exit(main())
