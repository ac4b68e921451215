"""Defects of issue 10 in the built-in vehicles, each over real loopback UDP or the real ``uav-sim`` command line."""

import logging
import math
import os
import re
import socket
import subprocess
import sys
import time

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavlink_common.ratelimit import LogLimiter
from tests.support.mavsim import (
    REPO,
    Sim,
    command,
    free_base_port,
    send_target,
    set_streams,
    take_off,
    wait_at_altitude,
    wait_for,
)

M = mavutil.mavlink
KEY = bytes(range(32))


class RawClient:
    """A bare UDP socket with pymavlink's codec: sends exactly the bytes a test crafts, parses what comes back."""

    def __init__(self, port: int, source_system: int = 240):
        self.addr = ("127.0.0.1", port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.mav = mavlink.MAVLink(None, srcSystem=source_system, srcComponent=0)
        self.reader = mavlink.MAVLink(None)
        self.reader.robust_parsing = True

    def sign(self, key: bytes, link_id: int = 0, timestamp: int | None = None) -> None:
        self.mav.signing.secret_key = key
        self.mav.signing.sign_outgoing = True
        self.mav.signing.link_id = link_id
        self.mav.signing.timestamp = timestamp if timestamp is not None else int((time.time() - 1420070400) * 1e5)

    def pack(self, msg) -> bytes:
        data = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return data

    def send(self, data: bytes) -> None:
        self.sock.sendto(data, self.addr)

    def receive(self, kind: str, timeout: float, cond=lambda m: True):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                continue
            self.reader.buf, self.reader.buf_index = bytearray(), 0  # a frame never spans datagrams
            for msg in self.reader.parse_buffer(data) or []:
                if msg.get_type() == kind and cond(msg):
                    return msg
        return None

    def ack(self, cmd: int, timeout: float = 2.0):
        return self.receive("COMMAND_ACK", timeout, lambda m: m.command == cmd)

    def close(self) -> None:
        self.sock.close()


def probe(client: RawClient, target_system: int = 1):
    """COMMAND_LONG 31999 (unknown: answered UNSUPPORTED) and its acknowledgement, or None."""
    client.send(client.pack(client.mav.command_long_encode(target_system, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0)))
    return client.ack(31999)


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "sim_bridge", *args], capture_output=True, text=True, cwd=REPO,
                          timeout=20, env={**os.environ, "PYTHONPATH": str(REPO)})


@pytest.fixture
def key_file(tmp_path):
    path = tmp_path / "key"
    path.write_text(KEY.hex())
    return path


# -- 3: the controller's timestamp does not survive landing --------------------------------------------------
def test_after_land_and_disarm_the_next_guided_take_off_climbs_instead_of_braking():
    sim = Sim("--speedup", "20", "--set", "uav.h_min_m=5", n=1)  # a low first flight: a short landing
    try:
        conn = sim.connect(1)
        set_streams(conn, {"LOCAL_POSITION_NED": 0.1})
        take_off(conn, 10)
        local = wait_at_altitude(conn, 10)
        send_target(conn, local.x, local.y, 10)  # this client becomes the controller
        assert command(conn, M.MAV_CMD_NAV_LAND).result == M.MAV_RESULT_ACCEPTED
        wait_for(conn, "STATUSTEXT", 20, lambda m: "Landed" in m.text)
        time.sleep(0.5)  # 10 s of vehicle time on the ground: longer than the controller timeout
        take_off(conn, 30)  # an agent waits for the climb to end before its first target
        assert wait_at_altitude(conn, 30, timeout=10)
        hb = wait_for(conn, "HEARTBEAT", cond=lambda m: m.get_srcSystem() == 1)
        assert hb.custom_mode == 4  # still GUIDED, not BRAKE
        conn.close()
    finally:
        sim.close()


# -- 5: a frame never spans datagrams ------------------------------------------------------------------------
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


# -- 1: verify the signature first, then advance the stream's timestamp ----------------------------------------
def test_a_wrong_key_frame_with_a_far_future_timestamp_does_not_lock_out_the_key_holder(key_file):
    sim = Sim("--signing-key", str(key_file), n=1)
    genuine, forger = RawClient(sim.ports[1], 251), RawClient(sim.ports[1], 251)
    try:
        genuine.sign(KEY, link_id=3)
        assert probe(genuine) is not None
        forger.sign(bytes(32), link_id=3, timestamp=2**48 - 100)  # the same stream, the wrong key
        for _ in range(100):
            forger.send(forger.pack(forger.mav.command_long_encode(1, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0)))
        assert forger.ack(31999, 0.5) is None
        assert probe(genuine) is not None  # the key holder's next command is still accepted
    finally:
        genuine.close()
        forger.close()
        err = sim.close()
    assert int(err.split("refused signature ")[1].split()[0]) >= 100


# -- 2: a replay is refused by every vehicle of the fleet ------------------------------------------------------
def test_a_signed_broadcast_command_captured_on_one_vehicle_is_refused_by_another(key_file):
    sim = Sim("--signing-key", str(key_file), n=2)
    sender, attacker = RawClient(sim.ports[1], 250), RawClient(sim.ports[2], 249)
    try:
        sender.sign(KEY, link_id=1)
        packet = sender.pack(sender.mav.command_long_encode(0, 0, 31999, 0, 0, 0, 0, 0, 0, 0, 0))  # to all systems
        sender.send(packet)
        assert sender.ack(31999) is not None
        attacker.send(packet)  # the captured bytes, to vehicle 2
        assert attacker.ack(31999, 1.0) is None
    finally:
        sender.close()
        attacker.close()
        sim.close()


def test_a_ground_station_with_one_connection_per_vehicle_on_the_same_link_id_is_accepted(key_file):
    sim = Sim("--signing-key", str(key_file), n=2)
    links = [RawClient(sim.ports[i], 255) for i in (1, 2)]
    try:
        for link in links:
            link.sign(KEY, link_id=0)  # QGroundControl-style: the same system, component and link id everywhere
        links[1].mav.signing.timestamp -= 50_000  # the second connection's clock half a second behind
        for _ in range(5):
            for sysid, link in zip((1, 2), links, strict=True):
                assert probe(link, sysid) is not None
    finally:
        for link in links:
            link.close()
        sim.close()


# -- 6: the peer table expires silent peers and is bounded ---------------------------------------------------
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


# -- 4: velocity-only targets fly the commanded velocity ------------------------------------------------------
def test_a_velocity_only_target_flies_that_velocity_and_telemetry_reports_it():
    sim = Sim("--speedup", "5", n=1)
    try:
        conn = sim.connect(1)
        set_streams(conn, {"LOCAL_POSITION_NED": 0.1})
        take_off(conn, 30)
        wait_at_altitude(conn, 30)
        samples = []
        for _ in range(30):  # 1 m/s east, 0.5 m/s up, resent at 10 Hz of vehicle time (type_mask 3527)
            conn.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 3527, 0, 0, 0, 0, 1.0, -0.5,
                                                        0, 0, 0, 0, 0)
            samples.append(wait_for(conn, "LOCAL_POSITION_NED"))
        first, last = samples[10], samples[-1]
        span_s = (last.time_boot_ms - first.time_boot_ms) / 1000
        assert (last.y - first.y) / span_s == pytest.approx(1.0, abs=0.05)
        assert (first.z - last.z) / span_s == pytest.approx(0.5, abs=0.05)
        assert last.vy == pytest.approx(1.0, abs=1e-3) and last.vz == pytest.approx(-0.5, abs=1e-3)
        assert last.x == pytest.approx(first.x, abs=1e-3)
        stopped = wait_for(conn, "LOCAL_POSITION_NED", 5, lambda p: p.time_boot_ms > last.time_boot_ms + 3500)
        assert stopped.vy == 0.0  # no velocity command for longer than vehicle.velocity_timeout_s: it holds
        conn.close()
    finally:
        sim.close()


# -- 9: bad command-line input ----------------------------------------------------------------------------------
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


def test_a_raw_key_that_begins_and_ends_with_whitespace_bytes_is_accepted(tmp_path):
    key = b" \t" + bytes(range(100, 128)) + b"\r\n"
    assert len(key) == 32
    (tmp_path / "key").write_bytes(key)
    sim = Sim("--signing-key", str(tmp_path / "key"), n=1)
    client = RawClient(sim.ports[1], 250)
    try:
        client.sign(key)
        assert probe(client) is not None
    finally:
        client.close()
        sim.close()


# -- 8: body frames turn with the vehicle, DO_REPOSITION reads its frame, parameters act or are refused ---------
def stopped_at(conn, x_m: float, y_m: float, h_m: float, timeout: float = 20.0):
    """The first LOCAL_POSITION_NED at rest within 1 cm of (x, y, h)."""
    return wait_for(conn, "LOCAL_POSITION_NED", timeout,
                    lambda p: max(abs(p.x - x_m), abs(p.y - y_m), abs(-p.z - h_m)) < 0.01 and p.vx == p.vy == 0)


# Low flights, and a controller failsafe that waits while the test client reads (it sends a target now and then).
LOW_AND_PATIENT = ("--set", "uav.h_min_m=5", "--set", "vehicle.controller_timeout_s=1000")


def test_a_body_offset_target_turns_with_the_heading_that_attitude_reports():
    sim = Sim("--speedup", "20", *LOW_AND_PATIENT, n=1)
    try:
        conn = sim.connect(1)
        set_streams(conn, {"LOCAL_POSITION_NED": 0.1, "ATTITUDE": 0.1})
        take_off(conn, 30)
        wait_at_altitude(conn, 30)
        send_target(conn, 500, 460, 30)
        stopped_at(conn, 500, 460, 30)
        send_target(conn, 500, 500, 30)  # 40 m east: the vehicle turns to face its travel, and keeps facing east
        stopped_at(conn, 500, 500, 30)
        assert wait_for(conn, "ATTITUDE").yaw == pytest.approx(math.pi / 2, abs=1e-3)
        body = M.MAV_FRAME_BODY_OFFSET_NED
        conn.mav.set_position_target_local_ned_send(0, 1, 1, body, 3576, 10, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
        stopped_at(conn, 500, 510, 30)  # 10 m forward is east
        conn.mav.set_position_target_local_ned_send(0, 1, 1, body, 3576, 0, 10, -5, 0, 0, 0, 0, 0, 0, 0, 0)
        stopped_at(conn, 490, 510, 35)  # 10 m right of east is south; 5 m up
        assert abs(math.remainder(wait_for(conn, "ATTITUDE").yaw - math.pi, 2 * math.pi)) < 1e-3  # south: +-pi
        conn.close()
    finally:
        sim.close()


def reposition(conn, frame: int, lat_e7: int, lon_e7: int, alt_m: float):
    conn.mav.command_int_send(1, 1, frame, M.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0, math.nan, lat_e7, lon_e7, alt_m)
    return wait_for(conn, "COMMAND_ACK", 5, lambda m: m.command == M.MAV_CMD_DO_REPOSITION)


def test_do_reposition_reads_the_altitude_in_the_frame_of_its_command_int():
    sim = Sim("--speedup", "20", *LOW_AND_PATIENT, n=1)  # home 20 m above mean sea level
    try:
        conn = sim.connect(1)
        set_streams(conn, {"LOCAL_POSITION_NED": 0.1, "GLOBAL_POSITION_INT": 0.1})
        take_off(conn, 30)
        here = wait_at_altitude(conn, 30)
        pos = wait_for(conn, "GLOBAL_POSITION_INT")
        assert reposition(conn, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, pos.lat, pos.lon, 50).result == 0
        stopped_at(conn, here.x, here.y, 50)  # 50 m above home
        assert reposition(conn, M.MAV_FRAME_GLOBAL_INT, pos.lat, pos.lon, 60).result == 0
        stopped_at(conn, here.x, here.y, 40)  # 60 m above sea level
        assert reposition(conn, M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, pos.lat, pos.lon, 45).result == 0
        stopped_at(conn, here.x, here.y, 45)  # flat terrain at home's altitude
        assert reposition(conn, M.MAV_FRAME_LOCAL_NED, pos.lat, pos.lon, 70).result == M.MAV_RESULT_DENIED
        conn.close()
    finally:
        sim.close()


def set_param(conn, name: str, value: float):
    """PARAM_SET and the PARAM_VALUE that answers it."""
    conn.mav.param_set_send(1, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32)
    return wait_for(conn, "PARAM_VALUE", 5, lambda m: m.param_id == name)


def test_speed_parameters_set_the_speeds_the_vehicle_flies():
    sim = Sim("--speedup", "10", *LOW_AND_PATIENT, n=1)
    try:
        conn = sim.connect(1)
        set_streams(conn, {"LOCAL_POSITION_NED": 0.1})
        for name, value in (("WPNAV_SPEED", 500), ("WPNAV_SPEED_UP", 200), ("WPNAV_SPEED_DN", 100)):
            assert set_param(conn, name, value).param_value == value
        take_off(conn, 30)
        here = wait_at_altitude(conn, 30)
        send_target(conn, here.x + 20, here.y, 30)
        moving = wait_for(conn, "LOCAL_POSITION_NED", 10, lambda p: p.vx != 0)
        assert moving.vx == pytest.approx(5.0, abs=1e-3)  # not the scenario's 20 m/s
        stopped_at(conn, here.x + 20, here.y, 30)
        send_target(conn, here.x + 20, here.y, 34)
        assert wait_for(conn, "LOCAL_POSITION_NED", 10, lambda p: p.vz != 0).vz == pytest.approx(-2.0, abs=1e-3)
        stopped_at(conn, here.x + 20, here.y, 34)
        send_target(conn, here.x + 20, here.y, 32)
        assert wait_for(conn, "LOCAL_POSITION_NED", 10, lambda p: p.vz != 0).vz == pytest.approx(1.0, abs=1e-3)
        conn.close()
    finally:
        sim.close()


def test_fs_gcs_timeout_sets_how_long_a_silent_controller_is_waited_for():
    sim = Sim("--speedup", "5", n=1)
    try:
        watcher = sim.connect(1)
        set_streams(watcher, {"LOCAL_POSITION_NED": 0.1})
        assert set_param(watcher, "FS_GCS_TIMEOUT", 10).param_value == 10
        take_off(watcher, 210)
        here = wait_at_altitude(watcher, 210)
        controller = RawClient(sim.ports[1], 200)
        controller.send(controller.pack(controller.mav.set_position_target_local_ned_encode(
            0, 1, 1, M.MAV_FRAME_LOCAL_NED, 3576, here.x, here.y, -210, 0, 0, 0, 0, 0, 0, 0, 0)))
        controller.close()  # and it falls silent
        t0 = wait_for(watcher, "LOCAL_POSITION_NED").time_boot_ms
        wait_for(watcher, "HEARTBEAT", 10, lambda m: m.get_srcSystem() == 1 and m.custom_mode == 17)  # BRAKE
        waited_s = (wait_for(watcher, "LOCAL_POSITION_NED").time_boot_ms - t0) / 1000
        assert 9 < waited_s < 14  # the default 3 s would have braked long before
        watcher.close()
    finally:
        sim.close()


def test_parameters_this_vehicle_cannot_apply_are_refused_with_the_value_unchanged():
    sim = Sim(n=1)
    try:
        conn = sim.connect(1)
        for name, value in (("BATT_CAPACITY", 5000), ("SYSID_THISMAV", 9), ("FRAME_CLASS", 2),
                            ("PILOT_TKOFF_ALT", 500), ("WPNAV_SPEED", 5000), ("FS_GCS_TIMEOUT", 0.5)):
            conn.mav.param_request_read_send(1, 1, name.encode(), -1)
            before = wait_for(conn, "PARAM_VALUE", 5, lambda m, name=name: m.param_id == name).param_value
            assert set_param(conn, name, value).param_value == before != value, name
            wait_for(conn, "STATUSTEXT", 5, lambda m, name=name: name in m.text and ("denied" in m.text
                                                                                  or "refused" in m.text))
        conn.close()
    finally:
        sim.close()


# -- 13: bad input is counted, and logged a line at a time ------------------------------------------------------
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


def test_the_rate_limited_log_says_how_many_lines_it_held_back(caplog):
    now = [0.0]
    limited = LogLimiter(logging.getLogger("test.ratelimit"), 10.0, clock=lambda: now[0])
    with caplog.at_level(logging.INFO, logger="test.ratelimit"):
        for t in range(25):  # one event a second for 25 s
            now[0] = float(t)
            limited.log(logging.INFO, "kind", "event at %d", t)
        limited.log(logging.INFO, "other", "another kind")  # each kind has its own interval
    assert [r.getMessage() for r in caplog.records] == [
        "event at 0", "event at 10 (9 more since the last such line)", "event at 20 (9 more since the last such line)",
        "another kind"]
