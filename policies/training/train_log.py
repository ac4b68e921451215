"""The per-episode log of ``uav-train``: one row of metrics per episode, in ``metrics.csv`` and, when tensorboard
is installed, as TensorBoard scalars under ``tb/``."""

from __future__ import annotations

import csv
from pathlib import Path

__all__ = ["METRIC_FIELDS", "OUTCOME_FIELDS", "EpisodeLog"]

METRIC_FIELDS = ["episode", "env_steps", "learning_steps", "epsilon", "ee_bpj", "mean_step_ee_bpj", "outage",
                 "energy_j", "jain", "mean_reward", "loss", "wall_s"]
# How the episode went: what a policy's metadata averages over its last episodes.
OUTCOME_FIELDS = METRIC_FIELDS[4:11]


class EpisodeLog:
    """Writes each episode's row to ``folder/metrics.csv`` (and TensorBoard); :meth:`close` at the end."""

    def __init__(self, folder: Path):
        self.folder = folder
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:  # tensorboard is optional
            self.writer = None
        else:
            self.writer = SummaryWriter(str(folder / "tb"))

    def write(self, rows: list[dict[str, float]]) -> None:
        """Log ``rows[-1]``; the file is started over (with every row of ``rows``) at episode 1 or when missing,
        e.g. after a resume into a fresh folder."""
        row = rows[-1]
        path = self.folder / "metrics.csv"
        new = not path.exists() or row["episode"] == 1
        with path.open("w" if new else "a", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=METRIC_FIELDS)
            if new:
                w.writeheader()
            w.writerows(rows if new else [row])
        if self.writer is not None:
            for key in ["epsilon", *OUTCOME_FIELDS]:
                self.writer.add_scalar(f"train/{key}", row[key], row["episode"])

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
