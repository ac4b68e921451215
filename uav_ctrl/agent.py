"""The per-drone MAD-DDQN agent: start-up, one decision per world step, guest behaviour, safety, hot swap.

Life of the agent, in phases (:class:`Phase`; one asyncio task supervises, decisions run on the receive path;
``Agent._enter`` is the one place the phase changes, logging and writing the event where there is one):

- CONNECTING (:mod:`uav_ctrl.connect`): wait for the autopilot's heartbeat (a log line per timeout), check it is
  an ArduPilot quadrotor, open the neighbour bus, pick this agent's network of the checkpoint (``--agent-index``,
  default system id - 1).
- STARTUP, TAKING_OFF (:mod:`uav_ctrl.startup`): ask for the streams it needs (SET_MESSAGE_INTERVAL: position and
  SYS_STATUS at the physics rate), GUIDED, arm, NAV_TAKEOFF to the checkpoint scenario's start altitude
  (TAKING_OFF), wait until it is reached and hover one step. A try returns its outcome (:class:`Startup`): airborne
  or taken over (a vehicle already flying in GUIDED) -> COMMANDING; flying in another mode, or the take-off
  interrupted in flight -> GUEST; a refused or unanswered command, or the take-off interrupted on the ground ->
  STARTUP again.
- COMMANDING: hold the start position (a target) until the first world step ("holding"), then decide once per
  ``dt`` of vehicle time on the datagram that closes the world step (:mod:`uav_ctrl.steps`): observation with
  :mod:`policies.mdp`, the network, exactly one position target, the neighbour message, the step's reward and its
  log line.
- GUEST: out of GUIDED (pilot, ground station, failsafe) it stops commanding and says so; back in GUIDED (and
  airborne) -> COMMANDING where the vehicle is.
- SILENT: telemetry silent for ``silence_s``: stop commanding, reconnect; then GUEST for a vehicle still flying
  (COMMANDING as soon as it is in GUIDED), else STARTUP. A reboot (``time_boot_ms`` jumps back) -> STARTUP from
  any phase.
- STOPPING: SIGTERM/SIGINT (or the vehicle gone for good) leave the vehicle in BRAKE (or LAND) and end the run.

In any phase, SIGHUP or a changed checkpoint file swaps the policy between two decisions after validating it; a bad
file, or one for another fleet size, step length or physics rate, is refused and the old one flies on.
"""

from __future__ import annotations

import asyncio
import gc
import json
import logging
import math
import signal
import time
from collections import Counter
from enum import Enum
from typing import IO, Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from policies.flight import FlightSpec

from .bus import WorldLimits, open_bus
from .connect import connect
from .options import AgentExit, AgentOptions, pause
from .policy import AgentPolicy, CheckpointError, PolicyFile, check_swap, load_agent_policy
from .report import agent_summary, write_summary_file
from .startup import Startup, StartupSequence
from .steps import StepLoop
from .vehicle import CommandRefused, CommandTimeout, Vehicle

__all__ = ["Agent", "AgentExit", "AgentOptions", "Phase", "Startup"]

log = logging.getLogger("uav-agent")


class Phase(Enum):
    """Where the agent is in its life (module docstring)."""

    CONNECTING = "connecting"
    STARTUP = "start-up"
    TAKING_OFF = "taking-off"
    COMMANDING = "commanding"  # holding until the first world step, then one decision per step
    GUEST = "guest"
    SILENT = "silent"
    STOPPING = "stopping"


class Agent:
    def __init__(self, opts: AgentOptions):
        self.opts = opts
        self.vehicle = Vehicle(opts.connect, signing_key=opts.signing_key, area_origin_deg=opts.origin_deg,
                               sysid=opts.sysid)
        self.counters: Counter[str] = Counter()
        self.steps = StepLoop(self.vehicle, self.counters, decide_on=opts.decide_on,
                              neighbour_wait_s=opts.neighbour_wait_s, write_log=self._write,
                              on_left_guided=self._enter_guest)
        self.vehicle.on_served = self.steps.on_served
        self.vehicle.on_position = self.steps.on_position
        self.vehicle.on_reboot = self._on_reboot
        self.policy_file = PolicyFile(opts.policy_path)
        self.stopping = asyncio.Event()
        self._reload = False
        self._log: IO[str] | None = None
        self.phase = Phase.CONNECTING
        self.startup = StartupSequence(self.vehicle, opts, self.counters, self.stopping, self._event,
                                       on_climbing=lambda: self._enter(Phase.TAKING_OFF))

    # The policy and the bus live with the decisions; the agent loads, swaps and opens them.
    @property
    def policy(self) -> AgentPolicy | None:
        return self.steps.policy

    @policy.setter
    def policy(self, value: AgentPolicy | None) -> None:
        self.steps.policy = value

    @property
    def bus(self) -> Any:
        return self.steps.bus

    # -- the run ---------------------------------------------------------------------------------------------
    async def run(self) -> int:
        loop = asyncio.get_running_loop()
        signals = {signal.SIGINT: self.stopping.set, signal.SIGTERM: self.stopping.set,
                   signal.SIGHUP: self._request_reload}
        for sig, handler in signals.items():
            loop.add_signal_handler(sig, handler)
        if self.opts.log_path is not None:
            self.opts.log_path.parent.mkdir(parents=True, exist_ok=True)
            self._log = open(self.opts.log_path, "a", buffering=1 << 16)
        try:
            if not await self._connect_vehicle():
                return 0 if self.stopping.is_set() else 1
            self._enter(Phase.STARTUP)
            self._check_vehicle()
            self._load_initial_policy()
            gc.freeze()  # what start-up made lives as long as the agent: keep it out of every later collection
            await self._fly()
        except AgentExit as exc:
            log.error("%s", exc)
            return 2
        finally:
            self.write_summary()
            if self._log is not None:
                self._log.close()
            self.vehicle.close()
            for sig in signals:  # last: a signal during the clean-up must not end it half-way
                loop.remove_signal_handler(sig)
        return 0

    async def _fly(self) -> None:
        """With the bus open, supervise and keep house until a stop signal or the vehicle is gone for good."""
        t = self.vehicle.t
        if self.opts.bus_key is None:
            log.warning("the neighbour bus is not signed (no --bus-key): any process that reaches %s can "
                        "pose as a neighbour and steer this agent; uav-fleet up signs its bus with a key per run",
                        self.opts.bus_url.split("@")[-1])
        async with open_bus(self.opts.bus_url, own_sysid=t.sysid, key=self.opts.bus_key,
                            stale_s=self.opts.bus_stale_s, username=self.opts.bus_username,
                            password=self.opts.bus_password, fleet=self.opts.fleet,
                            max_age_s=self.opts.bus_max_age_s, limits=world_limits(self.policy.flight)) as bus:
            self.steps.bus = bus
            bus.table.on_accept = self.steps.on_neighbour
            async with asyncio.TaskGroup() as tasks:
                supervise = tasks.create_task(self._supervise(), name="supervise")
                housekeeping = tasks.create_task(self._housekeeping(), name="housekeeping")
                stop = tasks.create_task(self.stopping.wait(), name="stop")
                await asyncio.wait([stop, supervise], return_when=asyncio.FIRST_COMPLETED)
                self._enter(Phase.STOPPING)
                # The supervisor first: a start-up finishing now must not take control back while we leave.
                supervise.cancel()
                await asyncio.gather(supervise, return_exceptions=True)
                await self._leave_vehicle()  # the housekeeping's heartbeats go on meanwhile
                for task in (housekeeping, stop):
                    task.cancel()

    async def _connect_vehicle(self) -> bool:
        return await connect(self.vehicle, self.opts, self.counters, self.stopping)

    def _check_vehicle(self) -> None:
        t = self.vehicle.t
        if t.mav_type != mavlink.MAV_TYPE_QUADROTOR or t.autopilot != mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
            raise AgentExit(f"system {t.sysid} is MAV_TYPE {t.mav_type} with autopilot {t.autopilot}; this agent "
                            f"flies ArduPilot quadrotors (type {mavlink.MAV_TYPE_QUADROTOR}, autopilot "
                            f"{mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA})")

    def _load_initial_policy(self) -> None:
        t = self.vehicle.t
        index = self.opts.agent_index if self.opts.agent_index is not None else t.sysid - 1
        try:
            self.policy = load_agent_policy(self.opts.policy_path, index)
        except CheckpointError as exc:
            hint = "" if self.opts.agent_index is not None else f" (default index: system id {t.sysid} - 1)"
            raise AgentExit(f"cannot fly {self.opts.policy_path}: {exc}{hint}") from None
        self.agent_index = index
        log.info("flying %s", self.policy.describe())
        if self.opts.origin_deg is None:  # the area's corner of the world the policy was trained in
            self.vehicle.set_area_origin(self.policy.area_origin_deg)

    # -- supervision -----------------------------------------------------------------------------------------
    async def _supervise(self) -> None:
        while not self.stopping.is_set():
            try:
                if not await self._supervise_once():
                    return
            except Exception:  # a bug here must not leave the vehicle without its agent: log, go on
                self.counters["supervisor_errors"] += 1
                log.exception("supervisor error; going on")
                await pause(self.stopping, 1.0)

    async def _supervise_once(self) -> bool:
        """One look at the vehicle; False when the agent must end (the vehicle is gone for good)."""
        v = self.vehicle
        if time.monotonic() - v.t.last_rx_wall_s > self.opts.silence_s:
            return await self._reconnect()
        if self.phase in (Phase.STARTUP, Phase.TAKING_OFF):
            self._act_on(await self.startup.attempt(self.policy))
        elif self.phase is Phase.GUEST and v.t.in_guided and not v.t.on_ground:
            self._take_control(np.array(v.t.pos_m), "resume",
                               f"vehicle back in GUIDED at t={v.t.time_boot_s:.1f} s: commanding again")
        else:
            if self.phase is Phase.COMMANDING and not v.t.in_guided:
                self._enter_guest()
            await asyncio.sleep(0.1)  # a fixed pace: waking on every message would cost more than the decisions
        return True

    async def _reconnect(self) -> bool:
        """Telemetry silent: stop commanding, reconnect and resume (False if the vehicle is gone for good)."""
        # Silence before the start-up is done is the start-up's to retry: no event.
        said = "" if self.phase in (Phase.STARTUP, Phase.TAKING_OFF) else \
            f"telemetry silent for {self.opts.silence_s:.1f} s: stop commanding, reconnect"
        self._enter(Phase.SILENT, "silent", said, level=logging.WARNING)
        self.counters["reconnects"] += 1
        self.vehicle.close()
        if not await self._connect_vehicle():
            return False
        t = self.vehicle.t
        if t.armed and not t.on_ground and (t.in_guided or not self.opts.take_over):
            # Resumes (and says so) as soon as it sees GUIDED.
            self._enter(Phase.GUEST, "guest", "" if t.in_guided else self._waiting_for_guided())
        else:
            self._enter(Phase.STARTUP)
        return True

    def _act_on(self, outcome: Startup) -> None:
        """The phase a try at the start-up leads to."""
        t = self.vehicle.t
        if outcome is Startup.AIRBORNE:
            hold_m = np.array(t.pos_m)
            hold_m[2] = self.startup.takeoff_alt_m  # the altitude asked for (a policy swapped in since may say another)
            self._take_control(hold_m, "airborne", f"at {_fmt(t.pos_m)}: holding until the first world step")
        elif outcome is Startup.TAKEN_OVER:
            self._take_control(np.array(t.pos_m), "startup",
                               f"vehicle already flying in GUIDED: taking over at {_fmt(t.pos_m)}")
        elif outcome is Startup.WAITING_FOR_GUIDED:
            self._enter(Phase.GUEST, "guest", self._waiting_for_guided())
        elif outcome is Startup.INTERRUPTED:
            self._enter(Phase.GUEST if t.armed else Phase.STARTUP, "guest",
                        f"take-off interrupted: vehicle in {t.mode}")
        else:
            self._enter(Phase.STARTUP)

    def _enter(self, phase: Phase, event: str = "", why: str = "", level: int = logging.INFO) -> None:
        """The one place the phase changes; ``why``, where given, is logged and written as ``event``. Every phase
        but COMMANDING stops the decisions."""
        if phase is not Phase.COMMANDING:
            self.steps.stop()
        self.phase = phase
        if why:
            self._event(event, why, level=level)

    def _waiting_for_guided(self) -> str:
        return (f"vehicle flying in {self.vehicle.t.mode}: waiting for GUIDED (a pilot or ground station switches "
                "it; --take-over lets this agent do it)")

    def _enter_guest(self) -> None:
        self.counters["guest_periods"] += 1
        self._enter(Phase.GUEST, "guest", f"vehicle left GUIDED for {self.vehicle.t.mode}: not commanding until "
                    "it is back")

    def _on_reboot(self, old_t_s: float, new_t_s: float) -> None:
        self.counters["reboots"] += 1
        self._enter(Phase.STARTUP, "reboot",
                    f"vehicle clock went back from {old_t_s:.1f} s to {new_t_s:.1f} s: start-up again")

    def _take_control(self, hold_m: np.ndarray, event: str, why: str) -> None:
        self._enter(Phase.COMMANDING, event, why)
        self.steps.begin(hold_m)

    async def _housekeeping(self) -> None:
        """1 Hz: our heartbeat, the policy file check, log flush, the summary file."""
        tick = 0
        while not self.stopping.is_set():
            try:
                self.vehicle.send_heartbeat()
                if self._reload or self.policy_file.changed():
                    self._reload = False
                    self.swap_policy()
                if self._log is not None:
                    self._log.flush()
                self.write_summary()
            except Exception:  # a bug here must not end the heartbeat, the swaps or the summary for good
                self.counters["housekeeping_errors"] += 1
                log.exception("housekeeping error; going on")
            tick += 1
            await pause(self.stopping, 1.0 if tick > 2 else 0.5)

    def _request_reload(self) -> None:
        self._reload = True

    def swap_policy(self) -> bool:
        """Load, validate and swap the checkpoint (between two decisions: we run on the event loop); a policy for
        another fleet size, step length or physics rate than the one flying is refused too."""
        old = self.policy
        try:
            new = load_agent_policy(self.opts.policy_path, self.agent_index)
            if old is not None:
                check_swap(old, new)
        except CheckpointError as exc:
            self.counters["swaps_refused"] += 1
            self._event("swap_refused", f"policy swap refused: {exc}; still flying {old.describe() if old else '-'}",
                        level=logging.ERROR)
            return False
        self.policy = new
        self.counters["swaps"] += 1
        self._event("swap", f"policy swapped: now flying {new.describe()}")
        return True

    async def _leave_vehicle(self) -> None:
        t = self.vehicle.t
        if not t.armed or t.on_ground:
            return
        mode = self.opts.on_exit.upper()
        try:
            await self.vehicle.set_mode(mode)
            log.info("stopping: vehicle left in %s", mode)
        except (CommandRefused, CommandTimeout) as exc:
            log.error("stopping: could not switch the vehicle to %s: %s", mode, exc)

    # -- reporting -------------------------------------------------------------------------------------------
    def _event(self, event: str, text: str, level: int = logging.INFO) -> None:
        log.log(level, "%s", text)
        t_s = self.vehicle.t.time_boot_s
        self._write({"type": "event", "t_s": round(t_s, 3) if math.isfinite(t_s) else None, "event": event,
                     "text": text})

    def _write(self, record: dict[str, Any]) -> None:
        """One line of the decision log (flushed once a second by the housekeeping)."""
        if self._log is not None:
            self._log.write(json.dumps(record) + "\n")

    def summary(self) -> dict[str, Any]:
        return agent_summary(self.vehicle, self.steps, self.counters, self.opts, getattr(self, "agent_index", None),
                             self.control_state())

    def write_summary(self) -> None:
        if self.opts.summary_path is not None:
            write_summary_file(self.opts.summary_path, self.summary())

    def control_state(self) -> str:
        """What the agent is doing with its vehicle, in one word (the launcher's table and summary read it):
        connecting, start-up, taking-off, holding (airborne, before the first world step), commanding, guest (the
        vehicle is in another mode), silent (no telemetry) or idle (stopped: the vehicle is left to itself)."""
        t, phase = self.vehicle.t, self.phase
        if phase is Phase.CONNECTING:
            return "connecting"
        if time.monotonic() - t.last_rx_wall_s > self.opts.silence_s:
            return "silent"  # at once, before the supervisor's next look
        if phase in (Phase.STARTUP, Phase.TAKING_OFF):
            return "taking-off" if t.armed and not t.on_ground else "start-up"
        if phase is Phase.COMMANDING:
            return "commanding" if math.isfinite(self.steps.last_step_t_s) else "holding"
        return "idle" if phase is Phase.STOPPING else phase.value

def world_limits(flight: FlightSpec) -> WorldLimits | None:
    """What a neighbour in the policy's world can report (None for a scenario that does not say: no checks)."""
    if flight.area_size_m is None or flight.max_altitude_m is None or flight.users is None:
        log.warning("the policy's scenario lacks the area, altitude or user counts: neighbour messages are not "
                    "checked against the world")
        return None
    return WorldLimits(size_x_m=flight.area_size_m[0], size_y_m=flight.area_size_m[1],
                       max_altitude_m=flight.max_altitude_m, max_served=flight.users)


def _fmt(pos: Any) -> str:
    return "?" if pos is None else "(" + ", ".join(f"{x:.1f}" for x in pos) + ") m"

