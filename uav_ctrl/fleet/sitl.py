"""ArduPilot SITL instances for ``uav-fleet up --sitl PATH``: one ``arducopter`` process per UAV, on loopback only.

Vehicle ``i`` (0-based) runs in its own folder ``sitl/vehicle-<i+1>/`` of the run folder (SITL writes
``eeprom.bin`` and ``logs/`` into its working directory) as instance ``-I k + i`` with system id ``i + 1``, ``--home``
where the payload world starts that UAV (the scenario's geodetic origin plus the environment's start x, y), and
``--speedup`` as asked. Its MAVLink links are UDP clients of loopback ports, so that nothing of it listens on
another interface (SITL's own TCP listeners bind 0.0.0.0):

- SERIAL0 ``udpclient:127.0.0.1:<agent port>``: the agent, ``udpin`` there (the drone's companion computer);
- SERIAL1 ``udpclient:127.0.0.1:<agent port + 1>``: the payload world (the drone's radio payload), ``udpin`` there;
- SERIAL2 ``none``, or ``udpclient:HOST:PORT`` of ``--gcs`` (a ground station that listens, as QGroundControl
  on 14550, sees every vehicle).

What still binds every interface is SITL's RC input (UDP 5501 + 10 x instance; no MAVLink there): ``k`` is the
first instance number whose RC ports for the whole fleet are free, so that two fleets on one host do not collide.

Parameters: ``-w`` wipes the instance's eeprom so the defaults files apply: ArduPilot's own SITL ``copter.parm``
(next to the binary, or ``--sitl-defaults``), then the payload world's parameters for the scenario's kinematics.
SITL exits on its own when the process that started it is gone, and the launcher stops it with SIGTERM (SIGKILL
after a timeout) in every case, so no ``arducopter`` outlives a run.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from .ports import udp_port_free

__all__ = ["SITL_PAYLOAD_PORT_OFFSET", "SitlInstance", "default_sitl_defaults", "first_free_instance",
           "payload_address"]

SITL_PAYLOAD_PORT_OFFSET = 1  # the payload world's port: the agent's + 1
SITL_RC_PORT = 5501  # SITL's RC input, UDP on 0.0.0.0, + 10 per instance (ArduPilot's SITL_State)
MAX_INSTANCE = 250


def first_free_instance(n: int) -> int:
    """The first instance number ``k`` whose RC input ports for instances ``k .. k + n - 1`` are all free."""
    for k in range(0, MAX_INSTANCE - n):
        if all(udp_port_free(SITL_RC_PORT + 10 * (k + i), "0.0.0.0") for i in range(n)):
            return k
    raise OSError(f"no {n} free SITL instance numbers (UDP {SITL_RC_PORT} + 10 x instance all taken)")


def payload_address(agent_port: int) -> str:
    """Where the payload world listens for the SITL whose agent listens on ``agent_port`` (its SERIAL1)."""
    return f"udpin:127.0.0.1:{agent_port + SITL_PAYLOAD_PORT_OFFSET}"


def default_sitl_defaults(binary: Path) -> list[Path]:
    """ArduPilot's SITL defaults for a copter, when they lie next to the binary (as in a build's test fixture)."""
    for candidate in (binary.parent / "copter.parm", binary.parent / "default_params" / "copter.parm"):
        if candidate.is_file():
            return [candidate]
    return []


@dataclass(frozen=True)
class SitlInstance:
    index: int  # 0-based vehicle index: system id index + 1
    binary: Path
    folder: Path
    agent_port: int
    home: str  # LAT,LON,ALT,HEADING as SITL's --home takes it
    speedup: float
    defaults: tuple[Path, ...]
    gcs: str | None = None  # HOST:PORT a ground station listens on: SERIAL2 sends there
    instance: int = 0  # SITL's -I

    @property
    def sysid(self) -> int:
        return self.index + 1

    @property
    def payload_port(self) -> int:
        return self.agent_port + SITL_PAYLOAD_PORT_OFFSET

    @property
    def agent_address(self) -> str:
        return f"udpin:127.0.0.1:{self.agent_port}"


    def argv(self) -> list[str]:
        argv = [str(self.binary), "--model", "+", "--speedup", f"{self.speedup:g}", "-I", str(self.instance), "-w",
                "--sysid", str(self.sysid), "--home", self.home,
                "--serial0", f"udpclient:127.0.0.1:{self.agent_port}",
                "--serial1", f"udpclient:127.0.0.1:{self.payload_port}",
                "--serial2", f"udpclient:{self.gcs}" if self.gcs else "none"]
        if self.defaults:
            argv += ["--defaults", ",".join(str(p) for p in self.defaults)]
        return argv
