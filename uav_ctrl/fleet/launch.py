"""The start of ``uav-fleet up``, in order: the run folder's folders, the live map, the bus (a private
mosquitto, a multicast group of the fleet's own, or the one given), the world and its vehicles (uav-sim; or the
payload world and one SITL per UAV; or the payload world for vehicles already running), then one ``uav-agent``
per vehicle.

:class:`LaunchSteps` is a part of :class:`~uav_ctrl.fleet.run.FleetRun` (a mixin): each step sets the run's
children, vehicle addresses and bus as it starts them, and a child that stops early, or a world that does not
come up in time, is a :class:`RunFailure`.
"""

from __future__ import annotations

import logging
import os
import secrets
import sys
import time
from pathlib import Path
from urllib.parse import urlsplit

from mavlink_common.ports import PORT_STRIDE

from ..bus.url import redact_url
from .broker import LocalBroker
from .children import Child, describe_exit
from .identity import fleet_udp_url, split_password, write_secret
from .ports import free_port_block
from .sitl import SitlInstance, first_free_instance, payload_address

__all__ = ["Interrupted", "LaunchSteps", "RunFailure", "SIM_START_TIMEOUT_S", "child_env"]

log = logging.getLogger("uav-fleet")

PORT_RETRIES = 3                # uav-sim starts on a free block taken meanwhile by another launcher
SIM_START_TIMEOUT_S = 30.0      # wall s for uav-sim (or the payload world) to bind its ports
SITL_READY_TIMEOUT_S = 60.0     # wall s for every SITL instance to be heard by the payload world
BROKER_START_TIMEOUT_S = 10.0   # wall s for mosquitto to listen


class RunFailure(RuntimeError):
    """The run cannot go on: a child stopped early, or the fleet never deployed; says which and why."""


class Interrupted(Exception):
    """SIGINT or SIGTERM arrived: stop the fleet."""


def child_env() -> dict[str, str]:
    """The launcher's environment, with this code first on the path so ``-m sim_bridge``/``-m uav_ctrl`` match it."""
    root = str(Path(__file__).resolve().parents[2])  # the folder that holds uav_ctrl/ (this file: uav_ctrl/fleet/)
    path = os.environ.get("PYTHONPATH", "")
    return {**os.environ, "PYTHONPATH": root + (os.pathsep + path if path else ""), "PYTHONUNBUFFERED": "1"}


class LaunchSteps:
    """The steps that start a run's processes; :class:`~uav_ctrl.fleet.run.FleetRun` holds the state they set."""

    def _check_signal(self) -> None:
        if self.signal is not None:
            raise Interrupted

    def _start_all(self) -> None:
        plan = self.plan
        for folder in (self.root, self.logs, self.root / "agents"):
            folder.mkdir(parents=True, exist_ok=True)
        if plan.web is not None:
            self._start_web(*plan.web)
        self._set_up_bus()
        self._check_signal()
        if plan.builtin:
            self._start_sim()
        elif plan.sitl is not None:
            self._start_sitl_fleet()
        elif plan.payload is not None:
            # Not waiting for the payload world to hear them: a SITL started by hand opens its SERIAL1 only once
            # a client is on SERIAL0 (the agent); the payload world tries its TCP links again until they answer.
            self._start_payload(plan.payload, anywhere=True)
        self._check_signal()
        secret = [self.broker.password] if self.broker else [urlsplit(plan.bus).password or ""]
        for j, address in enumerate(self.addresses):
            argv = [sys.executable, "-m", "uav_ctrl", "--connect", address, "--policy", str(plan.policy),
                    "--uavs", str(plan.uavs), "--agent-index", str(j), "--bus", self.bus_url,
                    "--fleet", plan.fleet, "--bus-key", str(self.bus_key),
                    "--log", str(self.decision_log(j)), "--summary", str(self.agent_summary(j))]
            argv += ["--bus-password-file", str(self.bus_password_file)] if self.bus_password_file else []
            argv += ["--signing-key", str(plan.signing_key)] if plan.signing_key else []
            argv += ["--take-over"] if plan.take_over else []
            argv += ["-v"] if self.verbose else []
            child = Child(f"agent-{j + 1}", argv, self.logs / f"agent-{j + 1}.log", env=self.env, redact=secret)
            child.start()
            self.agents.append(child)
        log.info("%d agents flying %s (bus %s)", len(self.agents), plan.policy.name, redact_url(self.bus_url))

    def _start_web(self, host: str, port: int) -> None:
        """The live map (``--web``): a server in a thread of its own that reads the run folder as it grows."""
        from .mapfeed import RunFeed
        from .web import MapServer

        self.web = MapServer(RunFeed(self.root, target_steps=self.plan.target_steps, uavs=self.plan.uavs), host, port)
        try:
            url = self.web.start()
        except OSError as exc:
            self.web = None
            raise RunFailure(f"--web {host}:{port}: {exc}") from None
        log.info("live map on %s (it stops with the run; replay it with: uav-fleet view %s)", url, self.plan.out)

    def _set_up_bus(self) -> None:
        """The fleet's own bus: a multicast group of its own (or the private broker), its key, and any password in
        a 0600 file (a command line is readable by every user of the host)."""
        plan = self.plan
        if plan.bus == "udp":
            self.bus_url = fleet_udp_url(plan.fleet)
        elif plan.bus == "mqtt":
            self.broker = LocalBroker(self.root / "broker", self.logs / "mosquitto.log", env=self.env)
            self.broker.start(BROKER_START_TIMEOUT_S)
            self.bus_url, password = split_password(self.broker.url)
            self.bus_password_file = write_secret(self.root / "broker" / "agent.password", password or "")
            log.info("private mosquitto on 127.0.0.1:%d (user and password generated for this run)", self.broker.port)
        else:
            self.bus_url, password = split_password(plan.bus)
            if password is not None:
                self.bus_password_file = write_secret(self.root / "bus.password", password)
        if self.bus_key is None:
            self.bus_key = write_secret(self.root / "bus.key", secrets.token_hex(32))
        log.info("fleet %s on the bus %s, signed with %s", plan.fleet, self.bus_url,
                 "a key of its own (bus.key)" if plan.bus_key is None else plan.bus_key)

    def _scenario_args(self) -> list[str]:
        """``--scenario FILE`` of the world the policy was trained in (written to the run folder), or nothing."""
        import yaml  # only the worlds (uav-sim, the payload world) need the scenario file

        plan = self.plan
        if plan.scenario is None:
            return []
        scenario = {k: dict(v) if isinstance(v, dict) else v for k, v in plan.scenario.items()}
        scenario.setdefault("uav", {})["count"] = plan.uavs
        path = self.root / "scenario.yaml"
        path.write_text("# the world of this run: the policy's training scenario (with --setup, --scenario and --set "
                        "applied), uav.count from --uavs\n"
                        + yaml.safe_dump(scenario, sort_keys=False))
        return ["--scenario", str(path)]

    def _wait_lines(self, child: Child, out: Path, key: str | None, timeout_s: float, what: str,
                    watch: list[Child] | None = None) -> dict[int, list[str]]:
        """The words after ``vehicle J KEY`` (``key`` None: after ``vehicle J``) in ``child``'s stdout, by J, once
        every UAV has its line; a child that stops or the timeout is a :class:`RunFailure`."""
        found: dict[int, list[str]] = {}
        deadline = time.monotonic() + timeout_s
        skip = 2 if key is None else 3
        while True:
            self._check_signal()
            for line in out.read_text(errors="replace").splitlines():
                parts = line.split()
                if len(parts) > skip and parts[0] == "vehicle" and parts[1].isdigit() \
                        and (key is None or parts[2] == key):
                    found[int(parts[1])] = parts[skip:]
            if len(found) >= self.plan.uavs:
                return found
            for c in [child, *(watch or [])]:
                if not c.running:
                    raise RunFailure(self._death(c, "at start"))
            if time.monotonic() > deadline:
                missing = sorted(set(range(1, self.plan.uavs + 1)) - set(found))
                lines = [f"{c.name}: {line}" for c in [child, *(watch or [])] for line in c.last_lines(4)]
                raise RunFailure(f"{what} within {timeout_s:.0f} s (vehicle {', '.join(map(str, missing))}); "
                                 "the last log lines:\n    " + "\n    ".join(lines))
            time.sleep(0.05)

    def _start_payload(self, links: list[str], *, anywhere: bool) -> dict[int, str]:
        """The payload world (``uav-payload``) on ``links``; returns each vehicle's home (LAT,LON,ALT,HDG)."""
        plan = self.plan
        argv = [sys.executable, "-m", "sim_bridge.payload", "--vehicles", ",".join(links), "--uavs",
                str(plan.uavs), "--record", str(self.record_path), "--seed", str(plan.seed), *self._scenario_args()]
        if plan.sitl is not None:
            argv += ["--sitl-params", str(self.root / "sitl" / "fleet.parm")]
        argv += ["--anywhere"] if anywhere else []
        argv += ["--signing-key", str(plan.signing_key)] if plan.signing_key else []
        argv += ["-v"] if self.verbose else []
        if plan.sitl is not None:
            (self.root / "sitl").mkdir(exist_ok=True)  # where the payload world writes fleet.parm
        out = self.logs / "uav-payload.out"
        self.payload = Child("uav-payload", argv, self.logs / "uav-payload.log", stdout_path=out, env=self.env)
        self.payload.start()
        homes = self._wait_lines(self.payload, out, "home", SIM_START_TIMEOUT_S, "the payload world did not bind "
                                 "its ports")
        log.info("payload world: %d vehicles' users and radio (uav-payload)", plan.uavs)
        return {j: parts[0] for j, parts in homes.items()}

    def _wait_ready(self) -> None:
        assert self.payload is not None
        self._wait_lines(self.payload, self.logs / "uav-payload.out", "ready", SITL_READY_TIMEOUT_S,
                         "the payload world did not hear every autopilot", watch=self.sitl)

    def _start_sitl_fleet(self) -> None:
        """The payload world first (it knows where each UAV starts), then one SITL per UAV, then wait for them."""
        plan = self.plan
        assert plan.sitl is not None and plan.base_port is not None
        ports = [plan.base_port + i * PORT_STRIDE for i in range(plan.uavs)]
        homes = self._start_payload([payload_address(p) for p in ports], anywhere=False)
        parms = (*plan.sitl_defaults, self.root / "sitl" / "fleet.parm")
        gcs = plan.gcs[0].removeprefix("udp:") if plan.gcs else None
        try:
            first = first_free_instance(plan.uavs)
        except OSError as exc:
            raise RunFailure(str(exc)) from None
        instances = []
        for i, port in enumerate(ports):
            inst = SitlInstance(i, plan.sitl, self.root / "sitl" / f"vehicle-{i + 1}", port, homes[i + 1],
                                plan.speedup, parms, gcs, first + i)
            inst.folder.mkdir(parents=True, exist_ok=True)
            child = Child(f"sitl-{i + 1}", inst.argv(), self.logs / f"sitl-{i + 1}.log", env=self.env,
                          cwd=inst.folder)
            child.start()
            self.sitl.append(child)
            instances.append(inst)
        self.addresses = [inst.agent_address for inst in instances]
        self._wait_ready()
        log.info("SITL: %d ArduCopter instances (%s), speed-up %g, agents on udpin:127.0.0.1:%d.. (+%d)",
                 plan.uavs, plan.sitl.name, plan.speedup, ports[0], PORT_STRIDE)

    def _start_sim(self) -> None:
        """uav-sim on the planned ports; if another launcher took that free block between our look and uav-sim's
        bind (two `uav-fleet up` started at once), on the next free block, a few times."""
        plan = self.plan
        base = plan.base_port
        assert base is not None
        for attempt in range(1, PORT_RETRIES + 1):
            try:
                self._start_sim_on(base)
                return
            except RunFailure:
                assert self.sim is not None
                lost_race = "Address already in use" in "\n".join(self.sim.last_lines())
                if not (plan.base_port_auto and lost_race and attempt < PORT_RETRIES):
                    raise
                moved = free_port_block(plan.uavs, base + plan.uavs * PORT_STRIDE)
                if moved is None:
                    raise
                log.warning("UDP ports from %d were taken while uav-sim started (another fleet?): moving to %d",
                            base, moved)
                base = moved
                self.sim.log_path.rename(self.sim.log_path.with_suffix(f".attempt-{attempt}.log"))

    def _start_sim_on(self, base_port: int) -> None:
        plan = self.plan
        self.base_port = base_port
        argv = [sys.executable, "-m", "sim_bridge", "--uavs", str(plan.uavs), "--base-port", str(base_port),
                "--port-stride", str(PORT_STRIDE), "--speedup", f"{plan.speedup:g}", "--record",
                str(self.record_path), "--seed", str(plan.seed), *self._scenario_args()]
        argv += ["--lockstep"] if plan.lockstep else []
        argv += ["--signing-key", str(plan.signing_key)] if plan.signing_key else []
        for address in plan.gcs:
            argv += ["--gcs", address]
        argv += ["--tlog-dir", str(self.tlog_dir)]
        argv += ["-v"] if self.verbose else []
        out = self.logs / "uav-sim.out"
        self.sim = Child("uav-sim", argv, self.logs / "uav-sim.log", stdout_path=out, env=self.env)
        self.sim.start()
        lines = self._wait_lines(self.sim, out, None, SIM_START_TIMEOUT_S, "uav-sim did not bind its ports")
        ports = {s: int(words[0].rsplit(":", 1)[1]) for s, words in lines.items()}  # vehicle S udpout:HOST:PORT
        self.addresses = [f"udpout:127.0.0.1:{ports[s]}" for s in sorted(ports)]
        log.info("uav-sim: %d vehicles on udpout:127.0.0.1:%d.. (+%d), speed-up %g%s%s", plan.uavs, base_port,
                 PORT_STRIDE, plan.speedup, ", lockstep" if plan.lockstep else "",
                 "".join(f"; the fleet streams to the ground station at {a} from one socket" for a in plan.gcs))

    @staticmethod
    def _death(child: Child, when: str) -> str:
        lines = "\n    ".join(child.last_lines()) or "(no output)"
        return f"{child.name} (pid {child.pid}) stopped {when} ({describe_exit(child.exit_code)}); its last log " \
               f"lines:\n    {lines}"
