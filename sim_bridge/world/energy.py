"""Propulsion power of a rotary-wing UAV (Zeng, Xu, Zhang, IEEE TWC 2019, eq. 12) and its battery.

The letter's eq. 4 prints ``+ V^2 / (2 v0^2)`` inside the induced term, which would make induced power grow with
speed; Zeng's model has a minus, used here (SPEC.md). Climbing adds ``W * v_z`` (the work against gravity) when
the scenario enables it; descending adds nothing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .scenario import Scenario

__all__ = ["PropulsionModel"]


@dataclass(frozen=True)
class PropulsionModel:
    blade_profile_power_w: float
    induced_power_w: float
    rotor_tip_speed_mps: float
    hover_induced_velocity_mps: float
    parasite_coeff_kgpm: float  # 0.5 * d0 * rho * s * A, multiplies V^3
    climb_weight_n: float  # 0 when the climb term is switched off

    @classmethod
    def from_scenario(cls, s: Scenario) -> PropulsionModel:
        e = s.energy
        return cls(
            blade_profile_power_w=e.blade_profile_power_w,
            induced_power_w=e.induced_power_w,
            rotor_tip_speed_mps=e.rotor_tip_speed_mps,
            hover_induced_velocity_mps=e.hover_induced_velocity_mps,
            parasite_coeff_kgpm=0.5 * e.fuselage_drag_ratio * e.air_density_kgpm3 * e.rotor_solidity
            * e.rotor_disc_area_m2,
            climb_weight_n=e.weight_n if e.climb_power else 0.0,
        )

    @property
    def hover_power_w(self) -> float:
        return self.blade_profile_power_w + self.induced_power_w

    def power_w(self, speed_h_mps: np.ndarray | float, climb_mps: np.ndarray | float = 0.0) -> np.ndarray:
        """Power drawn at horizontal speed ``speed_h_mps`` and vertical speed ``climb_mps`` (up positive)."""
        v2 = np.square(speed_h_mps)
        v02 = self.hover_induced_velocity_mps**2
        blade = self.blade_profile_power_w * (1.0 + 3.0 * v2 / self.rotor_tip_speed_mps**2)
        # sqrt(sqrt(1 + V^4/(4 v0^4)) - V^2/(2 v0^2)), written as 1/sqrt(sqrt(1 + q^2) + q) with q = V^2/(2 v0^2),
        # which is the same number without the cancellation that loses precision at high speed.
        q = v2 / (2.0 * v02)
        induced = self.induced_power_w / np.sqrt(np.sqrt(1.0 + q * q) + q)
        parasite = self.parasite_coeff_kgpm * v2 * np.sqrt(v2)
        climb = self.climb_weight_n * np.maximum(climb_mps, 0.0)
        return blade + induced + parasite + climb
