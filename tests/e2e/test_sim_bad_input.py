"""Bad input to the built-in vehicles is refused, counted and logged a line at a time: malformed datagrams, a
crowd of peers, floods of refused packets, socket errors and bad command-line options (real ``uav-sim``)."""

import os
import re
import subprocess
import sys
import time

import pytest
from pymavlink import mavutil

from tests.support.mavsim import REPO, Sim, free_base_port
from tests.support.rawmav import RawClient, probe

M = mavutil.mavlink


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "sim_bridge", *args], capture_output=True, text=True, cwd=REPO,
                          timeout=20, env={**os.environ, "PYTHONPATH": str(REPO)})


# -- a frame never spans datagrams ------------------------------------------------------------------------
def test_a_truncated_or_garbage_datagram_does_not_swallow_the_next_valid_one():
    sim = Sim(n=1)
    client = RawClient(sim.ports[1])
    try:
        valid = client.pack(client.mav.command_long_encode(1, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0))
        for bad in (valid[:7], valid[:-3], b"\xfd\xff" + bytes(5)):  # truncated twice, a header claiming 255 bytes
            client.send(bad)
            assert probe(client) is not None, f"the command after {bad!r} was lost"
    finally:
        client.close()
        err = sim.close()
    assert "malformed 3" in err


# -- the peer table expires silent peers and is bounded ---------------------------------------------------
def test_the_peer_table_is_bounded_and_silent_peers_expire():
    sim = Sim("--set", "vehicle.max_peers=4", "--set", "vehicle.peer_timeout_s=2", n=1)
    crowd = [RawClient(sim.ports[1], 200 + i) for i in range(10)]

    def hello(client):
        client.send(client.pack(client.mav.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)))

    def streamed(client) -> bool:
        client.sock.setblocking(False)
        try:
            got = False
            while True:
                client.sock.recv(65536)
                got = True
        except BlockingIOError:
            return got
        finally:
            client.sock.settimeout(0.2)

    try:
        for client in crowd:
            hello(client)
        time.sleep(0.5)  # 10 Hz streams: several rounds of telemetry
        assert [streamed(c) for c in crowd] == [True] * 4 + [False] * 6  # the first four fill the table
        assert probe(crowd[9]) is not None  # a client without streams still gets answers
        time.sleep(2.5)  # all fall silent for longer than the peer timeout: the table empties
        for client in crowd:
            streamed(client)
        hello(crowd[9])
        time.sleep(0.5)
        assert [streamed(c) for c in crowd] == [False] * 9 + [True]
    finally:
        for client in crowd:
            client.close()
        err = sim.close()
    assert "peers refused 7," in err  # six newcomers and the probe
    assert int(err.split("peers refused 7, expired ")[1].split()[0]) >= 4


# -- bad command-line input ----------------------------------------------------------------------------------
@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "0"])
def test_a_speedup_that_is_not_a_finite_positive_number_is_refused(value):
    done = run_cli("--uavs", "1", "--speedup", value)
    assert done.returncode == 2 and "--speedup" in done.stderr and "Traceback" not in done.stderr


def test_an_unwritable_record_path_is_refused_before_any_port_binds(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    done = run_cli("--uavs", "1", "--record", str(blocker / "run.jsonl"))
    assert done.returncode == 2 and done.stdout == ""  # no "vehicle 1 udpout:..." line: nothing was bound
    assert "--record" in done.stderr and "cannot write there" in done.stderr and "Traceback" not in done.stderr


def test_a_bad_system_id_list_names_the_option():
    done = run_cli("--uavs", "2", "--sysids", "1,x")
    assert done.returncode == 2 and "--sysids" in done.stderr and "'x'" in done.stderr


# -- bad input is counted, and logged a line at a time ------------------------------------------------------
def summary_counts(err: str) -> dict[str, int]:
    """The exit summary's counters, ``{"datagrams": 358, "refused signature": 358, "unsigned": 200, ...}``."""
    line = next(x for x in err.splitlines() if "stopped at" in x)
    return {m.group(1): int(m.group(2)) for m in re.finditer(r"([a-z][a-z ]*?) (\d+)\b", line.split("; ", 1)[1])}


def test_a_flood_of_refused_signed_packets_logs_one_line_and_the_summary_counts_each_kind(key_file):
    sim = Sim("--signing-key", str(key_file), n=1)
    client = RawClient(sim.ports[1], 250)
    try:
        for _ in range(200):  # unsigned
            client.send(client.pack(client.mav.command_long_encode(1, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0)))
            time.sleep(0.0005)
        client.sign(bytes(32))  # the wrong key
        for _ in range(150):
            client.send(client.pack(client.mav.command_long_encode(1, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0)))
            time.sleep(0.0005)
        time.sleep(0.3)
    finally:
        client.close()
        err = sim.close()
    lines = [x for x in err.splitlines() if "refused a packet" in x]
    assert len(lines) == 1 and "vehicle 1" in lines[0]  # seen at once, not once per packet
    counts = summary_counts(err)
    assert counts["refused signature"] == counts["datagrams"] > 250
    assert counts["unsigned"] + counts["bad"] == counts["refused signature"] and counts["bad"] > 0


def test_socket_errors_are_logged_once_per_interval_and_counted_in_the_summary():
    port = free_base_port(1)
    done = run_cli("--uavs", "1", "--base-port", str(port), "--out", "udp:127.255.255.255:14550", "--duration", "2",
                   "--speedup", "2")  # a broadcast address without SO_BROADCAST: every send is refused
    assert done.returncode == 0, done.stderr
    lines = [x for x in done.stderr.splitlines() if "socket error:" in x]
    assert len(lines) == 1 and "Permission denied" in lines[0]
    assert summary_counts(done.stderr)["socket errors"] > 10
