"""A private mosquitto broker for one fleet run: loopback only, a free port, a generated user and password.

Used when ``uav-fleet up --bus mqtt`` names no broker. The configuration and password file live in the run
folder; anonymous clients are refused, so only this run's agents (given the URL with the password) can join.
"""

from __future__ import annotations

import os
import pwd
import secrets
import shutil
import socket
import subprocess
import time
from pathlib import Path

from .children import Child, describe_exit

__all__ = ["BrokerError", "find_mosquitto", "free_tcp_port", "LocalBroker"]

_USER = "fleet"


class BrokerError(RuntimeError):
    """The private broker cannot be set up or did not come up."""


def find_mosquitto() -> tuple[Path, Path]:
    """``(mosquitto, mosquitto_passwd)``: /usr/sbin/mosquitto or the one on PATH, and its password tool."""
    found = [Path(p) for p in ("/usr/sbin/mosquitto", shutil.which("mosquitto") or "") if p and Path(p).is_file()]
    if not found:
        raise BrokerError("--bus mqtt without a broker address needs mosquitto (not found in /usr/sbin or on PATH); "
                          "install it (apt-get install mosquitto) or pass --bus mqtt://HOST:PORT")
    broker = found[0]
    for candidate in (broker.parent / "mosquitto_passwd", shutil.which("mosquitto_passwd"),
                      "/usr/bin/mosquitto_passwd"):
        if candidate and Path(candidate).is_file():
            return broker, Path(candidate)
    raise BrokerError(f"found {broker} but not mosquitto_passwd beside it or on PATH; it makes the password file")


def free_tcp_port(host: str = "127.0.0.1") -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


class LocalBroker:
    """mosquitto on ``127.0.0.1:port`` as a :class:`Child`; :attr:`url` carries the generated credentials."""

    def __init__(self, folder: Path, log_path: Path, env: dict[str, str] | None = None):
        self.mosquitto, self.passwd_tool = find_mosquitto()
        self.folder = folder
        self.password = secrets.token_urlsafe(18)
        self.port = free_tcp_port()
        self.url = f"mqtt://{_USER}:{self.password}@127.0.0.1:{self.port}"
        config = folder / "mosquitto.conf"
        self.child = Child("mosquitto", [str(self.mosquitto), "-c", str(config)], log_path, env=env,
                           redact=[self.password])
        self._config = config

    def start(self, timeout_s: float) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        passwd = self.folder / "passwd"
        done = subprocess.run([str(self.passwd_tool), "-b", "-c", str(passwd), _USER, self.password],
                              capture_output=True, text=True, timeout=timeout_s)
        if done.returncode != 0:
            raise BrokerError(f"mosquitto_passwd failed ({done.returncode}): {done.stderr.strip()}")
        passwd.chmod(0o600)
        self._config.write_text(
            f"# private broker of one uav-fleet run: loopback only, no anonymous clients\n"
            f"listener {self.port} 127.0.0.1\nallow_anonymous false\npassword_file {passwd}\n"
            f"persistence false\nlog_dest stderr\n"
            # started as root, mosquitto would drop to the user 'mosquitto', who cannot read our 0600 password file
            f"user {pwd.getpwuid(os.getuid()).pw_name}\n")
        self.child.start()
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if not self.child.running:
                lines = "\n    ".join(self.child.last_lines())
                raise BrokerError(f"mosquitto stopped at start ({describe_exit(self.child.exit_code)}):\n    {lines}")
            try:
                with socket.create_connection(("127.0.0.1", self.port), timeout=0.5):
                    return
            except OSError:
                time.sleep(0.05)
        raise BrokerError(f"mosquitto did not listen on 127.0.0.1:{self.port} within {timeout_s:.0f} s")
