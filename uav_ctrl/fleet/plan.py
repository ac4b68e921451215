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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mavlink_common.ports import DEFAULT_BASE_PORT, PORT_STRIDE
from policies.checkpoint import CheckpointError, shipped_policy_path

from ..bus import check_fleet
from ..policy import AgentPolicy
from .identity import new_fleet_name
from .option_checks import (
    agents_policy,
    check_bus,
    check_gcs,
    check_keys,
    check_sitl,
    check_vehicles,
    default_out,
    make_out,
    positive,
    resolve_world,
)
from .options import DEFAULT_SPEEDUP, DEFAULT_UAVS, DEFAULT_VIEW_PORT, OptionError, parser
from .ports import check_web, free_port_block, pick_base_port, udp_port_free

# The options, ports and checks are modules of their own; their names stay importable from here.
__all__ = ["DEFAULT_BASE_PORT", "DEFAULT_VIEW_PORT", "PORT_STRIDE", "FleetPlan", "OptionError", "check_web",
           "free_port_block", "make_plan", "parser", "udp_port_free"]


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


def make_plan(args: argparse.Namespace) -> FleetPlan:
    """Check every option and decide everything; raises :class:`OptionError` naming the option. Starts nothing;
    the run folder is created last, once everything else passed."""
    notes: list[str] = []
    sitl, sitl_defaults, vehicles, payload = _check_links(args)
    if args.uavs is not None and not 1 <= args.uavs <= 255:
        raise OptionError(f"--uavs {args.uavs}: allowed 1..255 (one MAVLink system id each)")
    duration_s = positive("--duration", args.duration)
    speedup = positive("--speedup", DEFAULT_SPEEDUP if args.speedup is None else args.speedup)
    bus = check_bus(args.bus, check_keys(args.bus_key, args.signing_key))
    gcs = [check_gcs(text) for text in args.gcs]

    if args.seed is not None and args.seed < 0:
        raise OptionError(f"--seed {args.seed}: allowed a non-negative integer (the simulated world's seed)")
    fleet = new_fleet_name() if args.fleet is None else args.fleet
    try:
        check_fleet(fleet)
    except ValueError as exc:
        raise OptionError(f"--fleet {fleet!r}: {exc}") from None

    n, policy, policy_path = _fleet_policy(args, vehicles, payload)
    scenario = _fleet_world(args, policy, policy_path, vehicles, payload)
    dt_s = policy.dt_s
    if duration_s < dt_s:
        raise OptionError(f"--duration {duration_s:g}: shorter than one decision step ({dt_s:g} s)")

    out, web = _out_and_web(args)
    offsets = (0, 1) if sitl is not None else (0,)  # SITL: the agent's port, then the payload world's
    base_port = None if vehicles is not None else pick_base_port(args.base_port, n, notes, offsets)
    make_out(out)
    return FleetPlan(uavs=n, duration_s=duration_s, dt_s=dt_s, speedup=speedup if vehicles is None else 1.0,
                     lockstep=bool(args.lockstep), bus=bus, bus_key=args.bus_key, signing_key=args.signing_key,
                     policy=policy_path, scenario=scenario, seed=0 if args.seed is None else args.seed, out=out,
                     base_port=base_port, vehicles=vehicles, status=args.status, notes=notes,
                     gcs=gcs, sitl=sitl, sitl_defaults=sitl_defaults,
                     payload=payload, take_over=args.take_over, fleet=fleet,
                     base_port_auto=args.base_port is None and base_port is not None, web=web)


def _check_links(args: argparse.Namespace) -> tuple[Path | None, tuple[Path, ...], list[str] | None, list[str] | None]:
    """``(sitl, sitl_defaults, vehicles, payload)``: what the agents fly, and the options that go with it."""
    sitl, sitl_defaults = check_sitl(args) if args.sitl is not None else (None, ())
    vehicles = check_vehicles(args.vehicles) if args.vehicles is not None else None
    payload = check_vehicles(args.payload, "--payload") if args.payload is not None else None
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
    return sitl, sitl_defaults, vehicles, payload


def _fleet_policy(args: argparse.Namespace, vehicles: list[str] | None,
                  payload: list[str] | None) -> tuple[int, AgentPolicy, Path]:
    """``(uavs, policy, its path)``: --policy (its fleet size), or the shipped one for --uavs (or the vehicles)."""
    if args.policy is not None:
        try:
            policy = agents_policy(args.policy)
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
            policy = agents_policy(policy_path)
            if policy.n_agents != n:
                raise CheckpointError(f"{policy_path} is a policy for {policy.n_agents} UAVs, not {n}")
        except CheckpointError as exc:
            raise OptionError(f"--uavs {n}: {exc}; or pass --policy FILE") from None
    if vehicles is not None and len(vehicles) != n:
        raise OptionError(f"--vehicles names {len(vehicles)} vehicles but the fleet has {n} UAVs (--uavs or the "
                          "policy); name one address per UAV")
    if payload is not None and len(payload) != n:
        raise OptionError(f"--payload names {len(payload)} links but the fleet has {n} UAVs; name one per vehicle")
    return n, policy, policy_path


def _fleet_world(args: argparse.Namespace, policy: AgentPolicy, policy_path: Path, vehicles: list[str] | None,
                 payload: list[str] | None) -> dict[str, Any]:
    """The world the vehicles fly: the policy's stored scenario, with --setup, --scenario and --set applied."""
    scenario = dict(policy.scenario)  # the agents' loader checked it: a mapping with what they need
    if args.setup is not None or args.scenario is not None or args.overrides:
        if vehicles is not None and payload is None:
            raise OptionError("--setup, --scenario and --set shape the world of the built-in vehicles or the payload "
                              "world; with --vehicles alone there is none (give --payload too)")
        scenario = resolve_world(policy_path, args.setup, args.scenario, args.overrides)
    return scenario


def _out_and_web(args: argparse.Namespace) -> tuple[Path, tuple[str, int] | None]:
    """The run folder (not created yet) and the live map's address, both checked."""
    out = args.out if args.out is not None else default_out()
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise OptionError(f"--out {out}: exists and is not an empty folder; choose a new one")
    if args.web_public and args.web is None:
        raise OptionError("--web-public allows a --web HOST that is not loopback: give --web [HOST:]PORT too")
    web = check_web(args.web, args.web_public) if args.web is not None else None
    return out, web
