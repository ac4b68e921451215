"""Propulsion energy from voltage x current samples, on the vehicle clock (``time_boot_ms``, not the wall clock).

The agent integrates its own vehicle's SYS_STATUS this way for the observation's energy feature; the payload world
integrates every autopilot's to measure the fleet's energy efficiency from the batteries.
"""

from __future__ import annotations

from collections import deque

__all__ = ["EnergyMeter"]


class EnergyMeter:
    """Propulsion energy from voltage x current samples, on the vehicle clock.

    Each SYS_STATUS reports the power of the interval that ended when it was sent, so energy grows by
    ``P * (t - t_previous_sample)`` (exact when samples come at the physics rate, as the agent asks for).
    :meth:`energy_between` answers the energy spent between two vehicle times from the recent history; a time
    between two samples gets the energy up to it at the later sample's power (the power of that interval), and a
    time after the latest sample the latest power carried on: a step closed by a position report that comes before
    the same tick's SYS_STATUS, or power reported less often than positions, still counts the whole step.
    """

    MAX_GAP_S = 5.0  # a longer gap (the link was down) is unknown energy, not a ramp

    def __init__(self, history: int = 256):
        self._samples: deque[tuple[float, float]] = deque(maxlen=history)  # (t_s, cumulative J)
        self.total_j = 0.0
        self.power_w = 0.0  # the latest sample's

    def reset(self) -> None:
        self._samples.clear()
        self.total_j = 0.0
        self.power_w = 0.0

    def add(self, t_s: float, power_w: float) -> None:
        if self._samples:
            t_prev = self._samples[-1][0]
            if t_s <= t_prev:
                return  # the same tick again (or a clock that went back: the vehicle handles that)
            if t_s - t_prev <= self.MAX_GAP_S:
                self.total_j += max(0.0, power_w) * (t_s - t_prev)
        self._samples.append((t_s, self.total_j))
        self.power_w = max(0.0, power_w)

    def cumulative_at(self, t_s: float) -> float | None:
        """Energy counter at vehicle time ``t_s``; None if it lies outside the history (or past a long gap)."""
        samples = self._samples
        if not samples or t_s < samples[0][0] - 1e-6:
            return None
        later: tuple[float, float] | None = None
        for t, cum in reversed(samples):
            if t <= t_s + 1e-6:
                if t >= t_s - 1e-6:
                    return cum  # a sample at t_s itself
                if later is None:  # after the latest sample: its power goes on
                    return cum + self.power_w * (t_s - t) if t_s - t <= self.MAX_GAP_S else None
                t1, cum1 = later
                return cum + (cum1 - cum) * (t_s - t) / (t1 - t)
            later = (t, cum)
        return None

    def energy_between(self, t0_s: float, t1_s: float) -> float | None:
        e0, e1 = self.cumulative_at(t0_s), self.cumulative_at(t1_s)
        return None if e0 is None or e1 is None else e1 - e0
