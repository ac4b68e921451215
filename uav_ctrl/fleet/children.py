"""Child processes of the fleet launcher: started in their own session, logged to files, stopped in order.

Each child gets its own session, so that a Ctrl-C in the terminal reaches the launcher alone and the launcher
decides the order of shutdown (agents before the vehicles they must leave in BRAKE). On Linux each child also
asks the kernel for SIGTERM should the launcher die without stopping it, so no agent flies on unattended.
"""

from __future__ import annotations

import ctypes
import logging
import os
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

__all__ = ["Child", "stop_in_order", "describe_exit"]

log = logging.getLogger(__name__)

_PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:  # runs in the child between fork and exec
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
        except (OSError, AttributeError):
            pass  # best effort: the launcher still stops its children itself


def describe_exit(code: int | None) -> str:
    if code is None:
        return "still running"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


class Child:
    """One process of the run: ``argv`` with stderr (and stdout, unless ``stdout_path``) into ``log_path``."""

    def __init__(self, name: str, argv: Sequence[str], log_path: Path, *, stdout_path: Path | None = None,
                 env: dict[str, str] | None = None, redact: Sequence[str] = (), cwd: Path | None = None):
        self.name = name
        self.cwd = cwd
        self.argv = list(argv)
        self.log_path = log_path
        self.stdout_path = stdout_path
        self.env = env
        self.redact = [r for r in redact if r]
        self.popen: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        with self.log_path.open("wb") as err:
            out = self.stdout_path.open("wb") if self.stdout_path else err
            try:
                self.popen = subprocess.Popen(self.argv, stdin=subprocess.DEVNULL, stdout=out, stderr=err,
                                              env=self.env, start_new_session=True, preexec_fn=_die_with_parent,
                                              cwd=self.cwd)
            finally:
                if out is not err:
                    out.close()
        log.debug("started %s (pid %d): %s", self.name, self.popen.pid, " ".join(self.shown_argv()))

    @property
    def pid(self) -> int | None:
        return None if self.popen is None else self.popen.pid

    @property
    def exit_code(self) -> int | None:
        return None if self.popen is None else self.popen.poll()

    @property
    def running(self) -> bool:
        return self.popen is not None and self.popen.poll() is None

    def signal(self, sig: int) -> None:
        """Send ``sig`` to the child's process group (its own session: the child and anything it spawned)."""
        if self.running:
            try:
                os.killpg(self.popen.pid, sig)
            except ProcessLookupError:
                pass

    def shown_argv(self) -> list[str]:
        """The command line with secrets (passwords in bus URLs) replaced by ``***``."""
        shown = []
        for arg in self.argv:
            for secret in self.redact:
                arg = arg.replace(secret, "***")
            shown.append(arg)
        return shown

    def last_lines(self, n: int = 8) -> list[str]:
        """The last ``n`` lines of the child's log (stderr), for saying why it stopped."""
        paths = [self.log_path] + ([self.stdout_path] if self.stdout_path else [])
        lines: list[str] = []
        for path in paths:
            try:
                with path.open("rb") as fh:
                    fh.seek(max(0, path.stat().st_size - 16384))
                    lines += fh.read().decode("utf-8", "replace").splitlines()[-n:]
            except OSError:
                continue
        text = [line for line in lines if line.strip()][-n:]
        for secret in self.redact:
            text = [line.replace(secret, "***") for line in text]
        return text


def stop_in_order(groups: Sequence[Sequence[Child]], timeout_s: float) -> None:
    """SIGTERM each group in turn, waiting up to ``timeout_s`` for it to exit before killing what remains."""
    for group in groups:
        alive = [c for c in group if c.running]
        for child in alive:
            child.signal(signal.SIGTERM)
        deadline = time.monotonic() + timeout_s
        for child in alive:
            try:
                child.popen.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("%s (pid %d) did not stop within %.0f s of SIGTERM: killing it", child.name,
                            child.pid, timeout_s)
                child.signal(signal.SIGKILL)
                child.popen.wait()
