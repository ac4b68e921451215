"""The options of ``uav-fleet up``, checked and turned into a :class:`FleetPlan` before any process starts.

Everything that can be refused is refused here, naming the option and what is allowed: fleet sizes without a
shipped checkpoint, a policy for another fleet size, busy vehicle ports, unknown bus URLs, vehicle addresses that
are not MAVLink addresses, options that only apply to the built-in vehicles, a run folder that is not empty.
"""

from __future__ import annotations

import argparse
import math
import socket
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from policies.checkpoint import CheckpointError, load_policy, shipped_policy_path

from ..bus import open_bus, read_bus_key
from ..link import LinkError, parse_address, read_signing_key

__all__ = ["DEFAULT_BASE_PORT", "PORT_STRIDE", "FleetPlan", "OptionError", "make_plan", "parser", "redact_url"]

DEFAULT_UAVS = 6
DEFAULT_SPEEDUP = 10.0
DEFAULT_DURATION_S = 300.0      # s of vehicle time from the release
DEFAULT_BASE_PORT = 14560       # ArduPilot SITL's first vehicle, as uav-sim
PORT_STRIDE = 10                # ports between vehicles, as SITL instances


class OptionError(ValueError):
    """An option that cannot be flown, with what is allowed."""


@dataclass(frozen=True)
class FleetPlan:
    """Everything ``up`` will do, decided and checked before any process starts."""

    uavs: int
    duration_s: float
    dt_s: float
    speedup: float
    lockstep: bool
    bus: str                      # "udp", "udp://GROUP:PORT", "mqtt" (private broker) or "mqtt://..."
    bus_key: Path | None
    signing_key: Path | None
    policy: Path
    scenario: dict[str, Any] | None
    seed: int
    out: Path
    base_port: int | None         # None with --vehicles
    vehicles: list[str] | None    # addresses of running vehicles, or None for uav-sim
    status: bool
    gcs: list[str] = field(default_factory=list)  # udp:HOST:PORT that uav-sim also streams to (--out)
    notes: list[str] = field(default_factory=list)

    @property
    def target_steps(self) -> int:
        return max(1, round(self.duration_s / self.dt_s))


# -- options ---------------------------------------------------------------------------------------------------
def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uav-fleet", description="Fly a fleet of MAD-DDQN agents over MAVLink.")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    up = sub.add_parser("up", help="start the vehicles (uav-sim) and one uav-agent per UAV, show the fleet, keep "
                        "the run folder", description="Fly a fleet: uav-sim and one uav-agent per UAV, a live "
                        "status table, and a run folder with the logs, summary.json and plots.")
    up.add_argument("--uavs", type=int, metavar="N",
                    help=f"fleet size [{DEFAULT_UAVS}, or the --policy's, or the number of --vehicles]")
    up.add_argument("--duration", type=float, default=DEFAULT_DURATION_S, metavar="SECONDS",
                    help=f"vehicle time of the episode from the release [{DEFAULT_DURATION_S:.0f}]")
    up.add_argument("--speedup", type=float, metavar="X",
                    help=f"vehicle time per wall second of uav-sim [{DEFAULT_SPEEDUP:g}]")
    up.add_argument("--lockstep", action="store_true", default=None,
                    help="uav-sim advances a world step once every agent has sent its target")
    up.add_argument("--bus", default="udp", metavar="URL",
                    help="neighbour bus: udp (multicast on loopback), udp://GROUP:PORT, mqtt (a private mosquitto), "
                    "mqtt://[USER:PASS@]HOST:PORT [udp]")
    up.add_argument("--bus-key", type=Path, metavar="FILE", help="sign neighbour messages (HMAC-SHA256) with this key")
    up.add_argument("--signing-key", type=Path, metavar="FILE", help="MAVLink 2 signing key of every link")
    up.add_argument("--policy", type=Path, metavar="FILE", help="checkpoint to fly [the shipped one for --uavs]")
    up.add_argument("--seed", type=int, metavar="S", help="seed of the simulated world [0]")
    up.add_argument("--out", type=Path, metavar="DIR", help="run folder [runs/fleet-YYYYmmdd-HHMMSS]")
    up.add_argument("--base-port", type=int, metavar="PORT",
                    help=f"UDP port of uav-sim's first vehicle, +{PORT_STRIDE} per vehicle [{DEFAULT_BASE_PORT}, or "
                    "the next free block]")
    up.add_argument("--vehicles", metavar="ADDRESS,...", help="fly vehicles that are already running (udpout:HOST:"
                    "PORT, udpin:HOST:PORT or tcp:HOST:PORT), one agent each, instead of starting uav-sim")
    up.add_argument("--gcs", action="append", default=[], metavar="udp:HOST:PORT",
                    help="also stream every vehicle to this ground station address, e.g. QGroundControl on "
                         "udp:127.0.0.1:14550 (repeatable; uav-sim's --out)")
    up.add_argument("--no-status", dest="status", action="store_false", help="no live table or periodic lines")
    up.add_argument("-v", "--verbose", action="store_true", help="debug log lines (and agents started with -v)")
    return p


def _positive(option: str, value: float) -> float:
    if not math.isfinite(value) or value <= 0:
        raise OptionError(f"{option} must be a positive finite number, got {value}")
    return value


def _check_bus(text: str, key: bytes | None) -> str:
    """The agents' own URL parser judges (one definition); ``mqtt`` alone means a private broker for the run."""
    if text == "mqtt":
        return text
    try:
        open_bus(text, own_sysid=1, key=key)  # builds, does not open: checks the URL only
    except ValueError as exc:
        raise OptionError(f"--bus {text}: {exc}; or 'mqtt' (a private mosquitto started for this run)") from None
    return text


def _check_vehicles(text: str) -> list[str]:
    addresses = [a.strip() for a in text.split(",") if a.strip()]
    if not addresses:
        raise OptionError("--vehicles needs at least one address (udpout:HOST:PORT, udpin:HOST:PORT, tcp:HOST:PORT)")
    for address in addresses:
        try:
            parse_address(address)  # the agent's parser: what it accepts, and nothing else
        except LinkError as exc:
            raise OptionError(f"--vehicles: {exc}") from None
    if len(set(addresses)) != len(addresses):
        raise OptionError(f"--vehicles names a vehicle twice: {text}; each agent needs its own vehicle")
    return addresses


def _check_keys(bus_key: Path | None, signing_key: Path | None) -> bytes | None:
    """Read both key files as the agents will (so a bad one is refused now); returns the bus key."""
    try:
        key = read_bus_key(bus_key) if bus_key is not None else None
    except ValueError as exc:
        raise OptionError(f"--bus-key {bus_key}: {exc}") from None
    if signing_key is not None:
        try:
            read_signing_key(signing_key)
        except (LinkError, OSError) as exc:
            raise OptionError(f"--signing-key {signing_key}: {exc}") from None
    return key


def _busy_udp_port(base: int, n: int) -> int | None:
    """The first of the fleet's UDP ports (``base + i * PORT_STRIDE``) that is taken on 127.0.0.1, or None."""
    for i in range(n):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("127.0.0.1", base + i * PORT_STRIDE))
            except OSError:
                return base + i * PORT_STRIDE
    return None


def _pick_base_port(explicit: int | None, n: int, notes: list[str]) -> int:
    span = (n - 1) * PORT_STRIDE
    if explicit is not None:
        if not 1024 <= explicit <= 65535 - span:
            raise OptionError(f"--base-port {explicit}: {n} vehicles need ports {explicit}..{explicit + span}; "
                              f"allowed: 1024..{65535 - span}")
        busy = _busy_udp_port(explicit, n)
        if busy is not None:
            raise OptionError(f"--base-port {explicit}: UDP port {busy} on 127.0.0.1 is in use (another uav-sim or "
                              f"SITL?); choose another --base-port or leave it out to take a free block")
        return explicit
    block = n * PORT_STRIDE
    for base in range(DEFAULT_BASE_PORT, 65535 - span, block):
        busy = _busy_udp_port(base, n)
        if busy is None:
            if base != DEFAULT_BASE_PORT:
                notes.append(f"UDP ports from {DEFAULT_BASE_PORT} are in use: the vehicles listen on {base}, "
                             f"+{PORT_STRIDE} each (--base-port {base})")
            return base
    raise OptionError("no free block of UDP ports for the vehicles on 127.0.0.1; pass --base-port")


def _default_out() -> Path:
    stem = Path("runs") / f"fleet-{datetime.now():%Y%m%d-%H%M%S}"
    out, k = stem, 1
    while out.exists():
        k += 1
        out = stem.with_name(f"{stem.name}-{k}")
    return out


def make_plan(args: argparse.Namespace) -> FleetPlan:
    """Check every option and decide everything; raises :class:`OptionError` naming the option. Starts nothing."""
    notes: list[str] = []
    vehicles = _check_vehicles(args.vehicles) if args.vehicles is not None else None
    if vehicles is not None:
        for option, value in (("--speedup", args.speedup), ("--lockstep", args.lockstep),
                              ("--base-port", args.base_port), ("--seed", args.seed), ("--gcs", args.gcs or None)):
            if value is not None:
                raise OptionError(f"{option} sets up the built-in vehicles (uav-sim); it cannot be used with "
                                  "--vehicles, which flies vehicles that are already running")
    if args.uavs is not None and not 1 <= args.uavs <= 255:
        raise OptionError(f"--uavs {args.uavs}: allowed 1..255 (one MAVLink system id each)")
    duration_s = _positive("--duration", args.duration)
    speedup = _positive("--speedup", DEFAULT_SPEEDUP if args.speedup is None else args.speedup)
    bus = _check_bus(args.bus, _check_keys(args.bus_key, args.signing_key))

    if args.policy is not None:
        try:
            policy = load_policy(args.policy)
        except CheckpointError as exc:
            raise OptionError(f"--policy {args.policy}: {exc}") from None
        n = policy.n_agents
        if args.uavs is not None and args.uavs != n:
            raise OptionError(f"--uavs {args.uavs} does not match --policy {args.policy}, a policy for {n} UAVs; "
                              f"pass --uavs {n} or a policy for {args.uavs}")
        policy_path = args.policy.resolve()
    else:
        n = args.uavs or (len(vehicles) if vehicles else DEFAULT_UAVS)
        try:
            policy_path = shipped_policy_path(n)
            policy = load_policy(policy_path, n)
        except CheckpointError as exc:
            raise OptionError(f"--uavs {n}: {exc}; or pass --policy FILE") from None
    if vehicles is not None and len(vehicles) != n:
        raise OptionError(f"--vehicles names {len(vehicles)} vehicles but the fleet has {n} UAVs (--uavs or the "
                          "policy); name one address per UAV")

    scenario = policy.metadata.get("scenario")
    scenario = dict(scenario) if isinstance(scenario, dict) else None
    dt_s = float(((scenario or {}).get("episode") or {}).get("dt_s", 1.0))
    if duration_s < dt_s:
        raise OptionError(f"--duration {duration_s:g}: shorter than one decision step ({dt_s:g} s)")

    out = args.out if args.out is not None else _default_out()
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise OptionError(f"--out {out}: exists and is not an empty folder; choose a new one")
    base_port = None if vehicles is not None else _pick_base_port(args.base_port, n, notes)
    return FleetPlan(uavs=n, duration_s=duration_s, dt_s=dt_s, speedup=speedup if vehicles is None else 1.0,
                     lockstep=bool(args.lockstep), bus=bus, bus_key=args.bus_key, signing_key=args.signing_key,
                     policy=policy_path, scenario=scenario, seed=0 if args.seed is None else args.seed, out=out,
                     base_port=base_port, vehicles=vehicles, status=args.status, notes=notes,
                     gcs=[_check_gcs(text) for text in args.gcs])


def _check_gcs(text: str) -> str:
    host, sep, port = text.removeprefix("udp:").removeprefix("udpout:").rpartition(":")
    if not sep or not port.isdigit() or not 0 < int(port) < 65536:
        raise OptionError(f"--gcs {text!r}: allowed udp:HOST:PORT (e.g. udp:127.0.0.1:14550 for QGroundControl)")
    return f"udp:{host or '127.0.0.1'}:{int(port)}"


def redact_url(url: str) -> str:
    parts = urlsplit(url)
    if parts.password:
        return url.replace(f":{parts.password}@", ":***@")
    return url
