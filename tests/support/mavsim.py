"""Helpers for tests over real UDP: start ``uav-sim`` as its own process, talk to it with pymavlink."""

from __future__ import annotations

import os
import random
import socket
import subprocess
import sys
import time
from pathlib import Path

from pymavlink import mavutil

REPO = Path(__file__).resolve().parents[2]


def free_base_port(n: int, stride: int = 10) -> int:
    for _ in range(200):
        # Below Linux's ephemeral range (32768-60999): a client socket or a ground-station endpoint that binds port 0
        # elsewhere in the suite can then never take a port planned here between this check and uav-sim's bind.
        base = random.randrange(20000, 32768 - n * stride)
        socks = []
        try:
            for i in range(n):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                s.bind(("127.0.0.1", base + i * stride))
                socks.append(s)
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free UDP ports")


class Sim:
    """A running ``uav-sim``; ``ports[sysid]`` is where vehicle ``sysid`` listens, ``addresses[sysid]`` the address
    it printed for a client (``udpout:HOST:PORT``)."""

    def __init__(self, *args: str, n: int = 2, base_port: int | None = None):
        self.base = free_base_port(n) if base_port is None else base_port
        if not any("controller_timeout_s" in a for a in args):
            # The controller failsafe waits 3 s of vehicle time: 150 ms of wall time at 20x, which a busy machine
            # (the suite runs on two workers) can stall for. Tests of the failsafe set their own timeout.
            args = (*args, "--set", "vehicle.controller_timeout_s=30")
        cmd = [sys.executable, "-m", "sim_bridge", "--uavs", str(n), "--base-port", str(self.base), *args]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO,
                                     env={**os.environ, "PYTHONPATH": str(REPO)})
        self.ports: dict[int, int] = {}
        self.addresses: dict[int, str] = {}
        deadline = time.monotonic() + 30
        while len(self.ports) < n:
            line = self.proc.stdout.readline()
            if not line:
                raise RuntimeError(f"uav-sim exited: {self.proc.stderr.read()}")
            parts = line.split()
            if parts and parts[0] == "vehicle":  # vehicle J udpout:HOST:PORT
                self.ports[int(parts[1])] = int(parts[2].rsplit(":", 1)[1])
                self.addresses[int(parts[1])] = parts[2]
            if time.monotonic() > deadline:
                raise RuntimeError("uav-sim did not start")

    def connect(self, sysid: int, source_system: int = 255) -> mavutil.mavfile:
        conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{self.ports[sysid]}", source_system=source_system,
                                          dialect="ardupilotmega")
        conn.target_system, conn.target_component = sysid, 1
        conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        return conn

    def close(self) -> str:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        err = self.proc.stderr.read()
        self.proc.stdout.close()
        self.proc.stderr.close()
        return err


def wait_for(conn, kind: str, timeout: float = 10.0, cond=lambda m: True):
    """The next message of ``kind`` meeting ``cond`` (sending a heartbeat now and then, as a client would)."""
    deadline = time.monotonic() + timeout
    last_hb = 0.0
    while time.monotonic() < deadline:
        if time.monotonic() - last_hb > 1.0:
            conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            last_hb = time.monotonic()
        msg = conn.recv_match(type=kind, blocking=True, timeout=0.2)
        if msg is not None and cond(msg):
            return msg
    raise AssertionError(f"no {kind} within {timeout} s")


def command(conn, cmd: int, *params: float, timeout: float = 5.0, tries: int = 3):
    """COMMAND_LONG and its ACK, resent (confirmation 1, 2, ...) when lost, as MAVSDK and QGroundControl do."""
    p = list(params) + [0.0] * (7 - len(params))
    for attempt in range(tries):
        conn.mav.command_long_send(conn.target_system, conn.target_component, cmd, attempt, *p)
        try:
            return wait_for(conn, "COMMAND_ACK", timeout / tries, lambda m: m.command == cmd)
        except AssertionError:
            continue
    raise AssertionError(f"no COMMAND_ACK for command {cmd} after {tries} tries")


def guided_takeoff(conn, alt_m: float = 210.0, timeout: float = 20.0):
    m = mavutil.mavlink
    assert command(conn, m.MAV_CMD_DO_SET_MODE, m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4).result == m.MAV_RESULT_ACCEPTED
    assert command(conn, m.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == m.MAV_RESULT_ACCEPTED
    assert command(conn, m.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m).result == m.MAV_RESULT_ACCEPTED
    return wait_for(conn, "GLOBAL_POSITION_INT", timeout, lambda g: g.relative_alt >= alt_m * 1000 - 50)


def fly_to(conn, target_ned, timeout: float = 20.0, tol_m: float = 0.5):
    """Stream a LOCAL_NED position target (as an offboard controller does) until the vehicle is there."""
    m = mavutil.mavlink
    deadline = time.monotonic() + timeout
    local = None
    while time.monotonic() < deadline:
        conn.mav.set_position_target_local_ned_send(0, conn.target_system, 1, m.MAV_FRAME_LOCAL_NED, 0x0DF8,
                                                    *target_ned, 0, 0, 0, 0, 0, 0, 0, 0)
        local = wait_for(conn, "LOCAL_POSITION_NED")
        if max(abs(a - b) for a, b in zip((local.x, local.y, local.z), target_ned, strict=True)) < tol_m:
            return local
    return local


STREAMS = ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "ATTITUDE", "VFR_HUD", "SYS_STATUS", "BATTERY_STATUS",
           "GPS_RAW_INT", "EXTENDED_SYS_STATE")


def set_streams(conn, intervals_s: dict[str, float]):
    """Each default stream at ``intervals_s[name]`` seconds, the others off (a test client reads only what it needs)."""
    m = mavutil.mavlink
    for name in STREAMS:
        interval_us = intervals_s[name] * 1e6 if name in intervals_s else -1
        msg_id = getattr(m, f"MAVLINK_MSG_ID_{name}")
        assert command(conn, m.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us).result == m.MAV_RESULT_ACCEPTED


def drain(conn) -> None:
    """Drop whatever the socket holds (a client that was busy elsewhere)."""
    while conn.recv_match(blocking=False) is not None:
        pass


def take_off(conn, alt_m: float = 210.0):
    """GUIDED, arm and NAV_TAKEOFF, each acknowledged (the climb is not awaited)."""
    m = mavutil.mavlink
    assert command(conn, m.MAV_CMD_DO_SET_MODE, m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4).result == m.MAV_RESULT_ACCEPTED
    assert command(conn, m.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == m.MAV_RESULT_ACCEPTED
    assert command(conn, m.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m).result == m.MAV_RESULT_ACCEPTED


def wait_at_altitude(conn, alt_m: float = 210.0, timeout: float = 30.0):
    """The first LOCAL_POSITION_NED at ``alt_m`` (within 1 cm)."""
    return wait_for(conn, "LOCAL_POSITION_NED", timeout, lambda p: abs(-p.z - alt_m) < 0.01)


def send_target(conn, x_m: float, y_m: float, h_m: float) -> None:
    """A position-only LOCAL_NED target (type_mask 3576), as the agent daemon sends once per step."""
    conn.mav.set_position_target_local_ned_send(0, conn.target_system, 1, mavutil.mavlink.MAV_FRAME_LOCAL_NED, 3576,
                                                x_m, y_m, -h_m, 0, 0, 0, 0, 0, 0, 0, 0)


def hold_here(conn, local) -> None:
    """Take control with a target at the position ``local`` (a LOCAL_POSITION_NED) reports: hover there."""
    send_target(conn, local.x, local.y, -local.z)


def processes_mentioning(text: str) -> list[int]:
    """Live processes whose command line contains ``text`` (our run folder): there must be none after a run."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = next((line for line in (entry / "status").read_text().splitlines() if line.startswith("State")),
                         "")
        except OSError:
            continue
        if text in cmdline and "zombie" not in state:
            found.append(int(entry.name))
    return found
