"""The built-in vehicles over real UDP on loopback, with pymavlink as the client (as a ground station would be)."""

import json
import os
import random
import socket
import time

import pytest
from pymavlink import mavutil

from sim_bridge.world import PropulsionModel, load_scenario
from tests.support.mavsim import Sim, command, fly_to, guided_takeoff, wait_for

M = mavutil.mavlink


@pytest.fixture(scope="module")
def sim():
    s = Sim("--speedup", "20", n=6)
    yield s
    s.close()


def test_vehicle_boots_disarmed_in_stabilize_as_an_ardupilot_quadrotor(sim):
    conn = sim.connect(1)
    hb = wait_for(conn, "HEARTBEAT", cond=lambda m: m.get_srcSystem() == 1)
    assert hb.type == M.MAV_TYPE_QUADROTOR and hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert hb.custom_mode == 0 and not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    state = wait_for(conn, "EXTENDED_SYS_STATE")
    assert state.landed_state == M.MAV_LANDED_STATE_ON_GROUND
    conn.close()


def test_guided_arm_take_off_and_fly_to_a_local_ned_target(sim):
    conn = sim.connect(2)
    pos = guided_takeoff(conn, 210)
    hb = wait_for(conn, "HEARTBEAT", cond=lambda m: m.get_srcSystem() == 2)
    assert hb.custom_mode == 4 and hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    local = wait_for(conn, "LOCAL_POSITION_NED")
    target = (local.x + (60.0 if local.x < 500 else -60.0), local.y + (40.0 if local.y < 500 else -40.0), -240.0)
    local = fly_to(conn, target)
    assert (local.x, local.y, local.z) == pytest.approx(target, abs=0.5)
    assert pos.relative_alt == pytest.approx(210_000, abs=100)
    # A target outside the UAV bounds is clamped to them and reported.
    far = fly_to(conn, (5000.0, target[1], -999.0), timeout=10, tol_m=1e9)  # one round
    assert wait_for(conn, "STATUSTEXT", cond=lambda m: "clamped" in m.text)
    far = fly_to(conn, (950.0, target[1], -400.0), timeout=20)
    assert far.x == pytest.approx(950.0, abs=0.5) and far.z == pytest.approx(-400.0, abs=0.5)
    conn.close()


def test_hover_power_from_telemetry_equals_the_world_models_p0(sim):
    conn = sim.connect(3)
    guided_takeoff(conn, 215)
    # Messages arrive in order: the first SYS_STATUS after a position report at altitude with no climb rate
    # reports the power of hovering.
    wait_for(conn, "GLOBAL_POSITION_INT", cond=lambda g: g.vz == 0 and g.relative_alt >= 214_900)
    status = wait_for(conn, "SYS_STATUS")
    battery = wait_for(conn, "BATTERY_STATUS")
    power_w = status.voltage_battery / 1000 * status.current_battery / 100
    p0 = PropulsionModel.from_scenario(load_scenario()).hover_power_w
    assert power_w == pytest.approx(p0, rel=0.01)
    assert battery.current_battery == status.current_battery and 0 < battery.battery_remaining <= 100
    conn.close()


def test_commands_are_acknowledged_and_unknown_ones_unsupported(sim):
    conn = sim.connect(4)
    assert command(conn, 31999).result == M.MAV_RESULT_UNSUPPORTED
    ack = command(conn, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 50)  # not armed, not GUIDED
    assert ack.result == M.MAV_RESULT_FAILED
    text = wait_for(conn, "STATUSTEXT", cond=lambda m: "Takeoff" in m.text)
    assert "GUIDED" in text.text
    assert command(conn, M.MAV_CMD_DO_SET_MODE, 1, 9).result == M.MAV_RESULT_ACCEPTED  # LAND on the ground
    ack = command(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack.result == M.MAV_RESULT_FAILED  # arming refused, with the reason
    assert "not armable" in wait_for(conn, "STATUSTEXT", cond=lambda m: m.text.startswith("Arm")).text
    conn.close()


def test_what_ground_stations_ask_for_on_connect(sim):
    conn = sim.connect(5)
    ack = command(conn, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    version = wait_for(conn, "AUTOPILOT_VERSION")
    assert version.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    command(conn, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION)
    home = wait_for(conn, "HOME_POSITION")
    assert home.latitude / 1e7 == pytest.approx(53.3438, abs=0.01) and home.longitude / 1e7 == pytest.approx(-6.2546,
                                                                                                            abs=0.02)
    conn.mav.param_request_list_send(5, 1)
    first = wait_for(conn, "PARAM_VALUE")
    assert first.param_count >= 10
    conn.mav.param_set_send(5, 1, b"WPNAV_SPEED", 1234.0, M.MAV_PARAM_TYPE_REAL32)
    echo = wait_for(conn, "PARAM_VALUE", cond=lambda m: m.param_id == "WPNAV_SPEED" and m.param_value == 1234.0)
    assert echo.param_count == first.param_count
    conn.mav.param_request_read_send(5, 1, b"RTL_ALT", -1)
    assert wait_for(conn, "PARAM_VALUE", cond=lambda m: m.param_id == "RTL_ALT").param_value == 21000.0
    conn.mav.mission_request_list_send(5, 1)
    assert wait_for(conn, "MISSION_COUNT").count == 0
    request = [7, 0, 42, 4, 8, 0, 0, 0, 0, 0, 0, 0, *b"none.txt"]  # seq 7, session 42, OpenFileRO "none.txt"
    conn.mav.file_transfer_protocol_send(0, 5, 1, request + [0] * (251 - len(request)))
    ftp = wait_for(conn, "FILE_TRANSFER_PROTOCOL").payload
    assert ftp[:6] == [8, 0, 42, 129, 1, 4] and ftp[12] == 10  # seq 8, session 42, NAK of OpenFileRO: not found
    conn.close()


def test_message_interval_changes_a_stream_rate(sim):
    conn = sim.connect(6)
    assert command(conn, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 1_000_000).result == 0
    wait_for(conn, "ATTITUDE")
    boots = [wait_for(conn, "ATTITUDE").time_boot_ms for _ in range(3)]
    assert min(b - a for a, b in zip(boots, boots[1:], strict=False)) >= 900  # 1 Hz of vehicle time now, not 10 Hz
    command(conn, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 0)  # back to the default
    conn.close()


def test_two_clients_at_once_both_get_telemetry_and_answers(sim):
    a, b = sim.connect(1, source_system=255), sim.connect(1, source_system=254)
    wait_for(a, "HEARTBEAT")
    wait_for(b, "HEARTBEAT")
    assert command(b, 31999).result == M.MAV_RESULT_UNSUPPORTED
    assert wait_for(a, "GLOBAL_POSITION_INT") and wait_for(b, "GLOBAL_POSITION_INT")
    a.close()
    b.close()


@pytest.fixture
def quiet_sim():
    """One vehicle in real time: little telemetry, so that a test client never falls behind its socket."""
    s = Sim(n=1)
    yield s
    s.close()


def test_a_burst_of_garbage_leaves_the_vehicle_healthy(quiet_sim):
    sim = quiet_sim
    rng = random.Random(7)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    conn = sim.connect(1)
    valid = conn.mav.command_long_encode(1, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0).pack(conn.mav)
    for i in range(3000):
        kind = i % 4
        if kind == 0:
            data = os.urandom(rng.randrange(1, 300))
        elif kind == 1:
            data = valid[: rng.randrange(1, len(valid))]  # truncated
        elif kind == 2:
            data = bytearray(valid)
            data[rng.randrange(len(data))] ^= 0xFF  # a flipped byte: bad CRC
            data = bytes(data)
        else:
            data = b"\xfd" + os.urandom(rng.randrange(0, 280))  # a plausible start, then noise
        sock.sendto(data, ("127.0.0.1", sim.ports[1]))
    sock.close()
    time.sleep(0.5)  # the vehicle's socket buffer overflowed with garbage: let it drain, as a real link would
    assert command(conn, 31999, timeout=10).result == M.MAV_RESULT_UNSUPPORTED
    assert sim.proc.poll() is None
    conn.close()


def test_messages_for_another_system_are_ignored(sim):
    conn = sim.connect(3)
    conn.mav.command_long_send(99, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0)
    with pytest.raises(AssertionError):
        wait_for(conn, "COMMAND_ACK", timeout=1.5)
    conn.close()


def test_failsafe_brakes_when_the_controller_falls_silent():
    sim = Sim("--speedup", "10", "--set", "vehicle.controller_timeout_s=2", n=1)
    try:
        conn = sim.connect(1)
        guided_takeoff(conn, 210, timeout=30)
        local = wait_for(conn, "LOCAL_POSITION_NED")
        conn.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0x0DF8, local.x + 500, local.y,
                                                    -210, 0, 0, 0, 0, 0, 0, 0, 0)
        # then silence: only listening from here on (no heartbeats)
        deadline, mode, texts = time.monotonic() + 10, None, []
        while time.monotonic() < deadline and mode != 17:
            msg = conn.recv_match(type=["HEARTBEAT", "STATUSTEXT"], blocking=True, timeout=0.5)
            if msg is not None and msg.get_type() == "HEARTBEAT":
                mode = msg.custom_mode
            elif msg is not None:
                texts.append(msg.text)
        assert mode == 17  # BRAKE
        assert any("Controller lost" in t for t in texts), texts
        conn.close()
    finally:
        sim.close()


def test_signing_refuses_unsigned_commands(tmp_path):
    key = bytes(range(32))
    (tmp_path / "key").write_text(key.hex())
    sim = Sim("--speedup", "5", "--signing-key", str(tmp_path / "key"), n=1)
    try:
        unsigned = sim.connect(1)
        unsigned.mav.command_long_send(1, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0)
        with pytest.raises(AssertionError):
            wait_for(unsigned, "COMMAND_ACK", timeout=1.5)
        signed = sim.connect(1, source_system=254)
        signed.setup_signing(key, sign_outgoing=True)
        assert command(signed, 31999).result == M.MAV_RESULT_UNSUPPORTED
        unsigned.close()
        signed.close()
    finally:
        err = sim.close()
    assert "refused signature" in err and "refused signature 0" not in err


def test_a_duplicated_system_id_is_refused_at_start():
    import subprocess
    import sys

    from tests.support.mavsim import REPO
    done = subprocess.run([sys.executable, "-m", "sim_bridge", "--uavs", "3", "--sysids", "1,2,2"],
                          capture_output=True, text=True, cwd=REPO, timeout=60,
                          env={**os.environ, "PYTHONPATH": str(REPO)})
    assert done.returncode == 2 and "system id 2 is used by more than one vehicle" in done.stderr


def test_lockstep_advances_one_world_step_per_round_of_targets_and_records_it(tmp_path):
    record = tmp_path / "run.jsonl"
    sim = Sim("--lockstep", "--speedup", "20", "--record", str(record), "--set", "vehicle.lockstep_timeout_s=30",
              n=1)
    try:
        conn = sim.connect(1)
        local = guided_takeoff(conn, 210, timeout=30)  # no controller yet: the clock runs in (fast) real time
        local = wait_for(conn, "LOCAL_POSITION_NED")

        def target():
            conn.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0x0DF8, local.x, local.y,
                                                        -210.0, 0, 0, 0, 0, 0, 0, 0, 0)

        target()  # from now on the vehicle has a controller, and time waits for it
        time.sleep(0.5)
        while conn.recv_match(blocking=True, timeout=0.3) is not None:  # drain what came before
            pass
        served, steps = [], []
        for _ in range(30):
            target()
            steps.append(wait_for(conn, "NAMED_VALUE_INT", cond=lambda m: m.name == "STEP"))  # the world's index,
            served.append(wait_for(conn, "NAMED_VALUE_INT", cond=lambda m: m.name == "SERVED"))  # then SERVED
        times = [m.time_boot_ms for m in served]
        assert all(b - a == 1000 for a, b in zip(times, times[1:], strict=False)), times  # one step per round
        assert [m.time_boot_ms for m in steps] == times
        assert [m.value for m in steps] == list(range(steps[0].value, steps[0].value + 30))
        time.sleep(1.0)
        assert conn.recv_match(type="NAMED_VALUE_INT", blocking=True, timeout=0.5) is None  # no target, no step
    finally:
        sim.close()
    rows = [json.loads(line) for line in record.read_text().splitlines()]
    assert len(rows) >= 30 and rows[0]["step"] == 0  # the episode started when the vehicle was deployed
    last = rows[-1]
    assert set(last) >= {"t_s", "step", "ee_bpj", "outage", "bits", "energy_j", "users", "vehicles"}
    assert len(last["users"]["x_m"]) == len(last["users"]["y_m"]) == 400
    assert set(last["vehicles"][0]) >= {"sysid", "x_m", "y_m", "h_m", "mode", "served", "power_w", "energy_j",
                                        "target_late"}
    assert last["vehicles"][0]["mode"] == "GUIDED" and last["vehicles"][0]["h_m"] == pytest.approx(210.0)
    assert last["vehicles"][0]["energy_j"] == pytest.approx(168.49, rel=1e-3)  # hovering for the whole step


def test_a_world_step_comes_to_each_client_as_one_datagram_step_then_served_and_every_step_is_recorded(tmp_path):
    """A vehicle's STEP and SERVED share one datagram, the step's index first (an agent wakes once and knows which
    step SERVED closes), both stamped with the step's time; the record, written after the step's datagrams went
    out, still holds every step announced, the last one included."""
    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    listener.bind(("127.0.0.1", 0))
    listener.settimeout(5)
    record = tmp_path / "run.jsonl"
    sim = Sim("--out", f"udp:127.0.0.1:{listener.getsockname()[1]}", "--speedup", "20", "--record", str(record),
              "--set", "vehicle.episode_start=boot", n=2)
    steps: dict[int, list[int]] = {1: [], 2: []}
    try:
        deadline = time.monotonic() + 20
        while min(map(len, steps.values())) < 6 and time.monotonic() < deadline:
            data = listener.recv(65536)
            mav = mavutil.mavlink.MAVLink(None)  # a frame never spans datagrams: one parser per datagram
            named = [m for m in mav.parse_buffer(data) or [] if m.get_type() == "NAMED_VALUE_INT"]
            if not named:
                continue
            assert [m.name for m in named] == ["STEP", "SERVED"], [m.name for m in named]
            step, served = named
            assert step.get_srcSystem() == served.get_srcSystem() and step.time_boot_ms == served.time_boot_ms
            steps[step.get_srcSystem()].append(step.value)
    finally:
        sim.close()
        listener.close()
    assert all(len(v) >= 6 and v == list(range(v[0], v[0] + len(v))) for v in steps.values()), steps
    recorded = [json.loads(line)["step"] for line in record.read_text().splitlines()]
    assert recorded == list(range(1, len(recorded) + 1))
    assert max(max(v) for v in steps.values()) <= recorded[-1]


def test_out_address_gets_telemetry_without_asking():
    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    listener.bind(("127.0.0.1", 0))
    listener.settimeout(5)
    port = listener.getsockname()[1]
    sim = Sim("--out", f"udp:127.0.0.1:{port}", n=2)
    try:
        mav = mavutil.mavlink.MAVLink(None)
        systems = set()
        deadline = time.monotonic() + 5
        while len(systems) < 2 and time.monotonic() < deadline:
            data = listener.recv(4096)
            for msg in mav.parse_buffer(data) or []:
                if msg.get_type() == "HEARTBEAT":
                    systems.add(msg.get_srcSystem())
        assert systems == {1, 2}
    finally:
        sim.close()
        listener.close()


def test_signing_refuses_forged_and_replayed_packets(tmp_path):
    key = bytes(range(32))
    (tmp_path / "key").write_text(key.hex())
    sim = Sim("--signing-key", str(tmp_path / "key"), n=1)
    try:
        forger = sim.connect(1, source_system=250)
        forger.setup_signing(bytes(32), sign_outgoing=True)  # the wrong key
        forger.mav.command_long_send(1, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0)
        with pytest.raises(AssertionError):
            wait_for(forger, "COMMAND_ACK", timeout=1.5)
        good = sim.connect(1, source_system=251)
        good.setup_signing(key, sign_outgoing=True)
        packet = good.mav.command_long_encode(1, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0).pack(good.mav)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.sendto(packet, ("127.0.0.1", sim.ports[1]))
        time.sleep(0.3)
        sock.sendto(packet, ("127.0.0.1", sim.ports[1]))  # the same bytes again: a replay
        sock.close()
        assert command(good, 31999).result == M.MAV_RESULT_UNSUPPORTED  # the real owner of the key still flies
        forger.close()
        good.close()
    finally:
        err = sim.close()
    refused = int(err.split("refused signature ")[1].split()[0])
    assert refused >= 2  # the forged command and the replayed one


def test_low_battery_sends_the_vehicle_home_and_lands_it():
    # 600 mAh x 22.2 V = 48 kJ, low at half: about two minutes of flight, then enough to land from 210 m.
    sim = Sim("--speedup", "20", "--set", "battery.capacity_mah=600", "--set", "vehicle.low_battery_fraction=0.5",
              n=1)
    try:
        conn = sim.connect(1)
        guided_takeoff(conn, 210, timeout=30)
        for stream in (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                       M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_VFR_HUD):  # keep this client's socket current
            command(conn, M.MAV_CMD_SET_MESSAGE_INTERVAL, stream, -1)
        texts, modes = [], []
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not (9 in modes and any("Landed" in t for t in texts)):
            conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)  # stay a live peer
            msg = conn.recv_match(type=["HEARTBEAT", "STATUSTEXT"], blocking=True, timeout=0.5)
            if msg is not None and msg.get_type() == "HEARTBEAT":
                modes.append(msg.custom_mode)
            elif msg is not None:
                texts.append(msg.text)
        assert any(t.startswith("RTL") for t in texts) and 9 in modes  # RTL (home is right below), then LAND
        assert any("Battery low" in t for t in texts) and any("Landed" in t for t in texts)
        conn.close()
    finally:
        sim.close()


def test_global_int_and_velocity_targets_and_set_mode(sim):
    conn = sim.connect(6)
    conn.mav.set_mode_send(6, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4)
    assert wait_for(conn, "COMMAND_ACK", cond=lambda m: m.command == M.MAVLINK_MSG_ID_SET_MODE).result == 0
    assert command(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    assert command(conn, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 230).result == M.MAV_RESULT_ACCEPTED
    g = wait_for(conn, "GLOBAL_POSITION_INT", timeout=20, cond=lambda m: m.relative_alt >= 229_900)
    lat, lon = g.lat + (3000 if g.lat < 533480000 else -3000), g.lon  # about 33 m north or south
    deadline, pos = time.monotonic() + 20, g
    while time.monotonic() < deadline and abs(pos.lat - lat) > 20:
        conn.mav.set_position_target_global_int_send(0, 6, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0x0DF8, lat, lon,
                                                     250.0, 0, 0, 0, 0, 0, 0, 0, 0)
        pos = wait_for(conn, "GLOBAL_POSITION_INT")
    assert abs(pos.lat - lat) <= 20 and pos.lon == pytest.approx(lon, abs=20)
    start = wait_for(conn, "LOCAL_POSITION_NED")
    for _ in range(40):  # velocity only (type_mask 3527): 5 m/s east
        conn.mav.set_position_target_local_ned_send(0, 6, 1, M.MAV_FRAME_LOCAL_NED, 3527, 0, 0, 0, 0, 5.0, 0,
                                                    0, 0, 0, 0, 0)
        now = wait_for(conn, "LOCAL_POSITION_NED")
    assert now.y > start.y + 1.0 and now.x == pytest.approx(start.x, abs=0.5)
    conn.close()


def test_non_finite_command_parameters_are_refused_and_fly_nothing(quiet_sim):
    conn = quiet_sim.connect(1)
    nan, inf = float("nan"), float("inf")
    for cmd, params in ((M.MAV_CMD_DO_SET_MODE, (1, nan)), (M.MAV_CMD_COMPONENT_ARM_DISARM, (inf,)),
                        (M.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, nan)),
                        (M.MAV_CMD_SET_MESSAGE_INTERVAL, (M.MAVLINK_MSG_ID_ATTITUDE, nan)),
                        (M.MAV_CMD_REQUEST_MESSAGE, (nan,))):
        assert command(conn, cmd, *params).result == M.MAV_RESULT_DENIED
    assert command(conn, M.MAV_CMD_DO_SET_MODE, 1, 4).result == M.MAV_RESULT_ACCEPTED
    assert command(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    assert command(conn, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, inf).result == M.MAV_RESULT_DENIED
    conn.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0x0DF8, nan, 0, -300, 0, 0, 0,
                                                0, 0, 0, 0, 0)
    pos = wait_for(conn, "LOCAL_POSITION_NED")
    assert all(map(lambda v: v == v, (pos.x, pos.y, pos.z))) and pos.z == 0.0  # finite, still on the ground
    conn.close()
