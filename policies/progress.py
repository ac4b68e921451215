"""One progress bar for every long command (training, evaluation, the sweep, the benchmarks that evaluate): rich's,
on stderr, so that stdout keeps only the results.

    with StepProgress(total_steps, "eval") as bar:
        for ...:
            bar.advance(n_worlds)
            bar.note(f"EE {ee / 1e6:.2f} Mbit/J")

Disabled (``enabled=False``) it costs nothing and shows nothing; on a stderr that is not a terminal rich draws the
bar once at the end instead of refreshing it.
"""

from __future__ import annotations

from typing import Any

__all__ = ["StepProgress"]


class StepProgress:
    """A bar over ``total`` world steps with elapsed and remaining time; ``advance(k)`` and ``note(text)``."""

    def __init__(self, total: int, what: str, *, enabled: bool = True, done: int = 0, unit: str = "world steps"):
        self.total, self.what, self.enabled, self.done, self.unit = total, what, enabled and total > 0, done, unit
        self._bar: Any = None
        self._task: Any = None

    def __enter__(self) -> StepProgress:
        return self.start()

    def __exit__(self, *exc: Any) -> bool:
        self.close()
        return False

    def start(self) -> StepProgress:
        if not self.enabled:
            return self
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        self._bar = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                             TextColumn(self.unit), TimeElapsedColumn(), TextColumn("left"), TimeRemainingColumn(),
                             TextColumn("{task.fields[note]}"), console=Console(stderr=True))
        self._bar.start()
        self._task = self._bar.add_task(self.what, total=self.total, completed=self.done, note="")
        return self

    def advance(self, steps: int) -> None:
        if self._bar is not None:
            self._bar.advance(self._task, steps)

    def note(self, text: str) -> None:
        """A short text after the bar (the figure the run is watched by), replaced by the next one."""
        if self._bar is not None:
            self._bar.update(self._task, note=text)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.stop()
            self._bar = None
