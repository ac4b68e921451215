"""The per-drone MAD-DDQN agent: start-up, one decision per world step, guest behaviour, safety, hot swap.

Life of the agent (one asyncio task supervises, decisions run on the receive path):

1. Connect: wait for the autopilot's heartbeat (a log line per timeout), check it is an ArduPilot quadrotor, open
   the neighbour bus, pick this agent's network of the checkpoint (``--agent-index``, default system id - 1).
2. Start-up: ask for the streams it needs (SET_MESSAGE_INTERVAL: position and SYS_STATUS at the physics rate),
   GUIDED, arm, NAV_TAKEOFF to the checkpoint scenario's start altitude, wait until it is reached, then hold there
   (a position target) until the first world step. A vehicle already flying in GUIDED is taken over where it is.
3. Decide, once per ``dt`` of vehicle time: the NAMED_VALUE_INT ``SERVED`` datagram closes a world step; on it
   the agent builds the observation with :mod:`policies.mdp` from telemetry (position, users served, the step's
   energy from SYS_STATUS voltage x current), runs its network and sends exactly one SET_POSITION_TARGET_LOCAL_NED;
   a few physics ticks later (its own tick, by system id, so that a fleet's bus messages do not all land at the
   step boundary) it publishes its neighbour message and computes and logs the step's reward with the training
   code's functions.
   Without a radio payload (``decide_on="time"``) the step is closed by the first position report of a new step.
4. Guest: out of GUIDED (pilot, ground station, failsafe) it stops commanding and says so; back in GUIDED it
   resumes. Telemetry silent for ``silence_s``: stop commanding, reconnect. A reboot (``time_boot_ms`` jumps back)
   gets the start-up again. Non-finite observations or Q-values mean hover. SIGHUP or a changed checkpoint file
   swaps the policy between two decisions after validating it; a bad file is refused and the old one flies on.
   SIGTERM/SIGINT leave the vehicle in BRAKE (or LAND) and end the run.
"""

from __future__ import annotations

import asyncio
import gc
import json
import logging
import math
import os
import signal
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from policies.mdp import (
    ACTION_NAMES,
    N_ACTIONS,
    action_targets,
    encode_neighbour_observation,
    encode_observation,
    neighbourhood_connectivity,
    reward,
)

from .bus import NeighbourMessage, open_bus
from .policy import AgentPolicy, CheckpointError, PolicyFile, load_agent_policy
from .vehicle import CommandRefused, CommandTimeout, Vehicle, result_name

__all__ = ["Agent", "AgentOptions", "AgentExit"]

log = logging.getLogger("uav-agent")

HOVER = ACTION_NAMES.index("hover")
_LATENCY_KEEP = 200_000


@dataclass
class _Step:
    """A decision made: what its bookkeeping after the target went out needs."""

    t_s: float
    pos_m: np.ndarray
    served: int
    energy_j: float
    obs: np.ndarray
    q: np.ndarray
    action: int
    target_m: np.ndarray
    latency_ms: float
    contiguous: bool
    mode: str
    observed: list  # the neighbours the observation holds (spec 2), as heard at the decision
    published: bool  # its neighbour message went out before the decision (spec 2)


class AgentExit(Exception):
    """The agent cannot fly this vehicle (wrong type, no usable policy): exit with this message and code 2."""


@dataclass
class AgentOptions:
    connect: str
    policy_path: Path
    agent_index: int | None = None
    sysid: int | None = None
    bus_url: str = "udp"
    bus_key: bytes | None = None
    bus_stale_s: float = 2.0
    bus_username: str | None = None
    bus_password: str | None = None
    signing_key: bytes | None = None
    origin_deg: tuple[float, float] | None = None
    on_exit: str = "brake"
    decide_on: str = "served"
    log_path: Path | None = None
    summary_path: Path | None = None
    heartbeat_timeout_s: float = 5.0
    connect_tries: int = 0  # 0: forever
    silence_s: float = 3.0
    neighbour_wait_s: float = 0.020  # wall s a spec-2 decision waits at most for the neighbours' step messages
    takeoff_tolerance_m: float = 0.1


class Agent:
    def __init__(self, opts: AgentOptions):
        self.opts = opts
        self.vehicle = Vehicle(opts.connect, signing_key=opts.signing_key, origin_deg=opts.origin_deg,
                               sysid=opts.sysid)
        self.vehicle.on_served = self._on_served
        self.vehicle.on_position = self._on_position
        self.vehicle.on_reboot = self._on_reboot
        self.policy: AgentPolicy | None = None
        self.policy_file = PolicyFile(opts.policy_path)
        self.bus: Any = None
        self.boot = os.urandom(8).hex()
        self.counters: Counter[str] = Counter()
        self.latencies_ms: list[float] = []
        self.stopping = asyncio.Event()
        self._reload = False
        self._log: IO[str] | None = None
        # decision state
        self.commanding = False  # sending targets (after start-up, in GUIDED, telemetry alive)
        self.guest = False
        self.needs_startup = True
        self.last_step_t_s = -math.inf
        self.last_target_m: np.ndarray | None = None
        self.last_target_t_s = -math.inf
        self.seq = 0
        self._prev: tuple[int, float, float] | None = None  # (served, neighbourhood, energy) of the last step
        self._pending: _Step | None = None  # the decision whose bus message, reward and log are still to come
        self._waiting: tuple | None = None  # spec 2: (t_s, rx_ns, sysids still to tell, deadline timer)
        self._clock: tuple[float, float] | None = None  # (wall, vehicle) of the last step, for the clock rate
        self.clock_rate = 1.0  # vehicle seconds per wall second, measured

    # -- the run ---------------------------------------------------------------------------------------------
    async def run(self) -> int:
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, self.stopping.set)
        loop.add_signal_handler(signal.SIGHUP, self._request_reload)
        if self.opts.log_path is not None:
            self.opts.log_path.parent.mkdir(parents=True, exist_ok=True)
            self._log = open(self.opts.log_path, "a", buffering=1 << 16)
        try:
            await self.vehicle.open()
            if not await self._connect():
                return 0 if self.stopping.is_set() else 1
            self._check_vehicle()
            self._load_initial_policy()
            gc.freeze()  # what start-up made lives as long as the agent: keep it out of every later collection
            t = self.vehicle.t
            async with open_bus(self.opts.bus_url, own_sysid=t.sysid, key=self.opts.bus_key,
                                stale_s=self.opts.bus_stale_s, username=self.opts.bus_username,
                                password=self.opts.bus_password) as bus:
                self.bus = bus
                bus.table.on_accept = self._on_neighbour
                loops = [asyncio.create_task(self._supervise(), name="supervise"),
                         asyncio.create_task(self._housekeeping(), name="housekeeping")]
                stop = asyncio.create_task(self.stopping.wait(), name="stop")
                await asyncio.wait([stop, loops[0]], return_when=asyncio.FIRST_COMPLETED)
                await self._leave_vehicle()
                for task in [*loops, stop]:
                    task.cancel()
                await asyncio.gather(*loops, stop, return_exceptions=True)
        except AgentExit as exc:
            log.error("%s", exc)
            return 2
        finally:
            self.write_summary()
            if self._log is not None:
                self._log.close()
            self.vehicle.close()
        return 0

    async def _connect(self) -> bool:
        """Wait for the autopilot's heartbeat, re-opening the link between tries (a log line for each)."""
        tries = 0
        while not self.stopping.is_set():
            if await self.vehicle.wait_heartbeat(self.opts.heartbeat_timeout_s):
                t = self.vehicle.t
                log.info("heartbeat from system %d on %s: %s, %s", t.sysid, self.opts.connect, t.mode,
                         "armed" if t.armed else "disarmed")
                return True
            tries += 1
            log.warning("no heartbeat on %s within %.1f s (try %d%s)", self.opts.connect,
                        self.opts.heartbeat_timeout_s, tries,
                        f" of {self.opts.connect_tries}" if self.opts.connect_tries else "")
            if self.opts.connect_tries and tries >= self.opts.connect_tries:
                log.error("giving up: no vehicle on %s", self.opts.connect)
                return False
            self.vehicle.close()
            await self.vehicle.open()
        return False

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

    # -- supervision -----------------------------------------------------------------------------------------
    async def _supervise(self) -> None:
        while not self.stopping.is_set():
            try:
                if not await self._supervise_once():
                    return
            except Exception:  # a bug here must not leave the vehicle without its agent: log, go on
                self.counters["supervisor_errors"] += 1
                log.exception("supervisor error; going on")
                await self._sleep(1.0)

    async def _supervise_once(self) -> bool:
        """One look at the vehicle; False when the agent must end (the vehicle is gone for good)."""
        v = self.vehicle
        if time.monotonic() - v.t.last_rx_wall_s > self.opts.silence_s:
            if self.commanding or not self.needs_startup:
                log.warning("telemetry silent for %.1f s: stop commanding, reconnect", self.opts.silence_s)
            self._stop_commanding()
            self.counters["reconnects"] += 1
            v.close()
            await v.open()
            if not await self._connect():
                return False
            self._resume_or_restart()
        elif self.needs_startup:
            await self._startup()
        elif self.guest and v.t.in_guided and not v.t.on_ground:
            self.guest = False
            self._event("resume", f"vehicle back in GUIDED at t={v.t.time_boot_s:.1f} s: commanding again")
            self._begin_commanding(np.array(v.t.pos_m))
        else:
            if not self.guest and self.commanding and not v.t.in_guided:
                self._enter_guest()
            await asyncio.sleep(0.1)  # a fixed pace: waking on every message would cost more than the decisions
        return True

    def _resume_or_restart(self) -> None:
        t = self.vehicle.t
        if t.armed and not t.on_ground:
            self.needs_startup = False
            self.guest = True  # resumes (and says so) as soon as it sees GUIDED
            if not t.in_guided:
                self._event("guest", f"vehicle flying in {t.mode}: waiting for GUIDED")
        else:
            self.needs_startup = True

    def _stop_commanding(self) -> None:
        if self._waiting is not None:
            self._waiting[3].cancel()
            self._waiting = None
        self._finish_step()
        self.commanding = False
        self._prev = None
        self.last_step_t_s = -math.inf

    def _enter_guest(self) -> None:
        self._stop_commanding()
        self.guest = True
        self.counters["guest_periods"] += 1
        self._event("guest", f"vehicle left GUIDED for {self.vehicle.t.mode}: not commanding until it is back")

    def _on_reboot(self, old_t_s: float, new_t_s: float) -> None:
        self._stop_commanding()
        self.guest = False
        self.needs_startup = True
        self.counters["reboots"] += 1
        self._event("reboot", f"vehicle clock went back from {old_t_s:.1f} s to {new_t_s:.1f} s: start-up again")

    async def _startup(self) -> None:
        v, t, p = self.vehicle, self.vehicle.t, self.policy
        assert p is not None
        self.counters["startups"] += 1
        try:
            heartbeats = t.heartbeats
            await self._request_streams()
            # A fresh heartbeat first: after a reboot the one we hold may describe the vehicle before it.
            await v.wait_until(lambda: t.heartbeats > heartbeats, 3.0)
            if t.armed and not t.on_ground:
                self.needs_startup = False
                if t.in_guided:
                    self._event("startup", f"vehicle already flying in GUIDED: taking over at {_fmt(t.pos_m)}")
                    self._begin_commanding(np.array(t.pos_m))
                else:
                    self.guest = True
                    self._event("guest", f"vehicle flying in {t.mode}: waiting for GUIDED")
                return
            alt = p.start_altitude_m
            self._event("startup", f"GUIDED, arm, take off to {alt:.1f} m")
            await v.set_mode("GUIDED")
            await v.arm()
            await v.takeoff(alt)
            if not await self._wait_takeoff(alt):
                return
            # Settle: hover one step at the start before taking control, so that the first observation's energy
            # is a hover step, as the training environment's episodes begin.
            reached_s = t.time_boot_s
            if not await v.wait_until(lambda: t.time_boot_s >= reached_s + p.dt_s or not t.in_guided, 30.0):
                return
            pos = np.array(t.pos_m)
            pos[2] = alt
            self.needs_startup = False
            self._event("airborne", f"at {_fmt(t.pos_m)}: holding until the first world step")
            self._begin_commanding(pos)
        except CommandRefused as exc:
            self.counters["refused_commands"] += 1
            log.warning("start-up: %s (MAV_RESULT %d %s); retrying in 2 s", exc, exc.result, result_name(exc.result))
            await self._sleep(2.0)
        except CommandTimeout as exc:
            log.warning("start-up: %s; retrying", exc)
            await self._sleep(1.0)

    async def _request_streams(self) -> None:
        assert self.policy is not None
        fast = 1.0 / self.policy.physics_rate_hz
        wanted = [(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, fast), (mavlink.MAVLINK_MSG_ID_SYS_STATUS, fast),
                  (mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 1.0), (mavlink.MAVLINK_MSG_ID_HEARTBEAT, 1.0)]
        if self.opts.origin_deg is not None:
            wanted.append((mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, fast))
        for msg_id, interval in wanted:
            try:
                await self.vehicle.set_message_interval(msg_id, interval)
            except CommandRefused as exc:
                log.warning("stream of message %d at %.3f s refused: %s", msg_id, interval, exc)

    async def _wait_takeoff(self, alt_m: float) -> bool:
        """Until the vehicle is within the tolerance of ``alt_m`` (False if it left GUIDED or we are stopping)."""
        t = self.vehicle.t
        while not self.stopping.is_set():
            if t.pos_m is not None and t.pos_m[2] >= alt_m - self.opts.takeoff_tolerance_m:
                return True
            if not t.in_guided:
                self.needs_startup = not t.armed
                if t.armed:
                    self.guest = True
                self._event("guest", f"take-off interrupted: vehicle in {t.mode}")
                return False
            if time.monotonic() - t.last_rx_wall_s > self.opts.silence_s:
                return False
            await self.vehicle.wait_change(0.5)
        return False

    @property
    def _publish_delay_s(self) -> float:
        p, sysid = self.policy, self.vehicle.t.sysid or 1
        ticks = max(1, round(p.dt_s * p.physics_rate_hz))
        return (1 + sysid % max(1, ticks - 2)) / p.physics_rate_hz if ticks > 2 else 0.0

    def _begin_commanding(self, hold_m: np.ndarray) -> None:
        t = self.vehicle.t
        self.commanding, self.guest = True, False
        self._prev, self.last_step_t_s = None, -math.inf
        self._send_target(hold_m, t.time_boot_s)
        self._announce()

    def _announce(self) -> None:
        """Tell the neighbours where we hold, before the steps begin (their tables know us at the first step)."""
        t = self.vehicle.t
        if self.bus is not None and t.pos_m is not None and math.isfinite(t.time_boot_s):
            self._publish(t.time_boot_s, t.pos_m, int(t.served or 0))

    async def _sleep(self, seconds: float) -> None:
        try:
            await asyncio.wait_for(self.stopping.wait(), seconds)
        except TimeoutError:
            pass

    async def _housekeeping(self) -> None:
        """1 Hz: our heartbeat, the policy file check, log flush, the summary file."""
        tick = 0
        while not self.stopping.is_set():
            self.vehicle.send_heartbeat()
            if self._reload or self.policy_file.changed():
                self._reload = False
                self.swap_policy()
            if self._log is not None:
                self._log.flush()
            self.write_summary()
            tick += 1
            await self._sleep(1.0 if tick > 2 else 0.5)

    def _request_reload(self) -> None:
        self._reload = True

    def swap_policy(self) -> bool:
        """Load, validate and swap the checkpoint (between two decisions: we run on the event loop)."""
        old = self.policy
        try:
            new = load_agent_policy(self.opts.policy_path, self.agent_index)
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
        self._stop_commanding()
        t = self.vehicle.t
        if not t.armed or t.on_ground:
            return
        mode = self.opts.on_exit.upper()
        try:
            await self.vehicle.set_mode(mode)
            log.info("stopping: vehicle left in %s", mode)
        except (CommandRefused, CommandTimeout) as exc:
            log.error("stopping: could not switch the vehicle to %s: %s", mode, exc)

    # -- decisions (on the receive path) ---------------------------------------------------------------------
    def _on_served(self, t_s: float, rx_ns: int) -> None:
        if self.opts.decide_on != "served":
            return
        p = self.policy
        if p is None or not getattr(p.spec, "neighbour_slots", 0) or not self.commanding:
            self._decide(t_s, rx_ns)
            return
        # Spec 2 observes the neighbours' state of this very step (as the training environment does): tell ours
        # at once, and decide when every neighbour heard lately has told its own, or at a short deadline.
        self._finish_step()
        pos, served = self.vehicle.t.pos_m, int(self.vehicle.t.served or 0)
        if pos is None:
            return
        self._publish(t_s, pos, served)
        waiting = {n.sysid for n in self.bus.table.all_fresh() if abs(n.t_s - t_s) > 1e-6}
        if not waiting:
            self._decide(t_s, rx_ns)
            return
        # At most until the vehicle's next physics tick (a later target would miss it) or neighbour_wait_s.
        timer = asyncio.get_running_loop().call_later(self.opts.neighbour_wait_s, self._decide_waiting, True)
        self._waiting = (t_s, rx_ns, waiting, timer)

    def _on_neighbour(self, n: Any) -> None:
        w = self._waiting
        if w is not None and abs(n.t_s - w[0]) <= 1e-6:
            w[2].discard(n.sysid)
            if not w[2]:
                self._decide_waiting(False)

    def _decide_waiting(self, timed_out: bool) -> None:
        w, self._waiting = self._waiting, None
        if w is None:
            return
        w[3].cancel()
        if timed_out:
            self.counters["neighbour_waits_timed_out"] += 1
        self._decide(w[0], w[1], published=True)

    def _publish(self, t_s: float, pos_m: Any, served: int) -> None:
        self.bus.publish_nowait(NeighbourMessage(self.vehicle.t.sysid, self.seq, self.boot, t_s,
                                                 tuple(float(x) for x in pos_m), served))
        self.seq += 1

    def _on_position(self, t_s: float, rx_ns: int) -> None:
        if self._waiting is not None and t_s > self._waiting[0] + 1e-6:
            self._decide_waiting(True)  # the vehicle's clock moved on: decide with what we heard
        if self._pending is not None and t_s >= self._pending.t_s + self._publish_delay_s - 1e-6:
            self._finish_step()
        if not self.commanding or self.policy is None:
            return
        dt = self.policy.dt_s
        if self.opts.decide_on == "time":
            if t_s >= self.last_step_t_s + dt - 1e-6:
                self._decide(t_s, rx_ns)
            return
        # Before the first world step (or when steps stop coming), keep the vehicle controlled with the last target.
        if self.last_target_m is not None and t_s - self.last_target_t_s >= 1.5 * dt and self.vehicle.t.in_guided:
            self.counters["keepalive_targets"] += 1
            self._send_target(self.last_target_m, t_s)
            self._announce()

    def _send_target(self, target_m: np.ndarray, t_s: float) -> int:
        self.last_target_m, self.last_target_t_s = target_m, t_s
        return self.vehicle.send_position_target(target_m, t_s)

    def _decide(self, t_s: float, rx_ns: int, published: bool = False) -> None:
        self._finish_step()  # no position report came since the last decision
        v, p = self.vehicle, self.policy
        t = v.t
        if not self.commanding or p is None or t.pos_m is None:
            return
        if not t.in_guided:
            self._enter_guest()
            return
        if t_s <= self.last_step_t_s + 1e-6:
            self.counters["duplicate_steps"] += 1
            return
        dt = p.dt_s
        contiguous = math.isfinite(self.last_step_t_s)
        if contiguous:
            gap = round((t_s - self.last_step_t_s) / dt)
            if gap > 1:
                self.counters["missed"] += gap - 1
                contiguous = False
        energy_j = v.energy.energy_between(self.last_step_t_s if contiguous else t_s - dt, t_s)
        if energy_j is None:
            energy_j = t.power_w * dt
            self.counters["energy_estimated"] += 1
        served = int(t.served or 0)
        pos = np.array(t.pos_m, dtype=float)
        observed: list = []
        if getattr(p.spec, "neighbour_slots", 0):  # spec 2: what the neighbours last broadcast, nearest first
            heard = observed = self.bus.table.neighbours(pos, p.spec.broadcast_range_m)
            obs = encode_neighbour_observation(
                p.spec, pos, np.float64(served), np.float64(energy_j),
                np.array([n.pos_m for n in heard], dtype=float).reshape(-1, 3),
                np.array([n.served for n in heard], dtype=float))
        else:
            obs = encode_observation(p.spec, pos, np.float64(served), np.float64(energy_j))
        q = p.q_values(obs)
        if np.isfinite(obs).all() and np.isfinite(q).all():
            action = int(q.argmax())
        else:
            action = HOVER
            self.counters["hover_fallbacks"] += 1
        target = action_targets(p.spec, pos, np.int64(action)) if np.isfinite(pos).all() else self.last_target_m
        if target is None:
            return
        sent_ns = self._send_target(target, t_s)
        self.last_step_t_s = t_s
        # The rest (bus message, reward, log) waits for a later position report of this step: at a step boundary
        # every agent of the fleet decides at once, and N agents' bus messages (N^2 receptions) would compete
        # with the decisions still to come. Each agent takes its own physics tick (by system id) to spread them.
        self._pending = _Step(t_s, pos, served, energy_j, obs, q, action, target, (sent_ns - rx_ns) / 1e6,
                              contiguous, t.mode, observed, published)

    def _finish_step(self) -> None:
        step, self._pending = self._pending, None
        if step is None:
            return
        p, t = self.policy, self.vehicle.t
        self.counters["decisions"] += 1
        if len(self.latencies_ms) < _LATENCY_KEEP:
            self.latencies_ms.append(step.latency_ms)
        wall = time.monotonic()
        if self._clock is not None and wall > self._clock[0]:
            rate = (step.t_s - self._clock[1]) / (wall - self._clock[0])
            self.clock_rate = 0.8 * self.clock_rate + 0.2 * rate if self.counters["decisions"] > 2 else rate
        self._clock = (wall, step.t_s)
        if step.latency_ms / 1000 * self.clock_rate > 1.0 / p.physics_rate_hz:
            self.counters["late"] += 1
        pos, served = step.pos_m, step.served
        if not step.published:
            self._publish(step.t_s, pos, served)
        heard = self.bus.table.neighbours(pos, p.spec.broadcast_range_m)
        positions = np.array([pos] + [n.pos_m for n in heard], dtype=float)
        counts = np.array([served] + [n.served for n in heard], dtype=float)
        neighbourhood = float(neighbourhood_connectivity(positions, counts, p.spec.broadcast_range_m)[0])
        r = None
        if step.contiguous and self._prev is not None:
            s_prev, nb_prev, e_prev = self._prev
            r = float(reward(np.float64(served), np.float64(s_prev), np.float64(neighbourhood), np.float64(nb_prev),
                             np.float64(step.energy_j), np.float64(e_prev)))
        self._prev = (served, neighbourhood, step.energy_j)
        if self._log is not None:
            self._log.write(json.dumps({
                "type": "decision", "t_s": round(step.t_s, 3), "step": self.counters["decisions"] - 1,
                "sysid": t.sysid, "mode": step.mode, "pos_m": _round(pos), "served": served,
                "energy_j": round(step.energy_j, 3), "power_w": round(t.power_w, 2), "obs": _round(step.obs, 6),
                "q": _round(step.q, 6), "action": step.action, "action_name": ACTION_NAMES[step.action],
                "target_m": _round(step.target_m), "reward": None if r is None else round(r, 6),
                "neighbourhood_served": neighbourhood,
                "neighbours": [_neighbour(n) for n in heard],
                **({"observed_neighbours": [_neighbour(n) for n in step.observed]} if step.observed else {}),
                "latency_ms": round(step.latency_ms, 4)}) + "\n")

    # -- reporting -------------------------------------------------------------------------------------------
    def _event(self, event: str, text: str, level: int = logging.INFO) -> None:
        log.log(level, "%s", text)
        if self._log is not None:
            t_s = self.vehicle.t.time_boot_s
            self._log.write(json.dumps({"type": "event", "t_s": round(t_s, 3) if math.isfinite(t_s) else None,
                                        "event": event, "text": text}) + "\n")

    def summary(self) -> dict[str, Any]:
        lat = np.array(self.latencies_ms) if self.latencies_ms else None
        c = self.counters
        return {
            "sysid": self.vehicle.t.sysid, "agent_index": getattr(self, "agent_index", None),
            "policy": str(self.policy.path if self.policy else self.opts.policy_path),
            "decisions": c["decisions"], "missed": c["missed"], "late": c["late"],
            "hover_fallbacks": c["hover_fallbacks"], "reconnects": c["reconnects"], "startups": c["startups"],
            "reboots": c["reboots"], "guest_periods": c["guest_periods"], "swaps": c["swaps"],
            "swaps_refused": c["swaps_refused"], "keepalive_targets": c["keepalive_targets"],
            "energy_estimated": c["energy_estimated"], "clock_rate": round(self.clock_rate, 3),
            "latency_ms": None if lat is None else {
                "p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99)), "max": float(lat.max()),
                "n": int(lat.size)},
            "bus": dict(self.bus.counters) | {f"rx_{k}": v for k, v in self.bus.table.counters.items()}
            if self.bus is not None else {},
            "link": dict(self.vehicle.link.counters),
        }

    def write_summary(self) -> None:
        path = self.opts.summary_path
        if path is None:
            return
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(json.dumps(self.summary(), indent=2) + "\n")
        tmp.replace(path)


def _neighbour(n: Any) -> dict[str, Any]:
    return {"sysid": n.sysid, "t_s": n.t_s, "pos_m": [float(x) for x in n.pos_m], "served": n.served}


def _round(values: Any, digits: int = 3) -> list[float]:
    return [round(float(x), digits) for x in np.asarray(values).ravel()]


def _fmt(pos: Any) -> str:
    return "?" if pos is None else "(" + ", ".join(f"{x:.1f}" for x in pos) + ") m"


assert N_ACTIONS == len(ACTION_NAMES)
