"""Each option of ``uav-fleet up`` checked as the process that uses it will take it, so that a refusal comes
before anything starts and names the option: the bus URL and keys by the agents' own parsers, the vehicle
addresses by the agent's link parser (udpin ones bound and closed), SITL's binary and parameter files, the policy
as an agent loads it, the world by the world's own code (a process), and the run folder created last."""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
from datetime import datetime
from pathlib import Path
from typing import Any

from mavlink_common.link import LinkError, parse_address, parse_udp_endpoint, read_signing_key
from mavlink_common.outputs import OutputError, check_output_folder

from ..bus import open_bus, read_bus_key
from ..checks import check_bus_opens, check_udpin
from ..policy import AgentPolicy, load_agent_policy
from .options import OptionError
from .sitl import default_sitl_defaults

__all__ = ["agents_policy", "check_bus", "check_gcs", "check_keys", "check_sitl", "check_vehicles", "default_out",
           "make_out", "positive", "resolve_world"]


def positive(option: str, value: float) -> float:
    if not math.isfinite(value) or value <= 0:
        raise OptionError(f"{option} must be a positive finite number, got {value}")
    return value


def check_bus(text: str, key: bytes | None) -> str:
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


def check_vehicles(text: str, option: str = "--vehicles") -> list[str]:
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


def check_sitl(args: argparse.Namespace) -> tuple[Path, tuple[Path, ...]]:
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


def check_keys(bus_key: Path | None, signing_key: Path | None) -> bytes | None:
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


def default_out() -> Path:
    stem = Path("runs") / f"fleet-{datetime.now():%Y%m%d-%H%M%S}"
    out, k = stem, 1
    while out.exists():
        k += 1
        out = stem.with_name(f"{stem.name}-{k}")
    return out


def resolve_world(policy: Path, setup: str | None, scenario: Path | None, overrides: list[str]) -> dict[str, Any]:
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


def agents_policy(path: Path) -> AgentPolicy:
    """The policy as each agent will load it (network 0 stands for all: the index is checked against the fleet
    size, which the plan makes right): whatever an agent would refuse at its start is refused here."""
    return load_agent_policy(path, 0)


def make_out(out: Path) -> None:
    """Create the run folder: the last check, so that a plan refused for another reason leaves nothing behind."""
    try:
        check_output_folder(out, "--out")
    except OutputError as exc:
        raise OptionError(str(exc)) from None


def check_gcs(text: str) -> str:
    try:
        host, port = parse_udp_endpoint(text)
    except LinkError as exc:
        raise OptionError(f"--gcs: {exc}") from None
    return f"udp:{host}:{port}"
