"""The options of ``uav-fleet up``, checked and turned into a :class:`FleetPlan` before any process starts.

Everything that can be refused is refused here, naming the option and what is allowed: fleet sizes without a
shipped checkpoint, a policy for another fleet size or one the agents would refuse, busy vehicle ports, unknown
bus URLs or a bus whose multicast socket does not open, vehicle addresses that are not MAVLink addresses (or udpin
ones that cannot be bound), options that only apply to the built-in vehicles, a seed the world does not take, a run
folder that is not empty or cannot be created (the last check: the folder exists once the plan is made), a live
map (``--web``) on a busy port or, without ``--web-public``, on an address that is not loopback.
"""

from __future__ import annotations

import argparse
import errno
import ipaddress
import json
import math
import os
import socket
import subprocess
import sys
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

from mavlink_common.link import LinkError, parse_address, parse_udp_endpoint, read_signing_key
from mavlink_common.outputs import OutputError, check_output_folder
from mavlink_common.ports import DEFAULT_BASE_PORT, PORT_STRIDE
from mavlink_common.version import add_version_argument
from policies.checkpoint import CheckpointError, shipped_policy_path

from ..bus import check_fleet, open_bus, read_bus_key
from ..checks import check_bus_opens, check_udpin
from ..policy import AgentPolicy, load_agent_policy
from .identity import new_fleet_name

__all__ = ["DEFAULT_BASE_PORT", "DEFAULT_VIEW_PORT", "PORT_STRIDE", "FleetPlan", "OptionError", "check_web",
           "free_port_block", "make_plan", "parser", "udp_port_free"]

DEFAULT_UAVS = 6
DEFAULT_SPEEDUP = 10.0
DEFAULT_DURATION_S = 300.0      # s of vehicle time from the release
DEFAULT_VIEW_PORT = 8765        # TCP port of `uav-fleet view`'s page when --web is not given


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
    vehicles: list[str] | None    # addresses of running vehicles, or None for uav-sim or SITL
    status: bool
    gcs: list[str] = field(default_factory=list)  # udp:HOST:PORT that uav-sim's ground-station endpoint streams to
    notes: list[str] = field(default_factory=list)
    sitl: Path | None = None      # the arducopter binary of --sitl
    sitl_defaults: tuple[Path, ...] = ()  # SITL parameter files applied before the payload world's
    payload: list[str] | None = None  # with --vehicles: the payload world's link to each vehicle (--payload)
    take_over: bool = False
    fleet: str = "default"        # the fleet's name on the bus (--fleet, or a new one per run)
    base_port_auto: bool = False  # base_port was picked here (not --base-port): the launcher may move on from it
    web: tuple[str, int] | None = None  # (host, TCP port) of the live map (--web), or None

    @property
    def builtin(self) -> bool:
        """The built-in vehicles (uav-sim), which carry the world themselves."""
        return self.vehicles is None and self.sitl is None

    @property
    def payload_world(self) -> bool:
        """A payload world (uav-payload) runs the users and the radio for autopilots flown elsewhere."""
        return self.sitl is not None or self.payload is not None

    @property
    def has_record(self) -> bool:
        return self.builtin or self.payload_world

    @property
    def target_steps(self) -> int:
        return max(1, round(self.duration_s / self.dt_s))


# -- options ---------------------------------------------------------------------------------------------------
def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uav-fleet", description="Fly a fleet of MAD-DDQN agents over MAVLink.")
    add_version_argument(p)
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
    up.add_argument("--bus-key", type=Path, metavar="FILE",
                    help="sign neighbour messages (HMAC-SHA256) with this key [a new key per run, bus.key in the run "
                         "folder]")
    up.add_argument("--fleet", metavar="NAME",
                    help="the fleet's name on the bus: its agents drop every other fleet's messages [a new name per "
                         "run, run-XXXXXXXX]")
    up.add_argument("--signing-key", type=Path, metavar="FILE", help="MAVLink 2 signing key of every link")
    up.add_argument("--policy", type=Path, metavar="FILE", help="checkpoint to fly [the shipped one for --uavs]")
    up.add_argument("--seed", type=int, metavar="S", help="seed of the simulated world [0]")
    up.add_argument("--setup", metavar="letter|authors",
                    help="set-up overlay of the world the vehicles fly (authors: one fixed map of static users, fixed "
                         "starts) [none: the policy's stored scenario]")
    up.add_argument("--scenario", type=Path, metavar="FILE",
                    help="scenario YAML applied over the policy's stored scenario [none]")
    up.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="one value of the world, e.g. --set radio.tx_power_dbm=23 (repeatable); a world the policy "
                         "cannot fly (another uav.count, bounds outside its own, another step) is refused")
    up.add_argument("--out", type=Path, metavar="DIR", help="run folder [runs/fleet-YYYYmmdd-HHMMSS]")
    up.add_argument("--base-port", type=int, metavar="PORT",
                    help=f"UDP port of uav-sim's first vehicle, +{PORT_STRIDE} per vehicle [{DEFAULT_BASE_PORT}, or "
                    "the next free block]")
    up.add_argument("--vehicles", metavar="ADDRESS,...", help="fly vehicles that are already running (udpout:HOST:"
                    "PORT, udpin:HOST:PORT or tcp:HOST:PORT), one agent each, instead of starting uav-sim")
    up.add_argument("--sitl", type=Path, metavar="PATH",
                    help="fly ArduPilot SITL: start one instance of this arducopter binary per UAV (its home where "
                         "the environment starts that UAV, MAVLink on loopback only) and the payload world")
    up.add_argument("--sitl-defaults", type=Path, action="append", metavar="FILE",
                    help="SITL parameter file applied first (repeatable) [copter.parm next to the binary, if any]")
    up.add_argument("--payload", metavar="ADDRESS,...",
                    help="with --vehicles: a second link to each vehicle (e.g. SITL's SERIAL1, tcp:127.0.0.1:5762) "
                         "for the payload world, which then serves the users of the scenario to these vehicles")
    up.add_argument("--take-over", action="store_true",
                    help="agents switch a vehicle found flying in another mode (BRAKE, LOITER) to GUIDED")
    up.add_argument("--gcs", action="append", default=[], metavar="udp:HOST:PORT",
                    help="a ground station listening at this address, e.g. QGroundControl on udp:127.0.0.1:14550: "
                         "with uav-sim the whole fleet streams there from one socket, which routes what comes back "
                         "to the vehicle each message names (repeatable); with --sitl once (SERIAL2)")
    up.add_argument("--no-status", dest="status", action="store_false", help="no live table or periodic lines")
    _web_options(up, "serve a live map of the fleet at http://HOST:PORT/ while it flies (HOST 127.0.0.1 unless "
                 "given; PORT 0: any free port)")
    up.add_argument("-v", "--verbose", action="store_true", help="debug log lines (and agents started with -v)")
    view = sub.add_parser("view", help="replay a run folder (or watch one being written) on a map in the browser",
                          description="Serve the live map's page for a run folder: a finished run is replayed (play, "
                          "pause, a step slider); a run still being written is shown as it flies.")
    view.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="a run folder of uav-fleet up (--out)")
    _web_options(view, f"where to serve the page [127.0.0.1:{DEFAULT_VIEW_PORT}; PORT 0: any free port]")
    view.add_argument("-v", "--verbose", action="store_true", help="debug log lines")
    return p


def _web_options(p: argparse.ArgumentParser, text: str) -> None:
    p.add_argument("--web", metavar="[HOST:]PORT", help=text)
    p.add_argument("--web-public", action="store_true",
                   help="allow a --web HOST that is not a loopback address (the page has no login: whoever reaches "
                        "it sees the fleet)")


def _positive(option: str, value: float) -> float:
    if not math.isfinite(value) or value <= 0:
        raise OptionError(f"{option} must be a positive finite number, got {value}")
    return value


def _check_bus(text: str, key: bytes | None) -> str:
    """The agents' own URL parser judges (one definition); ``mqtt`` alone means a private broker for the run."""
    if text == "mqtt":
        return text
    try:
        bus = open_bus(text, own_sysid=1, key=key)  # builds, does not open: checks the URL only
    except ValueError as exc:
        raise OptionError(f"--bus {text}: {exc}; or 'mqtt' (a private mosquitto started for this run)") from None
    try:
        check_bus_opens(bus)  # a UDP bus's multicast socket, opened and closed: the interface is this host's
    except OSError as exc:
        raise OptionError(f"--bus {text}: {exc.strerror or exc}") from None
    return text


def _check_vehicles(text: str, option: str = "--vehicles") -> list[str]:
    addresses = [a.strip() for a in text.split(",") if a.strip()]
    if not addresses:
        raise OptionError(f"{option} needs at least one address (udpout:HOST:PORT, udpin:HOST:PORT, tcp:HOST:PORT)")
    parsed = []
    for address in addresses:
        try:
            parsed.append(parse_address(address))  # the agent's parser: what it accepts, and nothing else
        except LinkError as exc:
            raise OptionError(f"{option}: {exc}") from None
    if len(set(addresses)) != len(addresses):
        raise OptionError(f"{option} names a vehicle twice: {text}; each needs its own link")
    for address in parsed:
        try:
            check_udpin(address)  # bound and closed, as the agent (or the payload world) will bind it
        except OSError as exc:
            raise OptionError(f"{option}: {exc.strerror or exc}") from None
    return addresses


def _check_sitl(args: argparse.Namespace) -> tuple[Path, tuple[Path, ...]]:
    from .sitl import default_sitl_defaults

    binary = args.sitl.expanduser().resolve()
    if not binary.is_file() or not os.access(binary, os.X_OK):
        raise OptionError(f"--sitl {args.sitl}: not an executable file; give the path of ArduPilot's SITL "
                          "arducopter (build it with ./waf configure --board sitl && ./waf copter: build/sitl/bin/"
                          "arducopter)")
    for option, value in (("--vehicles", args.vehicles), ("--lockstep", args.lockstep),
                          ("--signing-key", args.signing_key), ("--payload", args.payload)):
        if value is not None:
            raise OptionError(f"{option} cannot be used with --sitl (SITL keeps its own clock; its signing is set up "
                              "by SETUP_SIGNING, which --sitl does not do; --vehicles and --payload name vehicles "
                              "that are already running)")
    if len(args.gcs) > 1:
        raise OptionError("--sitl streams to one ground station (SITL's SERIAL2): give --gcs once")
    defaults = args.sitl_defaults if args.sitl_defaults else default_sitl_defaults(binary)
    for path in defaults:
        if not path.is_file():
            raise OptionError(f"--sitl-defaults {path}: no such file")
    return binary, tuple(p.resolve() for p in defaults)


def _check_keys(bus_key: Path | None, signing_key: Path | None) -> bytes | None:
    """Read both key files as the agents will (so a bad one is refused now); returns the bus key."""
    try:
        key = read_bus_key(bus_key) if bus_key is not None else None
    except ValueError as exc:
        raise OptionError(f"--bus-key {bus_key}: {exc}") from None
    if signing_key is not None:
        try:
            read_signing_key(signing_key)
        except OSError as exc:
            raise OptionError(f"--signing-key {signing_key}: {exc.strerror or exc}") from None
        except LinkError as exc:
            raise OptionError(f"--signing-key {signing_key}: {exc}") from None
    return key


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


def _pick_base_port(explicit: int | None, n: int, notes: list[str], offsets: tuple[int, ...] = (0,)) -> int:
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


def _default_out() -> Path:
    stem = Path("runs") / f"fleet-{datetime.now():%Y%m%d-%H%M%S}"
    out, k = stem, 1
    while out.exists():
        k += 1
        out = stem.with_name(f"{stem.name}-{k}")
    return out


def make_plan(args: argparse.Namespace) -> FleetPlan:
    """Check every option and decide everything; raises :class:`OptionError` naming the option. Starts nothing;
    the run folder is created last, once everything else passed."""
    notes: list[str] = []
    sitl, sitl_defaults = _check_sitl(args) if args.sitl is not None else (None, ())
    vehicles = _check_vehicles(args.vehicles) if args.vehicles is not None else None
    payload = _check_vehicles(args.payload, "--payload") if args.payload is not None else None
    if payload is not None and vehicles is None:
        raise OptionError("--payload names the payload world's links to vehicles that are already running: give "
                          "--vehicles too")
    if vehicles is not None:
        for option, value in (("--speedup", args.speedup), ("--lockstep", args.lockstep),
                              ("--base-port", args.base_port), ("--seed", None if payload else args.seed),
                              ("--gcs", args.gcs or None)):
            if value is not None:
                raise OptionError(f"{option} sets up the built-in vehicles (uav-sim); it cannot be used with "
                                  "--vehicles, which flies vehicles that are already running")
    if args.uavs is not None and not 1 <= args.uavs <= 255:
        raise OptionError(f"--uavs {args.uavs}: allowed 1..255 (one MAVLink system id each)")
    duration_s = _positive("--duration", args.duration)
    speedup = _positive("--speedup", DEFAULT_SPEEDUP if args.speedup is None else args.speedup)
    bus = _check_bus(args.bus, _check_keys(args.bus_key, args.signing_key))
    gcs = [_check_gcs(text) for text in args.gcs]

    if args.seed is not None and args.seed < 0:
        raise OptionError(f"--seed {args.seed}: allowed a non-negative integer (the simulated world's seed)")
    fleet = new_fleet_name() if args.fleet is None else args.fleet
    try:
        check_fleet(fleet)
    except ValueError as exc:
        raise OptionError(f"--fleet {fleet!r}: {exc}") from None

    if args.policy is not None:
        try:
            policy = _agents_policy(args.policy)
        except CheckpointError as exc:  # it names the file
            raise OptionError(f"--policy: {exc}") from None
        n = policy.n_agents
        if args.uavs is not None and args.uavs != n:
            raise OptionError(f"--uavs {args.uavs} does not match --policy {args.policy}, a policy for {n} UAVs; "
                              f"pass --uavs {n} or a policy for {args.uavs}")
        policy_path = args.policy.resolve()
    else:
        n = args.uavs or (len(vehicles) if vehicles else DEFAULT_UAVS)
        try:
            policy_path = shipped_policy_path(n)
            policy = _agents_policy(policy_path)
            if policy.n_agents != n:
                raise CheckpointError(f"{policy_path} is a policy for {policy.n_agents} UAVs, not {n}")
        except CheckpointError as exc:
            raise OptionError(f"--uavs {n}: {exc}; or pass --policy FILE") from None
    if vehicles is not None and len(vehicles) != n:
        raise OptionError(f"--vehicles names {len(vehicles)} vehicles but the fleet has {n} UAVs (--uavs or the "
                          "policy); name one address per UAV")
    if payload is not None and len(payload) != n:
        raise OptionError(f"--payload names {len(payload)} links but the fleet has {n} UAVs; name one per vehicle")

    scenario = dict(policy.scenario)  # the agents' loader checked it: a mapping with what they need
    if args.setup is not None or args.scenario is not None or args.overrides:
        if vehicles is not None and payload is None:
            raise OptionError("--setup, --scenario and --set shape the world of the built-in vehicles or the payload "
                              "world; with --vehicles alone there is none (give --payload too)")
        scenario = _resolve_world(policy_path, args.setup, args.scenario, args.overrides)
    dt_s = policy.dt_s
    if duration_s < dt_s:
        raise OptionError(f"--duration {duration_s:g}: shorter than one decision step ({dt_s:g} s)")

    out = args.out if args.out is not None else _default_out()
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise OptionError(f"--out {out}: exists and is not an empty folder; choose a new one")
    if args.web_public and args.web is None:
        raise OptionError("--web-public allows a --web HOST that is not loopback: give --web [HOST:]PORT too")
    web = check_web(args.web, args.web_public) if args.web is not None else None
    offsets = (0, 1) if sitl is not None else (0,)  # SITL: the agent's port, then the payload world's
    base_port = None if vehicles is not None else _pick_base_port(args.base_port, n, notes, offsets)
    _make_out(out)
    return FleetPlan(uavs=n, duration_s=duration_s, dt_s=dt_s, speedup=speedup if vehicles is None else 1.0,
                     lockstep=bool(args.lockstep), bus=bus, bus_key=args.bus_key, signing_key=args.signing_key,
                     policy=policy_path, scenario=scenario, seed=0 if args.seed is None else args.seed, out=out,
                     base_port=base_port, vehicles=vehicles, status=args.status, notes=notes,
                     gcs=gcs, sitl=sitl, sitl_defaults=sitl_defaults,
                     payload=payload, take_over=args.take_over, fleet=fleet,
                     base_port_auto=args.base_port is None and base_port is not None, web=web)


def _resolve_world(policy: Path, setup: str | None, scenario: Path | None, overrides: list[str]) -> dict[str, Any]:
    """The policy's scenario with --setup, --scenario and --set applied, checked by the world's own code and against
    the policy (``python -m policies.fleet_queries.world_check``, a process: uav_ctrl does not import the world's
    code)."""
    argv = [sys.executable, "-m", "policies.fleet_queries.world_check", "--policy", str(policy)]
    argv += ["--setup", setup] if setup is not None else []
    argv += ["--scenario", str(scenario)] if scenario is not None else []
    for text in overrides:
        argv += ["--set", text]
    try:
        done = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    except (OSError, subprocess.SubprocessError) as exc:
        raise OptionError(f"--setup/--scenario/--set: the world could not be checked: {exc}") from None
    if done.returncode != 0:
        lines = [line for line in done.stderr.splitlines() if line.strip()]
        why = lines[-1].removeprefix("python -m policies.fleet_queries.world_check: error: ") if lines else "refused"
        raise OptionError(f"--setup/--scenario/--set: {why}")
    return json.loads(done.stdout)


def _agents_policy(path: Path) -> AgentPolicy:
    """The policy as each agent will load it (network 0 stands for all: the index is checked against the fleet
    size, which the plan makes right): whatever an agent would refuse at its start is refused here."""
    return load_agent_policy(path, 0)


def _make_out(out: Path) -> None:
    """Create the run folder: the last check, so that a plan refused for another reason leaves nothing behind."""
    try:
        check_output_folder(out, "--out")
    except OutputError as exc:
        raise OptionError(str(exc)) from None


def _check_gcs(text: str) -> str:
    try:
        host, port = parse_udp_endpoint(text)
    except LinkError as exc:
        raise OptionError(f"--gcs: {exc}") from None
    return f"udp:{host}:{port}"
