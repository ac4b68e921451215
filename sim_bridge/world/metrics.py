"""Fleet metrics: energy efficiency (letter eq. 6), outage, energy and Jain's fairness, per step and per episode.

``eta_t = (sum of every user's rate x dt) / (sum of every UAV's energy in the step)`` in bit/J. The episode's EE is
its total bits over its total joules (not the mean of per-step ratios, which would overweight cheap steps); the
mean of per-step EE is reported beside it because it is what the letter's eq. 7 sums. Every array has a leading
world dimension ``[B]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import metrics_fused
from .parallel import one_range, over_worlds

__all__ = ["StepMetrics", "EpisodeMetrics", "jain_index"]


def jain_index(x: np.ndarray, total: np.ndarray | None = None) -> np.ndarray:
    """Jain's fairness ``(sum x)^2 / (n sum x^2)`` over the last axis; 0 where nobody got anything."""
    if total is None:
        total = x.sum(axis=-1, dtype=np.float64)
    square = np.einsum("...i,...i->...", x, x, dtype=np.float64)
    n = x.shape[-1]
    return np.divide(total * total, n * square, out=np.zeros_like(total, dtype=float), where=square > 0)


@dataclass
class StepMetrics:
    bits: np.ndarray  # [B] bits delivered to all users in the step
    energy_j: np.ndarray  # [B] energy spent by all UAVs in the step
    ee_bpj: np.ndarray  # [B] eq. 6
    outage: np.ndarray  # [B] share of users not connected
    jain: np.ndarray  # [B] fairness of the users' rates in the step

    @classmethod
    def compute(
        cls, rate_bps: np.ndarray, uav_energy_j: np.ndarray, served_count: np.ndarray, dt_s: float,
        compiled: bool = False, threads: int = 1,
    ) -> StepMetrics:
        """From the users' rates ``[B, U]``, the UAVs' step energy ``[B, N]`` and users served per UAV ``[B, N]``;
        ``compiled``: in one compiled pass where numba is installed (:mod:`.metrics_fused`, the same numbers), the
        worlds split over ``threads`` (:mod:`.parallel`)."""
        if compiled and metrics_fused.AVAILABLE:
            fields = np.empty((6, rate_bps.shape[0]))  # bits, energy, EE, outage, Jain, and each world's sum of squares
            if one_range(rate_bps.shape[0], threads):
                _compiled_metrics(rate_bps, uav_energy_j, served_count, dt_s, fields)
            else:
                over_worlds(lambda rows: _compiled_metrics(rate_bps[rows], uav_energy_j[rows], served_count[rows], dt_s,
                                                           fields[:, rows]), rate_bps.shape[0], threads)
            return cls(*fields[:5])
        rate_sum = rate_bps.sum(axis=-1, dtype=np.float64)
        bits = rate_sum * dt_s
        energy = uav_energy_j.sum(axis=-1)
        ee = np.divide(bits, energy, out=np.zeros_like(bits), where=energy > 0)
        outage = 1.0 - served_count.sum(axis=-1) / rate_bps.shape[-1]
        return cls(bits=bits, energy_j=energy, ee_bpj=ee, outage=outage, jain=jain_index(rate_bps, rate_sum))


def _compiled_metrics(rate_bps: np.ndarray, uav_energy_j: np.ndarray, served_count: np.ndarray, dt_s: float,
                      fields: np.ndarray) -> None:
    """StepMetrics' fields into ``fields [6, B]`` (the last row: each world's sum of squared rates, summed as
    jain_index sums it, by numpy's einsum) in :mod:`.metrics_fused`'s pass."""
    square = np.einsum("...i,...i->...", rate_bps, rate_bps, dtype=np.float64, out=fields[5])
    metrics_fused.step_metrics(rate_bps, uav_energy_j, served_count, square, dt_s, *fields[:5])


class EpisodeMetrics:
    """Accumulates :class:`StepMetrics` (and each user's bits) over an episode of ``B`` worlds."""

    def __init__(self, n_worlds: int, n_users: int, compiled: bool = False):
        """``compiled``: :meth:`add` in one compiled pass where numba is installed (the same numbers)."""
        self.compiled = compiled and metrics_fused.AVAILABLE
        self.steps = 0
        self.bits = np.zeros(n_worlds)
        self.energy_j = np.zeros(n_worlds)
        self._outage_sum = np.zeros(n_worlds)
        self._ee_sum = np.zeros(n_worlds)
        self.user_bits = np.zeros((n_worlds, n_users))

    def add(self, step: StepMetrics, rate_bps: np.ndarray, dt_s: float) -> None:
        self.steps += 1
        if self.compiled:
            metrics_fused.episode_add(step.bits, step.energy_j, step.outage, step.ee_bpj, rate_bps, np.float32(dt_s),
                                      self.bits, self.energy_j, self._outage_sum, self._ee_sum, self.user_bits)
            return
        self.bits += step.bits
        self.energy_j += step.energy_j
        self._outage_sum += step.outage
        self._ee_sum += step.ee_bpj
        self.user_bits += rate_bps * dt_s

    @property
    def ee_bpj(self) -> np.ndarray:
        """Episode EE: total bits over total joules, per world."""
        return np.divide(self.bits, self.energy_j, out=np.zeros_like(self.bits), where=self.energy_j > 0)

    @property
    def mean_step_ee_bpj(self) -> np.ndarray:
        return self._ee_sum / max(1, self.steps)

    @property
    def outage(self) -> np.ndarray:
        return self._outage_sum / max(1, self.steps)

    @property
    def jain(self) -> np.ndarray:
        """Fairness of the users' bits over the whole episode."""
        return jain_index(self.user_bits)

    def summary(self) -> dict[str, float]:
        """Means over the worlds, as plain floats (for logs and JSON)."""
        return {
            "ee_bpj": float(self.ee_bpj.mean()),
            "mean_step_ee_bpj": float(self.mean_step_ee_bpj.mean()),
            "outage": float(self.outage.mean()),
            "energy_j": float(self.energy_j.mean()),
            "bits": float(self.bits.mean()),
            "jain": float(self.jain.mean()),
            "steps": self.steps,
        }
