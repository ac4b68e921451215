"""One decision per world step, on the receive path: the step clock, the observation, the network, the target.

The NAMED_VALUE_INT ``SERVED`` datagram closes a world step (once per ``dt`` of vehicle time); on it the agent
builds the observation with :mod:`policies.mdp` from telemetry (position, users served, the step's energy from
SYS_STATUS voltage x current), runs its network and sends exactly one SET_POSITION_TARGET_LOCAL_NED. A few
physics ticks later (its own tick, by system id, so that a fleet's bus messages do not all land at the step
boundary) it publishes its neighbour message and computes and logs the step's reward with the training code's
functions. A spec-2 policy observes its neighbours' state of the same step, as the training environment does: its
own message goes out at ``SERVED`` and the decision waits for every neighbour heard lately that can be within
broadcast range now (at most ``neighbour_wait_s``, and never past the vehicle's next physics tick): one last heard
farther than the range plus what it can fly since cannot be in the observation, and its message is not waited
for (a spec that counts its k nearest neighbours waits for all). Which step a message describes is the
world's step index (NAMED_VALUE_INT ``STEP``, sent before ``SERVED`` by uav-sim and the payload world): the
fleet's autopilots may each keep a clock of their own. Without a radio payload
(``decide_on="time"``) the first position report of a new step closes it. Non-finite observations or Q-values mean
hover. Between steps the last target is repeated (every 1.5 steps) so the vehicle stays controlled.
"""

from __future__ import annotations

import asyncio
import math
import os
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from policies import mdp_one
from policies.mdp import ACTION_NAMES, own_neighbourhood_totals, reward

from .bus import NeighbourMessage
from .policy import AgentPolicy
from .vehicle import Vehicle

__all__ = ["StepLoop"]

HOVER = ACTION_NAMES.index("hover")
KEEPALIVE_DELAY_S = 0.005  # wall s a due keepalive target waits for a SERVED of the same tick
# How far a neighbour may have flown since its last message, per world step it is behind, in the policy's longest
# move (horizontal and vertical together): a vehicle following its targets covers one; twice, for one flown faster.
REACH_MOVES_PER_STEP = 2.0
_LATENCY_KEEP = 200_000


@dataclass
class _Step:
    """A decision made: what its bookkeeping after the target went out needs."""

    t_s: float
    world_step: int | None  # the world's step index (STEP), if the vehicle tells it
    pos_m: np.ndarray
    served: int
    energy_j: float
    obs: np.ndarray
    q: np.ndarray
    action: int
    target_m: np.ndarray
    latency_ms: float
    cpu_ms: float  # this process's CPU time from the step's close to the target's sendto
    contiguous: bool
    mode: str
    observed: list  # the neighbours the observation holds (spec 2), as heard at the decision
    heard: list  # every fresh neighbour at the decision (the logged reward's neighbourhood comes from these)
    published: bool  # its neighbour message went out before the decision (spec 2)


@dataclass
class _Waiting:
    """Spec 2: a decision waiting for the neighbours' messages of its step."""

    t_s: float
    rx_ns: int
    sysids: set[int]  # the neighbours still to tell their state of this step
    timer: asyncio.TimerHandle  # the deadline: decide with what was heard
    step: int | None  # the world's step index, if the vehicle tells it


class StepLoop:
    """The decisions of one agent; the agent sets ``policy`` and ``bus`` and turns it on with :meth:`begin`."""

    def __init__(self, vehicle: Vehicle, counters: Counter, *, decide_on: str = "served",
                 neighbour_wait_s: float = 0.020, write_log: Callable[[dict[str, Any]], None] | None = None,
                 on_left_guided: Callable[[], None] = lambda: None):
        self.vehicle = vehicle
        self.counters = counters
        self.decide_on = decide_on
        self.neighbour_wait_s = neighbour_wait_s
        self.write_log = write_log
        self.on_left_guided = on_left_guided
        self.policy: AgentPolicy | None = None
        self.bus: Any = None
        self.boot = os.urandom(8).hex()  # our boot nonce on the bus: a restarted agent is not a replay
        self.seq = 0
        self.commanding = False  # sending targets (after start-up, in GUIDED, telemetry alive)
        self.last_step_t_s = -math.inf
        self.last_target_m: np.ndarray | None = None
        self.last_target_t_s = -math.inf
        self._keepalive_timer: asyncio.TimerHandle | None = None  # a keepalive target about to go out
        self.latencies_ms: list[float] = []
        self.clock_rate = 1.0  # vehicle seconds per wall second, measured
        self._prev: tuple[int, float, float] | None = None  # (served, neighbourhood, energy) of the last step
        self._served_of: dict[int, int] = {}  # users served each neighbour reported at the last step (by sysid)
        self._pending: _Step | None = None  # the decision whose bus message, reward and log are still to come
        self._waiting: _Waiting | None = None
        self._clock: tuple[float, float] | None = None  # (wall, vehicle) of the last step, for the clock rate
        self._closed_cpu_ns = 0  # thread CPU time when the step being decided closed

    def begin(self, hold_m: np.ndarray) -> None:
        t = self.vehicle.t
        self.commanding = True
        self._prev, self.last_step_t_s = None, -math.inf
        self._send_target(hold_m, t.time_boot_s)
        self._announce()

    def _announce(self) -> None:
        """Tell the neighbours where we hold, before the steps begin (their tables know us at the first step)."""
        t = self.vehicle.t
        if self.bus is not None and t.pos_m is not None and math.isfinite(t.time_boot_s):
            self._publish(t.time_boot_s, None, t.pos_m, int(t.served or 0))

    def stop(self) -> None:
        if self._waiting is not None:
            self._waiting.timer.cancel()
            self._waiting = None
        if self._keepalive_timer is not None:
            self._keepalive_timer.cancel()
            self._keepalive_timer = None
        self._finish_step()
        self.commanding = False
        self._prev = None
        self.last_step_t_s = -math.inf

    @property
    def _publish_delay_s(self) -> float:
        p, sysid = self.policy, self.vehicle.t.sysid or 1
        ticks = max(1, round(p.dt_s * p.physics_rate_hz))
        return (1 + sysid % max(1, ticks - 2)) / p.physics_rate_hz if ticks > 2 else 0.0

    def on_served(self, t_s: float, rx_ns: int) -> None:
        if self.decide_on != "served":
            return
        self._closed_cpu_ns = time.thread_time_ns()
        step = self._step_of(t_s)
        if self.bus is not None and step is not None:
            self.bus.table.own_step = step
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
        self._publish(t_s, step, pos, served)
        waiting = {n.sysid for n in self.bus.table.all_fresh()
                   if not _same_step(n, t_s, step) and self._may_be_in_range(n, pos, t_s, step)}
        if not waiting:
            self._decide(t_s, rx_ns)
            return
        # At most until the vehicle's next physics tick (a later target would miss it) or neighbour_wait_s.
        timer = asyncio.get_running_loop().call_later(self.neighbour_wait_s, self._decide_waiting, True)
        self._waiting = _Waiting(t_s, rx_ns, waiting, timer, step)

    def _may_be_in_range(self, n: Any, pos_m: Any, t_s: float, step: int | None) -> bool:
        """Whether neighbour ``n`` can be within broadcast range of ``pos_m`` now, from where it last said it was:
        only then does the observation need its message of this step."""
        p = self.policy
        spec = p.spec
        if spec.neighbourhood_nearest:  # the k nearest count, however far: the logged reward needs them all
            return True
        behind = step - n.step if step is not None and n.step is not None else round((t_s - n.t_s) / p.dt_s)
        reach_m = REACH_MOVES_PER_STEP * math.hypot(spec.horizontal_step_m, spec.vertical_step_m) * max(1, behind)
        return n.distance_m(pos_m) <= spec.broadcast_range_m + reach_m

    def on_neighbour(self, n: Any) -> None:
        w = self._waiting
        if w is not None and _same_step(n, w.t_s, w.step):
            w.sysids.discard(n.sysid)
            if not w.sysids:
                self._decide_waiting(False)

    def _decide_waiting(self, timed_out: bool) -> None:
        w, self._waiting = self._waiting, None
        if w is None:
            return
        w.timer.cancel()
        if timed_out:
            self.counters["neighbour_waits_timed_out"] += 1
        self._decide(w.t_s, w.rx_ns, published=True)

    def _step_of(self, t_s: float) -> int | None:
        """The world's step index of the step closed at vehicle time ``t_s`` (its STEP came just before SERVED),
        or None from a vehicle that does not tell it."""
        t = self.vehicle.t
        return t.step_index if t.step_index is not None and abs(t.step_t_s - t_s) <= 1e-6 else None

    def _publish(self, t_s: float, step: int | None, pos_m: Any, served: int) -> None:
        bus = self.bus
        bus.publish_nowait(NeighbourMessage(self.vehicle.t.sysid, self.seq, self.boot, t_s,
                                            tuple(float(x) for x in pos_m), served, step=step, fleet=bus.table.fleet))
        self.seq += 1

    def on_position(self, t_s: float, rx_ns: int) -> None:
        if self._waiting is not None and t_s > self._waiting.t_s + 1e-6:
            self._decide_waiting(True)  # the vehicle's clock moved on: decide with what we heard
        if self._pending is not None and t_s >= self._pending.t_s + self._publish_delay_s - 1e-6:
            self._finish_step()
        if not self.commanding or self.policy is None:
            return
        dt = self.policy.dt_s
        if self.decide_on == "time":
            if t_s >= self.last_step_t_s + dt - 1e-6:
                self._closed_cpu_ns = time.thread_time_ns()
                self._decide(t_s, rx_ns)
            return
        # Before the first world step (or when steps stop coming), keep the vehicle controlled with the last target;
        # not at once: the tick's SERVED (sent after its position report) may be on its way, and a lockstep world
        # would take a repeated target for the step's decision. It goes out KEEPALIVE_DELAY_S later unless a SERVED
        # of this tick came meanwhile (then the decision sends the target).
        due = self.last_target_m is not None and t_s - self.last_target_t_s >= 1.5 * dt and self.vehicle.t.in_guided
        if due and self._keepalive_timer is None:
            self._keepalive_timer = asyncio.get_running_loop().call_later(KEEPALIVE_DELAY_S, self._keepalive, t_s)

    def _keepalive(self, t_s: float) -> None:
        self._keepalive_timer = None
        t = self.vehicle.t
        if (not self.commanding or self.last_target_m is None or not t.in_guided or self._waiting is not None
                or t.served_t_s >= t_s - 1e-6 or self.last_target_t_s >= t_s - 1e-6):
            return
        self.counters["keepalive_targets"] += 1
        self._send_target(self.last_target_m, t_s)
        self._announce()

    def _send_target(self, target_m: np.ndarray, t_s: float) -> int:
        self.last_target_m, self.last_target_t_s = target_m, t_s
        return self.vehicle.send_position_target(target_m, t_s)

    def _decide(self, t_s: float, rx_ns: int, published: bool = False) -> None:
        self._finish_step()  # no position report came since the last decision
        if not self._may_decide(t_s):
            return
        p, t = self.policy, self.vehicle.t
        contiguous, energy_j = self._step_energy(t_s, p.dt_s)
        served = int(t.served or 0)
        pos = np.array(t.pos_m, dtype=float)
        # Read once at the decision: by the time the step is logged, a neighbour may have told its next step. A
        # spec-1 observation does not need it: read after the target went out (no event runs in between).
        fresh = self.bus.table.all_fresh() if getattr(p.spec, "neighbour_slots", 0) else None
        obs, observed = self._observe(p, pos, served, energy_j, fresh)
        q = p.q_values(obs)
        action = _greedy(obs, q)
        if action is None:
            action = HOVER
            self.counters["hover_fallbacks"] += 1
        target = mdp_one.action_target(p.spec, pos, action) if _finite(t.pos_m) else self.last_target_m
        if target is None:
            return
        sent_ns = self._send_target(target, t_s)
        cpu_ms = (time.thread_time_ns() - self._closed_cpu_ns) / 1e6
        self.last_step_t_s = t_s
        if fresh is None:
            fresh = self.bus.table.all_fresh()
        # The rest (bus message, reward, log) waits for a later position report of this step: at a step boundary
        # every agent of the fleet decides at once, and N agents' bus messages (N^2 receptions) would compete
        # with the decisions still to come. Each agent takes its own physics tick (by system id) to spread them.
        self._pending = _Step(t_s, self._step_of(t_s), pos, served, energy_j, obs, q, action, target,
                              (sent_ns - rx_ns) / 1e6, cpu_ms, contiguous, t.mode, observed, fresh, published)

    def _may_decide(self, t_s: float) -> bool:
        """Whether a decision is due at ``t_s`` (commanding, a policy and a position, in GUIDED, a new step)."""
        t = self.vehicle.t
        if not self.commanding or self.policy is None or t.pos_m is None:
            return False
        if not t.in_guided:
            self.on_left_guided()
            return False
        if t_s <= self.last_step_t_s + 1e-6:
            self.counters["duplicate_steps"] += 1
            return False
        return True

    def _step_energy(self, t_s: float, dt: float) -> tuple[bool, float]:
        """(whether the step follows the last decided one, the energy spent over it), counting missed steps."""
        contiguous = math.isfinite(self.last_step_t_s)
        if contiguous:
            gap = round((t_s - self.last_step_t_s) / dt)
            if gap > 1:
                self.counters["missed"] += gap - 1
                contiguous = False
        energy_j = self.vehicle.energy.energy_between(self.last_step_t_s if contiguous else t_s - dt, t_s)
        if energy_j is None:
            energy_j = self.vehicle.t.power_w * dt
            self.counters["energy_estimated"] += 1
        return contiguous, energy_j

    @staticmethod
    def _observe(p: AgentPolicy, pos: np.ndarray, served: int, energy_j: float,
                 fresh: list | None) -> tuple[np.ndarray, list]:
        """The observation, and (spec 2) the neighbours it holds: what they last broadcast, nearest first."""
        # policies.mdp's numbers, computed in Python floats for one UAV (policies.mdp_one, held to it by tests)
        if fresh is None:
            return mdp_one.observation(p.spec, pos, served, energy_j), []
        spec, at_m = p.spec, tuple(pos.tolist())  # math.dist of two tuples: no numpy scalars per neighbour
        heard = [n for n in fresh if n.distance_m(at_m) <= spec.broadcast_range_m]
        obs = mdp_one.neighbour_observation(spec, at_m, served, energy_j, [n.pos_m for n in heard],
                                            [n.served for n in heard])
        return obs, heard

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
        # The agent's own view: a decision slower than one physics tick of vehicle time. Whether a target came
        # late is the vehicle's to say (uav-sim's record: target_late).
        if step.latency_ms / 1000 * self.clock_rate > 1.0 / p.physics_rate_hz:
            self.counters["slow_decisions"] += 1
        pos, served = step.pos_m, step.served
        if not step.published:
            self._publish(step.t_s, step.world_step, pos, served)
        r, neighbourhood, heard = self._logged_reward(step)
        if self.write_log is not None:
            self.write_log({
                "type": "decision", "t_s": round(step.t_s, 3), "step": self.counters["decisions"] - 1,
                "world_step": step.world_step,
                "sysid": t.sysid, "mode": step.mode, "pos_m": _round(pos), "served": served,
                "energy_j": round(step.energy_j, 3), "power_w": round(t.power_w, 2), "obs": _round(step.obs, 6),
                "q": _round(step.q, 6), "action": step.action, "action_name": ACTION_NAMES[step.action],
                "target_m": _round(step.target_m), "reward": None if r is None else round(r, 6),
                "neighbourhood_served": neighbourhood,
                "neighbours": [_neighbour(n) for n in heard],
                **({"observed_neighbours": [_neighbour(n) for n in step.observed]} if step.observed else {}),
                "latency_ms": round(step.latency_ms, 4), "cpu_ms": round(step.cpu_ms, 4)})

    def _logged_reward(self, step: _Step) -> tuple[float | None, float, list]:
        """The reward of policies.mdp as this UAV can compute it from what it heard (logged, never acted on):
        ``(reward or None, neighbourhood total, the neighbours it counts)``."""
        spec, pos, served = self.policy.spec, step.pos_m, step.served
        k = spec.neighbourhood_nearest
        heard = [n for n in step.heard if k or n.distance_m(pos) <= spec.broadcast_range_m]
        if k:  # the k nearest others now, against what the same UAVs reported at this UAV's previous step
            heard = sorted(heard, key=lambda n: (n.distance_m(pos), n.sysid))[:k]
        neighbourhood, before = own_neighbourhood_totals(
            spec, pos, served, np.array([n.pos_m for n in heard], dtype=float),
            np.array([n.served for n in heard], dtype=float),
            np.array([self._served_of.get(n.sysid, n.served) for n in heard], dtype=float),
            self._prev[1] if self._prev is not None else math.nan)
        if not k and self._prev is None:
            before = neighbourhood
        r = None
        if step.contiguous and self._prev is not None:
            s_prev, _, e_prev = self._prev
            r = float(reward(np.float64(served), np.float64(s_prev), np.float64(neighbourhood), np.float64(before),
                             np.float64(step.energy_j), np.float64(e_prev), spec.coop_tie))
        self._prev = (served, neighbourhood, step.energy_j)
        if k:
            self._served_of = {n.sysid: n.served for n in step.heard}
        return r, neighbourhood, heard


def _finite(values: Any) -> bool:
    return all(map(math.isfinite, values))


def _greedy(obs: np.ndarray, q: np.ndarray) -> int | None:
    """``argmax q`` (the first of equal maxima, as numpy's), or None where an observation or a Q-value is not
    finite. In Python floats: after a world step's sleep, each numpy call on this path costs some 10 µs of a cold
    cache, more than the arithmetic."""
    values = q.tolist()
    if not (_finite(obs.tolist()) and _finite(values)):
        return None
    return values.index(max(values))


def _same_step(n: Any, t_s: float, step: int | None) -> bool:
    """Whether neighbour entry ``n`` describes our step: by the world's step index where we know it, else (a
    fleet on one clock without STEP) by the vehicle time."""
    return n.step == step if step is not None else abs(n.t_s - t_s) <= 1e-6


def _neighbour(n: Any) -> dict[str, Any]:
    return {"sysid": n.sysid, "t_s": n.t_s, "step": n.step, "pos_m": [float(x) for x in n.pos_m],
            "served": n.served}


def _round(values: Any, digits: int = 3) -> list[float]:
    return [round(float(x), digits) for x in np.asarray(values).ravel()]
