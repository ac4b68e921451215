"""A real mosquitto broker for tests: password-protected, on a free 127.0.0.1 port, restartable on that port.

    with Mosquitto(users={"agent": "secret"}) as broker:     # or the ``mosquitto`` fixture
        ... mqtt://agent:secret@127.0.0.1:{broker.port} ...
        broker.restart()                                      # same port; subscriptions and sessions are gone
"""

from __future__ import annotations

import os
import pwd
import shutil
import socket
import subprocess
import tempfile
import time
from pathlib import Path

import pytest

MOSQUITTO = shutil.which("mosquitto") or "/usr/sbin/mosquitto"
MOSQUITTO_PASSWD = shutil.which("mosquitto_passwd") or "/usr/bin/mosquitto_passwd"


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Mosquitto:
    """One mosquitto process at a time on ``port``; ``close()`` (or the context's end) stops it and removes its
    files. ``log()`` returns what the broker wrote (for failure messages)."""

    def __init__(self, users: dict[str, str] | None = None, port: int | None = None, start: bool = True):
        if not os.path.exists(MOSQUITTO):
            pytest.skip(f"mosquitto is not installed (looked for {MOSQUITTO})")
        self.users = dict(users if users is not None else {"agent": "secret"})
        self.port = port or free_tcp_port()
        self.dir = Path(tempfile.mkdtemp(prefix="mosquitto-test-"))
        self.proc: subprocess.Popen | None = None
        self._log_path = self.dir / "mosquitto.log"
        try:
            self._write_config()
            if start:
                self.start()
        except BaseException:
            self.close()
            raise

    def _write_config(self) -> None:
        passwd = self.dir / "passwd"
        for i, (user, password) in enumerate(self.users.items()):
            # -c creates the file (first user only), -b takes the password from the command line
            args = [MOSQUITTO_PASSWD, "-b", *(["-c"] if i == 0 else []), str(passwd), user, password]
            subprocess.run(args, check=True, capture_output=True, timeout=10)
        if not self.users:
            passwd.touch()
        (self.dir / "mosquitto.conf").write_text(
            f"listener {self.port} 127.0.0.1\n"
            "allow_anonymous false\n"
            f"password_file {passwd}\n"
            "persistence false\n"
            f"log_dest file {self._log_path}\n"
            "log_type all\n"
            # as root, mosquitto drops to the user 'mosquitto', who cannot read our private temp directory
            f"user {pwd.getpwuid(os.getuid()).pw_name}\n"
        )

    def log(self) -> str:
        try:
            return self._log_path.read_text(errors="replace")
        except OSError:
            return ""

    def start(self, timeout_s: float = 10.0) -> None:
        if self.proc is not None:
            raise RuntimeError("mosquitto is already running")
        self.proc = subprocess.Popen([MOSQUITTO, "-c", str(self.dir / "mosquitto.conf")],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        deadline = time.monotonic() + timeout_s
        while True:
            if self.proc.poll() is not None:
                err = self.proc.stderr.read().decode(errors="replace")
                self.proc.stderr.close()
                self.proc = None
                raise RuntimeError(f"mosquitto exited at start: {err}\n{self.log()}")
            try:
                socket.create_connection(("127.0.0.1", self.port), timeout=0.5).close()
                return
            except OSError:
                if time.monotonic() > deadline:
                    self.stop()
                    raise RuntimeError(f"mosquitto did not listen on 127.0.0.1:{self.port}: {self.log()}") from None
                time.sleep(0.05)

    def stop(self) -> None:
        proc, self.proc = self.proc, None
        if proc is None:
            return
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        proc.stderr.close()

    def restart(self) -> None:
        self.stop()
        self.start()

    def close(self) -> None:
        try:
            self.stop()
        finally:
            shutil.rmtree(self.dir, ignore_errors=True)

    def __enter__(self) -> Mosquitto:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@pytest.fixture
def mosquitto():
    """A running broker with the user ``agent`` / password ``secret``."""
    broker = Mosquitto(users={"agent": "secret"})
    try:
        yield broker
    finally:
        broker.close()
