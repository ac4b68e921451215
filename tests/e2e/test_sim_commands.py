"""How the built-in vehicles fly the commands they get, over real loopback UDP: take-off after landing,
velocity-only and body-frame targets, DO_REPOSITION's altitude frames, and the parameters that set speeds and the
controller failsafe (or are refused)."""

import math
import time

import pytest
from pymavlink import mavutil

from tests.support.mavsim import Sim, command, send_target, set_streams, take_off, wait_at_altitude, wait_for
from tests.support.rawmav import RawClient

M = mavutil.mavlink


# -- the controller's timestamp does not survive landing --------------------------------------------------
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


# -- velocity-only targets fly the commanded velocity ------------------------------------------------------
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


# -- body frames turn with the vehicle, DO_REPOSITION reads its frame, parameters act or are refused ---------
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
