"""The battery: a store of energy that propulsion drains, shared by the training world and the MAVLink vehicles.

One model serves both (SPEC.md): a step or a physics tick draws what the propulsion asked for, or what is left;
an empty battery ends the flight. Arrays of any shape (the world's ``[B, N]``) or plain floats (one vehicle).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .scenario import Scenario

__all__ = ["BatteryModel"]


@dataclass(frozen=True)
class BatteryModel:
    capacity_j: float
    capacity_mah: float
    nominal_voltage_v: float

    @classmethod
    def from_scenario(cls, s: Scenario) -> BatteryModel:
        b = s.battery
        return cls(capacity_j=b.capacity_j, capacity_mah=b.capacity_mah, nominal_voltage_v=b.nominal_voltage_v)

    def drain(self, battery_j, energy_j):
        """``(battery left, energy drawn)``: the energy asked for, or what is left of it (J)."""
        spent_j = np.minimum(energy_j, battery_j)
        return battery_j - spent_j, spent_j

    @staticmethod
    def empty(battery_j):
        """Whether nothing is left: the flight is over."""
        return battery_j <= 0.0

    def remaining_fraction(self, battery_j):
        return np.maximum(battery_j, 0.0) / self.capacity_j

    def used_mah(self, battery_j):
        """Charge drawn so far at the nominal voltage (mAh), as a battery monitor reports it."""
        return (self.capacity_j - battery_j) / (self.nominal_voltage_v * 3.6)

    def fraction_of_mah(self, mah: float) -> float:
        """The share of capacity that ``mah`` is (ArduPilot states battery thresholds in mAh)."""
        return mah / self.capacity_mah
