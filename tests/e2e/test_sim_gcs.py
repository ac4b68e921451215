"""Issue 16, ground stations that just work: MAVFTP as ArduPilot answers it (NAKs that echo the session, the packed
parameter download), SYS_STATUS bits of a vehicle with no fence enabled, the parameters ground stations read at
connect, one ground-station endpoint for the whole fleet (``--gcs``), the printed address, and the tlogs. Over real
loopback sockets with pymavlink's codec; the real MAVProxy where it is installed."""

from __future__ import annotations

import os
import re
import shutil
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from collections import Counter

import pytest
from pymavlink import mavftp, mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sim_bridge.mavlink.ftp import DATA_LEN, pack_params
from sim_bridge.mavlink.params import ParamTable
from sim_bridge.world import load_scenario
from tests.support.mavsim import REPO, Sim, command, free_base_port, wait_for

M = mavutil.mavlink
KEY = bytes(range(32))
# What ground stations read at connect: MAVProxy (arming, battery) and QGroundControl's set-up checks.
CONNECT_PARAMS = ("ARMING_CHECK", "BATT_MONITOR", "BATT_CAPACITY", "FRAME_CLASS", "FRAME_TYPE", "FENCE_ENABLE",
                  "RCMAP_ROLL", "RCMAP_PITCH", "RCMAP_THROTTLE", "RCMAP_YAW", "RC1_MIN", "RC4_TRIM", "COMPASS_DEV_ID",
                  "COMPASS_USE", "COMPASS_DEV_ID3", "COMPASS_USE3", "COMPASS_OFS_X", "INS_ACCOFFS_Z")


def ftp_request(seq: int, session: int, opcode: int, data: bytes = b"", size: int | None = None,
                offset: int = 0) -> list[int]:
    head = struct.pack("<HBBBBBxI", seq, session, opcode, len(data) if size is None else size, 0, 0, offset)
    return list((head + data).ljust(251, b"\0"))


def ftp_reply(conn, seq: int, timeout: float = 5.0):
    """The FILE_TRANSFER_PROTOCOL answering the request of sequence ``seq``, as (header fields, data)."""
    msg = wait_for(conn, "FILE_TRANSFER_PROTOCOL", timeout,
                   lambda m: struct.unpack_from("<H", bytes(m.payload))[0] == (seq + 1) & 0xFFFF)
    raw = bytes(msg.payload)
    seq_, session, opcode, size, req_opcode, burst_complete, offset = struct.unpack_from("<HBBBBBxI", raw)
    return (seq_, session, opcode, size, req_opcode, burst_complete, offset), raw[12:12 + size], msg


# -- SYS_STATUS and the parameters read at connect ------------------------------------------------------------
def test_sys_status_bits_are_those_of_an_ardupilot_copter_with_no_fence_enabled():
    sim = Sim(n=1)
    try:
        conn = sim.connect(1)
        status = wait_for(conn, "SYS_STATUS")
        present, enabled, health = (status.onboard_control_sensors_present, status.onboard_control_sensors_enabled,
                                    status.onboard_control_sensors_health)
        assert enabled & ~present == 0  # nothing enabled that is not there
        fence = M.MAV_SYS_STATUS_GEOFENCE
        assert present & fence and not enabled & fence and health & fence  # present, off, no breach
        for bit in ("AHRS", "LOGGING", "PREARM_CHECK", "SENSOR_3D_GYRO", "SENSOR_3D_ACCEL", "SENSOR_3D_MAG",
                    "SENSOR_GPS", "SENSOR_BATTERY", "SENSOR_MOTOR_OUTPUTS"):
            assert health & getattr(M, f"MAV_SYS_STATUS_{bit}"), bit  # what MAVProxy's status checks read
        position = M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
        assert present & position and not enabled & position  # STABILIZE: no position control
        assert command(conn, M.MAV_CMD_DO_SET_MODE, 1, 4).result == M.MAV_RESULT_ACCEPTED
        wait_for(conn, "SYS_STATUS", cond=lambda s: s.onboard_control_sensors_enabled & position)
        conn.mav.param_set_send(1, 1, b"ARMING_CHECK", 0, M.MAV_PARAM_TYPE_INT32)
        prearm = M.MAV_SYS_STATUS_PREARM_CHECK
        wait_for(conn, "SYS_STATUS", cond=lambda s: not s.onboard_control_sensors_enabled & prearm)
        conn.close()
    finally:
        sim.close()


def test_arming_check_and_the_parameters_ground_stations_read_at_connect_are_there_and_arming_check_applies():
    sim = Sim(n=1)
    try:
        conn = sim.connect(1)
        for name in CONNECT_PARAMS:
            conn.mav.param_request_read_send(1, 1, name.encode(), -1)
            wait_for(conn, "PARAM_VALUE", 5, lambda m, name=name: m.param_id == name)
        conn.mav.param_request_read_send(1, 1, b"ARMING_CHECK", -1)
        check = wait_for(conn, "PARAM_VALUE", 5, lambda m: m.param_id == "ARMING_CHECK")
        assert (check.param_value, check.param_type) == (1, M.MAV_PARAM_TYPE_INT32)  # every check, as a default
        conn.mav.param_set_send(1, 1, b"BATT_LOW_MAH", 16000, M.MAV_PARAM_TYPE_INT32)  # the whole battery is "low"
        wait_for(conn, "PARAM_VALUE", 5, lambda m: m.param_id == "BATT_LOW_MAH" and m.param_value == 16000)
        assert command(conn, M.MAV_CMD_DO_SET_MODE, 1, 4).result == M.MAV_RESULT_ACCEPTED
        assert command(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_FAILED  # pre-arm: battery
        conn.mav.param_set_send(1, 1, b"ARMING_CHECK", 0, M.MAV_PARAM_TYPE_INT32)
        wait_for(conn, "PARAM_VALUE", 5, lambda m: m.param_id == "ARMING_CHECK" and m.param_value == 0)
        assert command(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED  # checks off
        conn.mav.param_set_send(1, 1, b"COMPASS_USE", 0, M.MAV_PARAM_TYPE_INT8)
        assert wait_for(conn, "PARAM_VALUE", 5, lambda m: m.param_id == "COMPASS_USE").param_value == 1  # refused
        conn.close()
    finally:
        sim.close()


# -- MAVFTP ------------------------------------------------------------------------------------------------------
def test_ftp_replies_echo_the_session_and_sequence_and_name_the_request_as_ardupilot_does():
    sim = Sim(n=1)
    try:
        conn = sim.connect(1, source_system=250)
        for seq, session, opcode, data, expect in (
                (10, 77, 4, b"@SYS/none.txt", (129, [10])),     # OpenFileRO of a missing file: FileNotFound
                (20, 201, 200, b"", (129, [1])),                # an opcode it does not know: Fail
                (30, 5, 6, b"@PARAM/param.pck", (129, [2, 30])),  # CreateFile: FailErrno EROFS (read-only)
                (40, 9, 5, b"", (129, [10])),                   # ReadFile with nothing open: FileNotFound
                (50, 9, 0, b"", (128, []))):                    # None: ACK
            conn.mav.file_transfer_protocol_send(0, 1, 1, ftp_request(seq, session, opcode, data))
            (r_seq, r_session, r_opcode, r_size, r_req, _, _), r_data, msg = ftp_reply(conn, seq)
            assert (r_seq, r_session, r_req) == (seq + 1, session, opcode), opcode
            assert (r_opcode, list(r_data)) == expect, opcode
            assert (msg.target_system, msg.target_component) == (250, 0)  # to its sender
        conn.close()
    finally:
        sim.close()


def test_the_parameter_download_parses_with_pymavlinks_and_mavproxys_parsers_with_the_defaults(tmp_path):
    sim = Sim(n=1)
    try:
        conn = sim.connect(1)
        conn.mav.param_set_send(1, 1, b"WPNAV_SPEED", 1234.0, M.MAV_PARAM_TYPE_REAL32)
        wait_for(conn, "PARAM_VALUE", 5, lambda m: m.param_id == "WPNAV_SPEED" and m.param_value == 1234.0)
        conn.mav.param_request_list_send(1, 1)
        m = wait_for(conn, "PARAM_VALUE")
        listed = {m.param_id: m.param_value}
        while len(listed) < m.param_count:
            m = wait_for(conn, "PARAM_VALUE")
            listed[m.param_id] = m.param_value
        ftp = mavftp.MAVFTP(conn, 1, 1)  # pymavlink's own client: ResetSessions, OpenFileRO, burst reads of 80
        got: list[bytes] = []
        assert ftp.cmd_get(["@PARAM/param.pck?withdefaults=1"], callback=lambda fh: got.append(fh.read())
                           ).error_code == mavftp.FtpError.Success
        assert ftp.process_ftp_reply("OpenFileRO", timeout=10).error_code == mavftp.FtpError.Success
        conn.close()
    finally:
        sim.close()
    [data] = got
    decoded = mavftp.MAVFTP.ftp_param_decode(data)
    values = {name.decode(): value for name, value, _ in decoded.params}
    defaults = {name.decode(): value for name, value, _ in decoded.defaults}
    assert values == pytest.approx(listed)  # the same table as the parameter protocol's
    assert values["WPNAV_SPEED"] == 1234.0 and defaults["WPNAV_SPEED"] == 2000.0  # changed: its default follows
    assert values["ARMING_CHECK"] == 1 and values["SYSID_THISMAV"] == 1
    param_ftp = pytest.importorskip("MAVProxy.modules.lib.param_ftp")  # MAVProxy's parser, the one it runs
    theirs = param_ftp.ftp_param_decode(data)
    assert {name.decode(): value for name, value, _ in theirs.params} == values


@pytest.mark.parametrize("read_size", [DATA_LEN, 110, 80, 17])
def test_the_packed_file_never_splits_a_value_across_read_blocks(read_size):
    table = ParamTable(load_scenario(), 7)
    table.set("RTL_ALT", 4321)
    data = pack_params(table, read_size, with_defaults=True)
    pos, count, sizes = 6, 0, {1: 1, 2: 2, 3: 4, 4: 4}
    while pos < len(data):
        if data[pos] == 0:
            pos += 1  # padding
            continue
        ptype, lengths = data[pos] & 0x0F, data[pos + 1]
        value_at = pos + 2 + (lengths >> 4) + 1
        value_len = sizes[ptype] * (2 if data[pos] >> 4 & 1 else 1)
        assert value_at // read_size == (value_at + value_len - 1) // read_size, (pos, read_size)
        pos, count = value_at + value_len, count + 1
    assert count == len(table) == struct.unpack_from("<HHH", data)[2]
    assert mavftp.MAVFTP.ftp_param_decode(data) is not None


# -- the printed address ------------------------------------------------------------------------------------------
def test_the_printed_address_copied_into_mavlink_connection_reaches_the_vehicle():
    sim = Sim(n=2)
    try:
        assert sim.addresses == {1: f"udpout:127.0.0.1:{sim.ports[1]}", 2: f"udpout:127.0.0.1:{sim.ports[2]}"}
        conn = mavutil.mavlink_connection(sim.addresses[2], source_system=254)  # exactly as printed
        conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        beat = wait_for(conn, "HEARTBEAT", cond=lambda m: m.get_srcSystem() == 2)
        assert beat.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA
        conn.close()
    finally:
        sim.close()


# -- one ground-station endpoint for the fleet ----------------------------------------------------------------
class GroundStation:
    """A ground station listening on a port of its own (as QGroundControl on 14550), with pymavlink's codec."""

    def __init__(self, key: bytes | None = None):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.address = f"udp:127.0.0.1:{self.sock.getsockname()[1]}"
        self.mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)  # MAVLink 2: it signs
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = int((time.time() - 1_420_070_400) * 100_000)
            self.mav.signing.allow_unsigned_callback = lambda mav, msg_id: True
        self.sources: Counter = Counter()  # (address, system) of what came in
        self.fleet: tuple[str, int] | None = None

    def receive(self, timeout: float, cond=lambda m: True) -> list:
        got, deadline = [], time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                data, addr = self.sock.recvfrom(65536)
            except TimeoutError:
                continue
            for msg in self.mav.parse_buffer(data) or []:
                if msg.get_type() == "BAD_DATA":
                    continue
                self.sources[(addr, msg.get_srcSystem())] += 1
                self.fleet = addr
                if cond(msg):
                    got.append(msg)
        return got

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.fleet)
        self.mav.seq = (self.mav.seq + 1) % 256

    def close(self) -> None:
        self.sock.close()


def summary_counts(err: str) -> dict[str, int]:
    line = next(x for x in err.splitlines() if "stopped at" in x)
    return {m.group(1): int(m.group(2)) for m in re.finditer(r"([a-z][a-z ]*?) (\d+)\b", line.split("; ", 1)[1])}


def test_through_the_one_gcs_endpoint_a_command_for_system_2_reaches_vehicle_2_only_and_all_vehicles_stream():
    gcs = GroundStation()
    sim = Sim("--gcs", gcs.address, n=3)
    err = ""
    try:
        gcs.receive(2.0)
        assert {s for _, s in gcs.sources} == {1, 2, 3}
        assert {a for a, _ in gcs.sources} == {gcs.fleet}  # one source address for the whole fleet
        gcs.send(mavlink2.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))  # to all
        loiter = mavlink2.MAVLink_command_long_message(2, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 5, 0, 0, 0, 0, 0)
        gcs.send(loiter)
        acks = gcs.receive(1.5, lambda m: m.get_type() == "COMMAND_ACK")
        assert [(a.get_srcSystem(), a.command, a.result) for a in acks] == [(2, M.MAV_CMD_DO_SET_MODE, 0)]
        modes = {m.get_srcSystem(): m.custom_mode for m in gcs.receive(1.5, lambda m: m.get_type() == "HEARTBEAT")}
        assert modes == {1: 0, 2: 5, 3: 0}  # vehicle 2 in LOITER, the others untouched
        gcs.send(mavlink2.MAVLink_command_long_message(0, 0, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                                M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0))  # broadcast
        versions = gcs.receive(1.5, lambda m: m.get_type() == "AUTOPILOT_VERSION")
        assert sorted(v.get_srcSystem() for v in versions) == [1, 2, 3]
        gcs.send(mavlink2.MAVLink_command_long_message(9, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0))  # a system the fleet lacks
        assert gcs.receive(1.0, lambda m: m.get_type() == "COMMAND_ACK") == []
    finally:
        err = sim.close()
        gcs.close()
    counts = summary_counts(err)
    assert counts["other system"] == 1  # the one for system 9; nothing else went to the wrong vehicle


def test_a_signed_ground_station_endpoint_accepts_the_key_holders_broadcast_on_every_vehicle(tmp_path):
    (tmp_path / "key").write_text(KEY.hex())
    gcs = GroundStation(KEY)
    sim = Sim("--gcs", gcs.address, "--signing-key", str(tmp_path / "key"), n=2)
    try:
        gcs.receive(1.5)
        gcs.send(mavlink2.MAVLink_command_long_message(0, 0, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                                M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0))
        versions = gcs.receive(1.5, lambda m: m.get_type() == "AUTOPILOT_VERSION")
        assert sorted(v.get_srcSystem() for v in versions) == [1, 2]  # one signed frame, accepted by both
        assert all(v.get_signed() for v in versions)
        gcs.mav.signing.sign_outgoing = False
        gcs.send(mavlink2.MAVLink_command_long_message(1, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0))
        assert gcs.receive(1.0, lambda m: m.get_type() == "COMMAND_ACK") == []  # unsigned: refused
    finally:
        err = sim.close()
        gcs.close()
    assert summary_counts(err)["unsigned"] == 1


def test_out_is_kept_as_a_deprecated_name_of_gcs():
    gcs = GroundStation()
    sim = Sim("--out", gcs.address, n=2)
    try:
        gcs.receive(1.5)
        assert {s for _, s in gcs.sources} == {1, 2} and len({a for a, _ in gcs.sources}) == 1
    finally:
        err = sim.close()
        gcs.close()
    assert "--out is deprecated" in err


# -- tlogs -----------------------------------------------------------------------------------------------------
def test_each_vehicle_writes_a_tlog_that_pymavlink_reads_back_with_what_it_sent_and_received(tmp_path):
    sim = Sim("--tlog-dir", str(tmp_path / "tlogs"), n=2)
    try:
        conn = sim.connect(2)
        t0 = time.time()
        assert command(conn, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION).result == 0
        wait_for(conn, "HEARTBEAT", cond=lambda m: m.get_srcSystem() == 2)
        conn.close()
    finally:
        sim.close()  # SIGTERM: the buffers reach the files
    assert sorted(p.name for p in (tmp_path / "tlogs").iterdir()) == ["vehicle-1.tlog", "vehicle-2.tlog"]
    log = mavutil.mavlink_connection(str(tmp_path / "tlogs" / "vehicle-2.tlog"))
    kinds: Counter = Counter()
    stamps = []
    while (msg := log.recv_match()) is not None:
        kinds[(msg.get_srcSystem(), msg.get_type())] += 1
        stamps.append(msg._timestamp)
    sent = {k for s, k in kinds if s == 2}
    assert {"HEARTBEAT", "GLOBAL_POSITION_INT", "SYS_STATUS", "ATTITUDE", "COMMAND_ACK", "AUTOPILOT_VERSION"} <= sent
    assert {k for s, k in kinds if s == 255} >= {"HEARTBEAT", "COMMAND_LONG"}  # what the client sent it
    assert stamps == sorted(stamps) and t0 - 30 < stamps[0] < stamps[-1] < time.time()
    assert all(s == 2 for s, _ in kinds if s != 255)  # vehicle 1's stream is in its own file


def test_uav_sim_refuses_an_unwritable_tlog_dir_before_binding(tmp_path):
    (tmp_path / "file").write_text("")
    done = subprocess.run([sys.executable, "-m", "sim_bridge", "--uavs", "1", "--tlog-dir", str(tmp_path / "file"),
                           "--base-port", str(free_base_port(1))], capture_output=True, text=True, cwd=REPO,
                          timeout=20, env={**os.environ, "PYTHONPATH": str(REPO)})
    assert done.returncode == 2 and done.stdout == "" and "cannot write the tlogs" in done.stderr


# -- the real MAVProxy ---------------------------------------------------------------------------------------------
MAVPROXY = shutil.which("mavproxy.py")


@pytest.mark.skipif(MAVPROXY is None, reason="MAVProxy is not installed (pip install MAVProxy==1.8.75)")
def test_mavproxy_on_the_gcs_endpoint_gets_parameters_by_ftp_at_once_without_a_fence_alarm(tmp_path):
    """MAVProxy 1.8.75 headless, listening as a ground station: parameters by MAVFTP in under 5 s, no FTP
    timeout, no fence alarm, no "Arming checks disabled" when a vehicle arms; nothing dropped as other system."""
    port = free_base_port(1)
    sim = Sim("--gcs", f"udp:127.0.0.1:{port}", "--tlog-dir", str(tmp_path / "tlogs"), n=2)
    proc = subprocess.Popen([MAVPROXY, "--master", f"udp:127.0.0.1:{port}", "--daemon", "--non-interactive"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=tmp_path,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"}, start_new_session=True)
    lines: list[tuple[float, str]] = []
    reader = threading.Thread(target=lambda: lines.extend((time.monotonic(), x.rstrip()) for x in proc.stdout),
                              daemon=True)
    reader.start()

    def seen(text: str, timeout: float) -> float | None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            found = next((t for t, x in list(lines) if text in x), None)
            if found is not None:
                return found
            time.sleep(0.05)
        return None

    try:
        detected = seen("Detected vehicle 1:1", 30)
        assert detected is not None, "\n".join(x for _, x in lines)
        received = seen("parameters (ftp)", 10)
        assert received is not None and received - detected < 5.0, "\n".join(x for _, x in lines)
        conn = sim.connect(1)
        assert command(conn, M.MAV_CMD_DO_SET_MODE, 1, 4).result == M.MAV_RESULT_ACCEPTED
        assert command(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        assert seen("ARMED", 10) is not None, "\n".join(x for _, x in lines)
        time.sleep(1.0)
        conn.close()
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        reader.join(5)
        err = sim.close()
    out = "\n".join(x for _, x in lines)
    for bad in ("FTP: request timed out", "fence breach", "Arming checks disabled"):
        assert bad not in out, out
    assert re.search(r"Received \d+ parameters \(ftp\)", out)
    assert "ARMING_CHECK" in (tmp_path / "mav.parm").read_text()
    assert summary_counts(err)["other system"] == 0
    print(f"MAVProxy: parameters {received - detected:.2f} s after it detected the vehicle")


def test_a_vehicles_stream_goes_out_in_datagrams_of_whole_packets_under_an_ethernet_mtu():
    from sim_bridge.mavlink.link import MAX_DATAGRAM_BYTES, coalesce

    packets = [bytes([i]) * 300 for i in range(10)] + [b"x" * 2000]  # a packet over the limit travels alone
    datagrams = coalesce(packets)
    assert b"".join(datagrams) == b"".join(packets)  # in order, nothing lost or cut
    assert [len(d) for d in datagrams] == [1200, 1200, 600, 2000] and MAX_DATAGRAM_BYTES < 1472
