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
    :meth:`energy_between` answers the energy spent between two vehicle times from the recent history.
    """

    def __init__(self, history: int = 256):
        self._samples: deque[tuple[float, float]] = deque(maxlen=history)  # (t_s, cumulative J)
        self.total_j = 0.0

    def reset(self) -> None:
        self._samples.clear()
        self.total_j = 0.0

    def add(self, t_s: float, power_w: float) -> None:
        if self._samples:
            t_prev = self._samples[-1][0]
            if t_s <= t_prev:
                return  # the same tick again (or a clock that went back: the vehicle handles that)
            if t_s - t_prev <= 5.0:  # a long gap (the link was down) is unknown energy, not a ramp
                self.total_j += max(0.0, power_w) * (t_s - t_prev)
        self._samples.append((t_s, self.total_j))

    def cumulative_at(self, t_s: float) -> float | None:
        """Energy counter at vehicle time ``t_s`` (the last sample at or before it), None if not in the history."""
        samples = self._samples
        if not samples or t_s < samples[0][0] - 1e-6:
            return None
        for t, cum in reversed(samples):
            if t <= t_s + 1e-6:
                return cum
        return None

    def energy_between(self, t0_s: float, t1_s: float) -> float | None:
        e0, e1 = self.cumulative_at(t0_s), self.cumulative_at(t1_s)
        return None if e0 is None or e1 is None else e1 - e0
