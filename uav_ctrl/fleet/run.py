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

Where the parts live: the command line in ``options.py``, each option's check in ``option_checks.py`` and
``ports.py``, the :class:`~uav_ctrl.fleet.plan.FleetPlan` they make in ``plan.py``; the start of the processes in
``launch.py``; this module watches the episode and stops the fleet; ``outputs.py`` writes the run folder.
"""

from __future__ import annotations

import logging
import signal
import sys
import time
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

from .broker import BrokerError, LocalBroker
from .children import Child, stop_in_order
from .jsonl import JsonlTail, read_json
from .launch import SIM_START_TIMEOUT_S, Interrupted, LaunchSteps, RunFailure, child_env
from .outputs import report, write_outputs
from .plan import FleetPlan, OptionError, make_plan, parser

__all__ = ["main", "FleetRun", "RunFailure"]

log = logging.getLogger("uav-fleet")

STOP_TIMEOUT_S = 10.0           # wall s a child gets after SIGTERM before SIGKILL
SETTLE_MAX_S = 2.0              # wall s at most between the agents' exit and the simulator's stop
DEPLOY_TIMEOUT_VEHICLE_S = 600.0  # vehicle s from start to the release: heartbeats, arming, a 42 s take-off, the hold
STALL_STEPS = 30                # world steps' worth of time without a new one before the run is declared stuck
POLL_S = 0.05                   # wall s between reads of the run's files (stop close to the last step in lockstep)
REFRESH_S = 0.25                # wall s between status table refreshes
PLAIN_EVERY_S = 5.0             # wall s between plain status lines when stdout is not a terminal
SUMMARY_EVERY_S = 1.0           # wall s between reads of the agents' own summaries


# Exit status of `uav-fleet up` by outcome (2: options refused; 128 + N: interrupted by signal N).
EXIT_STATUS = {"completed": 0, "failed": 1, "degraded": 3}


class FleetRun(LaunchSteps):
    """One ``up``: start the children, watch the episode, stop them in order, write the run folder."""

    def __init__(self, plan: FleetPlan, verbose: bool = False):
        self.plan = plan
        self.verbose = verbose
        self.root = plan.out.resolve()  # absolute: SITL instances run in folders of their own
        self.env = child_env()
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
        except Interrupted:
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
        summary = write_outputs(self, outcome, failure, started, time.monotonic() - t0)
        if self.web is not None:
            self.web.stop()  # after summary.json: the pages see how the run ended
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        report(summary, self.plan.target_steps, self.plan.out)
        outcome = summary["run"]["outcome"]
        if outcome == "interrupted" and self.signal:
            return 128 + self.signal
        return EXIT_STATUS.get(outcome, 1)

    def _on_signal(self, signum: int, frame: Any) -> None:
        if self.signal is None:
            log.info("%s: stopping the fleet", signal.Signals(signum).name)
        self.signal = signum

    # -- watching ------------------------------------------------------------------------------------------
    def _watch(self) -> str:
        """Follow the record and the agents' logs, showing the status, until the episode's last step; a child that
        stops, or a fleet that never deploys or stalls, is a :class:`RunFailure`."""
        from .status import FleetStatus

        plan = self.plan
        n = plan.uavs
        status = FleetStatus(n_agents=n, target_steps=plan.target_steps, dt_s=plan.dt_s,
                             sysids=list(range(1, n + 1)) if plan.vehicles is None else [])
        record = JsonlTail(self.record_path) if plan.has_record else None
        tails = [JsonlTail(self.decision_log(j)) for j in range(n)]
        live = _live_table(status) if plan.status and sys.stdout.isatty() else None
        now = time.monotonic()
        watchdog = _Watchdog(deploy_deadline=now + DEPLOY_TIMEOUT_VEHICLE_S / plan.speedup + SIM_START_TIMEOUT_S,
                             stall_s=max(SIM_START_TIMEOUT_S, STALL_STEPS * plan.dt_s / plan.speedup), t0=now)
        last_plain = last_render = last_summaries = now
        try:
            while True:
                self._check_signal()
                now = time.monotonic()
                read_summaries = now - last_summaries >= SUMMARY_EVERY_S
                if read_summaries:
                    last_summaries = now
                done, started = self._progress(status, record, tails, read_summaries)
                if done >= plan.target_steps:
                    return "completed"
                self._check_alive(watchdog.check(done, started, now))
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

    def _progress(self, status: Any, record: JsonlTail | None, tails: list[JsonlTail],
                  read_summaries: bool) -> tuple[int, bool]:
        """Feed ``status`` what the processes wrote since; returns ``(steps done, whether the episode started)``."""
        if record is not None:
            status.add_record_rows(record.read())
        for j, tail in enumerate(tails):
            status.add_agent_lines(j, tail.read())
        if read_summaries:
            for j in range(self.plan.uavs):
                summary = read_json(self.agent_summary(j))
                if summary is not None:
                    status.set_agent_summary(j, summary)
        # Episode progress: world steps in the record, or without one the decisions every agent has made.
        done = (status.step or 0) if record is not None else min(a.decisions for a in status.agents)
        started = status.step is not None if record is not None else done > 0
        return done, started

    def _check_alive(self, problem: str | None) -> None:
        """A child that stopped, or the watchdog's ``problem``, ends the run."""
        for child in self.children:
            if not child.running:
                raise RunFailure(self._death(child, "early") + "\nstopping the rest")
        if problem is not None:
            raise RunFailure(f"{problem}; the agents' last lines:\n    " + "\n    ".join(self._agent_tails()))

    def _agent_tails(self) -> list[str]:
        return [f"{a.name}: {line}" for a in self.agents for line in a.last_lines(2)]

    # -- the run folder ------------------------------------------------------------------------------------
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


def _live_table(status: Any) -> Any:
    """rich's live table of ``status``, started (on a terminal only)."""
    from rich.live import Live

    live = Live(status.table(), auto_refresh=False, redirect_stderr=True, redirect_stdout=False)
    live.start()
    return live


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
