"""``uav-fleet up``: fly a fleet of MAD-DDQN agents, one ``uav-agent`` process per UAV, and keep the run folder.

On its embedded defaults it starts ``uav-sim`` (the built-in vehicles, in the world stored with the policy), one
``uav-agent`` per vehicle on the UDP multicast bus with the shipped checkpoint, and mosquitto too when ``--bus
mqtt`` names no broker. It shows a live table while the episode runs (plain lines when stdout is not a terminal)
and stops when the simulator's record holds ``duration / dt`` world steps after the release (step 0), or on Ctrl-C
or SIGTERM. Shutdown order matters: the agents first (SIGTERM: each leaves its vehicle in BRAKE, which needs the
vehicle still there), then the simulator, then the broker; whatever outlives ``STOP_TIMEOUT_S`` is killed.

With ``--vehicles ADDRESS,...`` it flies vehicles that are already running (ArduPilot SITL, real drones): there is
no simulator record then, so the fleet figures are listed under ``missing`` in ``summary.json``.

Run folder (``--out``): ``summary.json``, ``record.jsonl`` (the simulator's), ``scenario.yaml`` (the world it ran),
``agents/agent-J.jsonl`` (decision logs) and ``agents/agent-J.summary.json``, ``logs/`` (every process's output),
``plots/*.png``, ``tlogs/vehicle-J.tlog`` (with uav-sim: each vehicle's MAVLink stream, as pymavlink's tools read it),
and ``broker/`` for a private mosquitto.
"""

from __future__ import annotations

import json
import logging
import os
import secrets
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from ..bus.url import redact_url
from .broker import BrokerError, LocalBroker
from .children import Child, describe_exit, stop_in_order
from .identity import fleet_udp_url, split_password, write_secret
from .jsonl import JsonlTail, read_jsonl
from .plan import PORT_STRIDE, FleetPlan, OptionError, free_port_block, make_plan, parser
from .sitl import SitlInstance, first_free_instance, payload_address
from .summary import (
    FLEET_FIGURES,
    agent_entry,
    command_report,
    decision_rows,
    episode_rows,
    fleet_figures,
    late_targets,
)

__all__ = ["main", "FleetRun", "RunFailure"]

log = logging.getLogger("uav-fleet")

PORT_RETRIES = 3                # uav-sim starts on a free block taken meanwhile by another launcher
STOP_TIMEOUT_S = 10.0           # wall s a child gets after SIGTERM before SIGKILL
SIM_START_TIMEOUT_S = 30.0      # wall s for uav-sim (or the payload world) to bind its ports
SITL_READY_TIMEOUT_S = 60.0     # wall s for every SITL instance to be heard by the payload world
SETTLE_MAX_S = 2.0              # wall s at most between the agents' exit and the simulator's stop
BROKER_START_TIMEOUT_S = 10.0   # wall s for mosquitto to listen
DEPLOY_TIMEOUT_VEHICLE_S = 600.0  # vehicle s from start to the release: heartbeats, arming, a 42 s take-off, the hold
STALL_STEPS = 30                # world steps' worth of time without a new one before the run is declared stuck
POLL_S = 0.05                   # wall s between reads of the run's files (stop close to the last step in lockstep)
REFRESH_S = 0.25                # wall s between status table refreshes
PLAIN_EVERY_S = 5.0             # wall s between plain status lines when stdout is not a terminal
SUMMARY_EVERY_S = 1.0           # wall s between reads of the agents' own summaries
BASELINES_TIMEOUT_S = 120.0     # wall s for the random and grid baselines of the same world


# Exit status of `uav-fleet up` by outcome (2: options refused; 128 + N: interrupted by signal N).
EXIT_STATUS = {"completed": 0, "failed": 1, "degraded": 3}


class RunFailure(RuntimeError):
    """The run cannot go on: a child stopped early, or the fleet never deployed; says which and why."""


def _child_env() -> dict[str, str]:
    """The launcher's environment, with this code first on the path so ``-m sim_bridge``/``-m uav_ctrl`` match it."""
    root = str(Path(__file__).resolve().parents[1])
    path = os.environ.get("PYTHONPATH", "")
    return {**os.environ, "PYTHONPATH": root + (os.pathsep + path if path else ""), "PYTHONUNBUFFERED": "1"}


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None  # absent, or caught half-written: the next read will do
    return data if isinstance(data, dict) else None


class FleetRun:
    """One ``up``: start the children, watch the episode, stop them in order, write the run folder."""

    def __init__(self, plan: FleetPlan, verbose: bool = False):
        self.plan = plan
        self.verbose = verbose
        self.root = plan.out.resolve()  # absolute: SITL instances run in folders of their own
        self.env = _child_env()
        self.record_path = self.root / "record.jsonl"
        self.tlog_dir = self.root / "tlogs"
        self.logs = self.root / "logs"
        self.broker: LocalBroker | None = None
        self.sim: Child | None = None
        self.payload: Child | None = None
        self.sitl: list[Child] = []
        self.agents: list[Child] = []
        self.bus_url = plan.bus  # as the agents get it: never with a password
        self.bus_key = plan.bus_key  # --bus-key, or the run's own (written at start)
        self.bus_password_file: Path | None = None
        self.base_port = plan.base_port  # where the vehicles listen (uav-sim may move on from a block taken meanwhile)
        self.addresses: list[str] = list(plan.vehicles or [])
        self.signal: int | None = None
        self.web = None  # the live map's server (--web)

    def decision_log(self, j: int) -> Path:
        return self.root / "agents" / f"agent-{j + 1}.jsonl"

    def agent_summary(self, j: int) -> Path:
        return self.root / "agents" / f"agent-{j + 1}.summary.json"

    @property
    def children(self) -> list[Child]:
        broker = [self.broker.child] if self.broker else []
        return broker + [c for c in (self.sim, self.payload) if c] + self.sitl + self.agents

    @property
    def _world_and_vehicles(self) -> list[Child]:
        """What the agents fly in: stopped after them, so that they can leave their vehicles in BRAKE."""
        return [c for c in (self.sim, self.payload) if c] + self.sitl

    # -- lifecycle -----------------------------------------------------------------------------------------
    def run(self) -> int:
        started = datetime.now().astimezone().isoformat(timespec="seconds")
        t0 = time.monotonic()
        previous = {sig: signal.signal(sig, self._on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
        outcome, failure = "completed", None
        try:
            self._start_all()
            outcome = self._watch()
        except (RunFailure, BrokerError) as exc:
            outcome, failure = "failed", str(exc)
            log.error("%s", exc)
        except _Interrupted:
            outcome = "interrupted"
        finally:
            running = [c.name for c in self.children if c.running]
            if running:
                log.info("stopping %s (agents first: they leave their vehicles in BRAKE)", ", ".join(running[::-1]))
            stop_in_order([self.agents], STOP_TIMEOUT_S)
            if any(c.running for c in self._world_and_vehicles) and self.agents:
                # Two more world steps, so that the record ends with the vehicles as the agents left them.
                time.sleep(min(SETTLE_MAX_S, 2 * self.plan.dt_s / self.plan.speedup))
            stop_in_order([self._world_and_vehicles, [self.broker.child] if self.broker else []], STOP_TIMEOUT_S)
        if outcome == "completed" and self.signal is not None:
            outcome = "interrupted"
        summary = self._write_outputs(outcome, failure, started, time.monotonic() - t0)
        if self.web is not None:
            self.web.stop()  # after summary.json: the pages see how the run ended
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        self._report(summary)
        outcome = summary["run"]["outcome"]
        if outcome == "interrupted" and self.signal:
            return 128 + self.signal
        return EXIT_STATUS.get(outcome, 1)

    def _on_signal(self, signum: int, frame: Any) -> None:
        if self.signal is None:
            log.info("%s: stopping the fleet", signal.Signals(signum).name)
        self.signal = signum

    def _check_signal(self) -> None:
        if self.signal is not None:
            raise _Interrupted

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

    # -- watching ------------------------------------------------------------------------------------------
    def _watch(self) -> str:
        from .status import FleetStatus

        plan = self.plan
        n = plan.uavs
        status = FleetStatus(n_agents=n, target_steps=plan.target_steps, dt_s=plan.dt_s,
                             sysids=list(range(1, n + 1)) if plan.vehicles is None else [])
        record = JsonlTail(self.record_path) if plan.has_record else None
        tails = [JsonlTail(self.decision_log(j)) for j in range(n)]
        live = None
        if plan.status and sys.stdout.isatty():
            from rich.live import Live

            live = Live(status.table(), auto_refresh=False, redirect_stderr=True, redirect_stdout=False)
            live.start()
        now = time.monotonic()
        watchdog = _Watchdog(deploy_deadline=now + DEPLOY_TIMEOUT_VEHICLE_S / plan.speedup + SIM_START_TIMEOUT_S,
                             stall_s=max(SIM_START_TIMEOUT_S, STALL_STEPS * plan.dt_s / plan.speedup), t0=now)
        last_plain = last_render = last_summaries = now
        try:
            while True:
                self._check_signal()
                now = time.monotonic()
                if record is not None:
                    status.add_record_rows(record.read())
                for j, tail in enumerate(tails):
                    status.add_agent_lines(j, tail.read())
                if now - last_summaries >= SUMMARY_EVERY_S:
                    last_summaries = now
                    for j in range(n):
                        summary = _read_json(self.agent_summary(j))
                        if summary is not None:
                            status.set_agent_summary(j, summary)
                # Episode progress: world steps in the record, or without one the decisions every agent has made.
                done = (status.step or 0) if record is not None else min(a.decisions for a in status.agents)
                started = status.step is not None if record is not None else done > 0
                if done >= plan.target_steps:
                    return "completed"
                for child in self.children:
                    if not child.running:
                        raise RunFailure(self._death(child, "early") + "\nstopping the rest")
                problem = watchdog.check(done, started, now)
                if problem is not None:
                    raise RunFailure(f"{problem}; the agents' last lines:\n    " + "\n    ".join(self._agent_tails()))
                if live is not None and now - last_render >= REFRESH_S:
                    last_render = now
                    live.update(status.table(), refresh=True)
                elif live is None and plan.status and now - last_plain >= PLAIN_EVERY_S:
                    last_plain = now
                    print(f"uav-fleet: {status.line()}", flush=True)
                time.sleep(POLL_S)
        finally:
            if live is not None:
                live.update(status.table(), refresh=True)
                live.stop()
            for tail in tails + ([record] if record else []):
                tail.close()

    def _agent_tails(self) -> list[str]:
        return [f"{a.name}: {line}" for a in self.agents for line in a.last_lines(2)]

    # -- the run folder ------------------------------------------------------------------------------------
    def _write_outputs(self, outcome: str, failure: str | None, started: str, wall_s: float) -> dict[str, Any]:
        from .plots import PLOT_FILES, write_plots

        plan = self.plan
        missing: list[str] = []
        rows, bad_rows, total_rows = [], 0, 0
        if plan.has_record:
            all_rows, bad_rows = read_jsonl(self.record_path)
            total_rows = len(all_rows)
            rows = episode_rows(all_rows, plan.target_steps)
            fleet = fleet_figures(rows, plan.target_steps)
            if rows and not any(isinstance(r.get("users"), dict) for r in rows):
                missing.append("users in plots/trajectories_top.png (the record has no user positions)")
            missing += [f"fleet.{k}" for k in ("ee_bpj", "outage") if fleet[k] is None]
        else:
            fleet = dict.fromkeys(FLEET_FIGURES)
            missing += [f"fleet.{k}" for k in FLEET_FIGURES]
            missing += [f"plots/{PLOT_FILES['ee_outage']}", f"users in plots/{PLOT_FILES['top']}"]
        logs = [read_jsonl(self.decision_log(j))[0] for j in range(plan.uavs)]
        late = late_targets(rows, plan.target_steps) if plan.has_record else None
        fleet["late_targets"] = None if late is None else sum(late.values())
        if late is None:
            missing.append("fleet.late_targets (only uav-sim sees when a target arrives; an autopilot does not say)")
        agents, commands = [], []
        for j in range(plan.uavs):
            child = self.agents[j] if j < len(self.agents) else None
            decisions = [line for line in logs[j] if line.get("type") == "decision"]
            sysid = decisions[-1].get("sysid") if decisions else (j + 1 if plan.vehicles is None else None)
            files = {"decision_log": str(self.decision_log(j).relative_to(self.root)),
                     "summary": str(self.agent_summary(j).relative_to(self.root)),
                     "log": str((self.logs / f"agent-{j + 1}.log").relative_to(self.root))}
            own = _read_json(self.agent_summary(j))
            entry = agent_entry(j, sysid, own, len(decisions), child.exit_code if child else None, files)
            entry["late_targets"] = None if late is None else late.get(sysid, 0)
            report = command_report(j, sysid, logs[j], plan.target_steps, rows, own)
            entry["steps_not_commanded"] = report["steps_not_commanded"]
            agents.append(entry)
            commands.append(report)
        # Completed means every agent commanded its vehicle through the whole episode; anything less is degraded.
        degraded = [c for c in commands if c["steps_not_commanded"]]
        if outcome == "completed" and degraded:
            outcome = "degraded"
        if outcome != "degraded":
            degraded = []  # a failed or interrupted run says why on its own
        baselines = self._same_world_baselines() if plan.builtin and fleet["steps"] else None
        fleet["baselines"] = None if baselines is None else {
            name: {"ee_bpj": b["ee_bpj"], "x_fleet": (fleet["ee_bpj"] / b["ee_bpj"]
                                                       if fleet["ee_bpj"] and b["ee_bpj"] else None)}
            for name, b in baselines.items()}
        if baselines is None and plan.builtin:
            missing.append("fleet.baselines (the random and grid baselines of the same world did not run)")
        plots: list[str] = []
        plot_rows = rows if plan.has_record else decision_rows(logs)
        if plot_rows:
            try:
                plots = [str(p.relative_to(self.root))
                         for p in write_plots(plot_rows, self.root / "plots", baselines).values()]
            except Exception as exc:  # a failed picture must not cost the summary
                log.error("plots failed: %s: %s", type(exc).__name__, exc)
        for name, file in PLOT_FILES.items():
            shown = f"plots/{file}"
            if shown not in plots and shown not in missing and (name != "ee_outage" or plan.has_record):
                missing.append(shown)
        summary = {
            "fleet": fleet,
            "agents": agents,
            "run": {
                "uavs": plan.uavs, "duration_s": plan.duration_s, "dt_s": plan.dt_s, "steps": plan.target_steps,
                "speedup": plan.speedup if plan.vehicles is None else None,
                "lockstep": plan.lockstep if plan.vehicles is None else None,
                "fleet": plan.fleet,
                "bus": redact_url(self.bus_url) + (" (private mosquitto)" if self.broker else ""),
                "bus_key": str(plan.bus_key) if plan.bus_key else ("bus.key (generated for this run)"
                                                                   if self.bus_key else None),
                "signing_key": str(plan.signing_key) if plan.signing_key else None,
                "policy": str(plan.policy), "seed": plan.seed if plan.has_record else None,
                "sitl": str(plan.sitl) if plan.sitl else None,
                "sitl_defaults": [str(p) for p in plan.sitl_defaults] if plan.sitl else None,
                "payload": plan.payload,
                "vehicles": self.addresses, "base_port": self.base_port,
                "started": started, "wall_s": round(wall_s, 3), "outcome": outcome, "failure": failure,
                "exit_codes": {c.name: c.exit_code for c in self.children},
                "processes": [{"name": c.name, "pid": c.pid, "exit_code": c.exit_code, "argv": c.shown_argv(),
                               "log": str(c.log_path.relative_to(self.root))} for c in self.children],
                "notes": plan.notes,
            },
            "not_commanded": degraded,
            "record": ({"file": self.record_path.name, "rows": total_rows, "unreadable_lines": bad_rows}
                       if plan.has_record else None),
            "plots": plots,
            "tlogs": self._tlogs(missing),
            "missing": missing,
        }
        tmp = self.root / "summary.json.tmp"
        tmp.write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n")
        tmp.replace(self.root / "summary.json")
        return summary

    def _tlogs(self, missing: list[str]) -> list[str] | None:
        """uav-sim's tlogs in the run folder (relative paths), the absent ones added to ``missing``; None without
        uav-sim (an autopilot keeps its own logs)."""
        if not self.plan.builtin:
            return None
        found = []
        for sysid in range(1, self.plan.uavs + 1):
            path = (self.tlog_dir / f"vehicle-{sysid}.tlog").relative_to(self.root)
            (found if (self.root / path).is_file() else missing).append(str(path))
        return found

    def _same_world_baselines(self) -> dict[str, Any] | None:
        """The random and grid baselines run step for step in the world uav-sim flew
        (``policies.fleet_queries.same_world``, a
        process: this launcher never imports the simulator), as ``baselines.json``; None if that failed."""
        plan = self.plan
        out = self.root / "baselines.json"
        scenario = self.root / "scenario.yaml"
        argv = [sys.executable, "-m", "policies.fleet_queries.same_world", "--seed", str(plan.seed), "--steps",
                str(plan.target_steps), "--json", str(out)] + (["--scenario", str(scenario)] if scenario.is_file()
                                                               else [])
        try:
            done = subprocess.run(argv, env=self.env, capture_output=True, text=True, timeout=BASELINES_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            log.error("the same-world baselines took over %.0f s; left out", BASELINES_TIMEOUT_S)
            return None
        if done.returncode != 0:
            log.error("the same-world baselines failed: %s", done.stderr.strip().splitlines()[-1:] or done.returncode)
            return None
        return _read_json(out)

    def _report(self, summary: dict[str, Any]) -> None:
        fleet, run = summary["fleet"], summary["run"]
        decisions = ",".join(str(a["decisions"]) for a in summary["agents"])
        missed = ",".join("-" if a.get("missed") is None else str(a["missed"]) for a in summary["agents"])
        if fleet["steps"] is not None:
            ee = "-" if fleet["ee_bpj"] is None else f"{fleet['ee_bpj'] / 1e6:.3f} Mbit/J"
            outage = "-" if fleet["outage"] is None else f"{fleet['outage']:.1%}"
            figures = f"{fleet['steps']} steps, EE {ee}, outage {outage}, energy {fleet['energy_j'] / 1e3:.1f} kJ"
            base = fleet.get("baselines") or {}
            if base and all(b["ee_bpj"] for b in base.values()):
                figures += " (same world: " + ", ".join(f"{name} {b['ee_bpj'] / 1e6:.3f}" for name, b in base.items()) \
                           + " Mbit/J)"
        else:
            figures = "no simulator record"
        late = "" if fleet.get("late_targets") is None else f"; late targets {fleet['late_targets']}"
        print(f"uav-fleet: {run['outcome']} after {run['wall_s']:.0f} s: {figures}; decisions {decisions}; "
              f"missed {missed}{late}", flush=True)
        for c in summary["not_commanded"]:
            why = "; ".join(c.get("why", []))
            print(f"uav-fleet: vehicle {c['sysid']} (agent {c['agent_index'] + 1}) was not commanded for "
                  f"{c['steps_not_commanded']} of {self.plan.target_steps} steps"
                  + (f" from step {c['first_not_commanded']}" if c["first_not_commanded"] is not None else "")
                  + f", final mode {c['final_mode'] or '?'}: {why}", flush=True)
        print(f"uav-fleet: run folder {self.plan.out}", flush=True)


@dataclass
class _Watchdog:
    """A fleet that never starts its episode, or stops making steps, is stuck: say so rather than wait forever."""

    deploy_deadline: float
    stall_s: float
    t0: float
    progress: int = -1
    last_progress: float = 0.0
    was_started: bool = False

    def check(self, done: int, started: bool, now: float) -> str | None:
        if done > self.progress or (started and not self.was_started):  # the release counts as progress
            self.progress, self.last_progress = done, now
        self.was_started = started
        if not started and now > self.deploy_deadline:
            return (f"no episode step within {now - self.t0:.0f} s: the vehicles did not all deploy (armed, airborne, "
                    "GUIDED at their start and controlled)")
        if started and now - self.last_progress > self.stall_s:
            return f"no new step for {now - self.last_progress:.0f} s (at step {done})"
        return None


class _Interrupted(Exception):
    """SIGINT or SIGTERM arrived: stop the fleet."""


class _StderrHandler(logging.StreamHandler):
    """Writes to whatever ``sys.stderr`` is now, so that rich's live table can print log lines above itself."""

    @property
    def stream(self):  # type: ignore[override]
        return sys.stderr

    @stream.setter
    def stream(self, value) -> None:
        pass


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    handler = _StderrHandler()
    handler.setFormatter(logging.Formatter("%(name)s: %(message)s"))
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, handlers=[handler])
    logging.getLogger("matplotlib").setLevel(logging.WARNING)  # its font-cache notes are not about the fleet
    if args.command == "view":
        from .web import view_main

        return view_main(args)
    try:
        plan = make_plan(args)
    except OptionError as exc:
        print(f"uav-fleet up: error: {exc}", file=sys.stderr)
        return 2
    for note in plan.notes:
        log.warning("%s", note)
    return FleetRun(plan, verbose=args.verbose).run()
