"""The simulator's record (``uav-sim --record FILE``): one JSON line per world step.

Keys of a row: ``t_s`` (vehicle time of the step), ``step`` (0 is the episode start, see :mod:`.episode`),
``ee_bpj``, ``outage``, ``bits`` and ``energy_j`` (the fleet's, over this step), ``users`` (``x_m``, ``y_m``: every
user's position, 0.1 m), and per vehicle ``sysid``, ``x_m``, ``y_m``, ``h_m``, ``mode``, ``armed``, ``served``,
``power_w`` (mean of the last physics tick), ``energy_j`` (this step), ``battery_j`` and ``target_late`` (a
controlled vehicle whose position target for this step came after the step's first physics tick, or never came).
Fleet EE over a run is ``sum(bits) / sum(energy_j)`` over the rows with ``step >= 1``: row 0 is the state the
episode starts from, and its energy is the last ``dt_s`` before it.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sim_bridge.world import StepMetrics

from .copter import CopterMode, SimCopter

__all__ = ["StepRecord", "copter_entries", "step_row"]


class StepRecord:
    """The open record file; opened at once, so that an unwritable path is refused before any port binds."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = self.path.open("w", buffering=1)  # line-buffered: a live reader sees every finished step

    @classmethod
    def open_or_refuse(cls, path: str | Path | None, error: type[Exception]) -> StepRecord | None:
        """The record at ``path`` (None: no record), or ``error`` saying why it cannot be written."""
        if path is None:
            return None
        try:
            return cls(path)
        except OSError as exc:
            where = f" ({exc.filename})" if exc.filename and str(exc.filename) != str(path) else ""
            raise error(f"cannot write the record to {path}: {exc.strerror or exc}{where}") from exc

    def write(self, row: dict[str, Any]) -> None:
        self._file.write(json.dumps(row) + "\n")

    def close(self) -> None:
        self._file.close()


def step_row(t_s: float, step: int, metrics: StepMetrics, vehicles: Sequence[dict[str, Any]],
             user_xy_m: np.ndarray) -> dict[str, Any]:
    """One row; ``user_xy_m [U, 2]`` and one entry per vehicle (:func:`copter_entries`, or the payload world's)."""
    users = np.round(np.asarray(user_xy_m, dtype=float), 1)
    return {
        "t_s": round(t_s, 6),
        "step": step,
        "ee_bpj": float(metrics.ee_bpj[0]),
        "outage": float(metrics.outage[0]),
        "bits": float(metrics.bits[0]),
        "energy_j": float(metrics.energy_j[0]),
        "users": {"x_m": users[:, 0].tolist(), "y_m": users[:, 1].tolist()},
        "vehicles": list(vehicles),
    }


def copter_entries(copters: Sequence[SimCopter], energy_j: np.ndarray, late: Sequence[bool]) -> list[dict[str, Any]]:
    """The simulated vehicles' entries of a row; ``energy_j [N]`` and ``late [N]`` of this step."""
    return [
        {"sysid": c.sysid, "x_m": round(float(c.pos_m[0]), 3), "y_m": round(float(c.pos_m[1]), 3),
         "h_m": round(float(c.pos_m[2]), 3), "mode": CopterMode.NAMES.get(c.mode, str(c.mode)),
         "armed": c.armed, "served": c.served_users, "power_w": round(c.power_w, 3),
         "energy_j": round(float(e), 3), "battery_j": round(c.battery_j, 1), "target_late": bool(lt)}
        for c, e, lt in zip(copters, energy_j, late, strict=True)
    ]
