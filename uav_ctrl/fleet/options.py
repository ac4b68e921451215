"""The command line of ``uav-fleet``: its declaration, its defaults, and the error that names a refused option."""

from __future__ import annotations

import argparse
from pathlib import Path

from mavlink_common.ports import DEFAULT_BASE_PORT, PORT_STRIDE
from mavlink_common.version import add_version_argument

__all__ = ["DEFAULT_DURATION_S", "DEFAULT_SPEEDUP", "DEFAULT_UAVS", "DEFAULT_VIEW_PORT", "OptionError", "parser"]

DEFAULT_UAVS = 6
DEFAULT_SPEEDUP = 10.0
DEFAULT_DURATION_S = 300.0      # s of vehicle time from the release
DEFAULT_VIEW_PORT = 8765        # TCP port of `uav-fleet view`'s page when --web is not given


class OptionError(ValueError):
    """An option that cannot be flown, with what is allowed."""


def parser() -> argparse.ArgumentParser:
    """``up`` and ``view`` with every option and its help. Over 50 lines: one declaration, an option a statement,
    read top to bottom as ``--help`` prints it."""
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
