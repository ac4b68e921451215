"""Issue 10 item 12: clients that fly GUIDED with mission items (DroneKit, ground stations without DO_REPOSITION).

DroneKit's ``simple_goto`` sends MISSION_ITEM with ``current = 2`` to system 0, which ArduPilot flies as a guided
goto. The pymavlink tests send exactly those bytes; the DroneKit test runs the library itself.
"""

import math
import time

import pytest
from pymavlink import mavutil

from tests.support.mavsim import Sim, set_streams, take_off, wait_at_altitude, wait_for

M = mavutil.mavlink
PATIENT = ("--set", "uav.h_min_m=5", "--set", "vehicle.controller_timeout_s=1000")


def at_rest(conn, x_m: float, y_m: float, h_m: float, timeout: float = 20.0, tol_m: float = 0.05):
    return wait_for(conn, "LOCAL_POSITION_NED", timeout,
                    lambda p: max(abs(p.x - x_m), abs(p.y - y_m), abs(-p.z - h_m)) < tol_m and p.vx == p.vy == 0)


def mission_ack(conn):
    return wait_for(conn, "MISSION_ACK", 5)


@pytest.fixture
def flying():
    sim = Sim("--speedup", "20", *PATIENT, n=1)
    conn = sim.connect(1)
    set_streams(conn, {"LOCAL_POSITION_NED": 0.1, "GLOBAL_POSITION_INT": 0.1})
    take_off(conn, 30)
    here = wait_at_altitude(conn, 30)
    yield conn, here, wait_for(conn, "GLOBAL_POSITION_INT")
    conn.close()
    sim.close()


def test_a_mission_item_with_current_2_is_flown_as_a_guided_goto_as_dronekit_sends_it(flying):
    conn, here, pos = flying
    north_m = 30.0
    lat = pos.lat / 1e7 + math.degrees(north_m / 6_378_137.0)
    # DroneKit's simple_goto(LocationGlobalRelative): MISSION_ITEM to system 0, component 0, altitude above home.
    conn.mav.mission_item_send(0, 0, 0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_CMD_NAV_WAYPOINT, 2, 0, 0, 0, 0, 0,
                               lat, pos.lon / 1e7, 40.0)
    assert mission_ack(conn).type == M.MAV_MISSION_ACCEPTED
    at_rest(conn, here.x + north_m, here.y, 40.0, tol_m=0.5)  # float32 degrees: 0.4 m steps of latitude
    # MISSION_ITEM_INT, altitude above mean sea level (home is 20 m above it).
    conn.mav.mission_item_int_send(1, 1, 0, M.MAV_FRAME_GLOBAL_INT, M.MAV_CMD_NAV_WAYPOINT, 2, 0, 0, 0, 0, 0,
                                   pos.lat, pos.lon, 55.0)
    assert mission_ack(conn).type == M.MAV_MISSION_ACCEPTED
    at_rest(conn, here.x, here.y, 35.0)
    # current = 3: only the altitude changes.
    conn.mav.mission_item_int_send(1, 1, 0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT, 3, 0, 0, 0,
                                   0, 0, 0, 0, 45.0)
    assert mission_ack(conn).type == M.MAV_MISSION_ACCEPTED
    at_rest(conn, here.x, here.y, 45.0)


def test_a_guided_goto_outside_guided_or_in_a_local_frame_is_refused_with_its_reason(flying):
    conn, here, pos = flying
    conn.mav.mission_item_int_send(1, 1, 0, M.MAV_FRAME_LOCAL_NED, M.MAV_CMD_NAV_WAYPOINT, 2, 0, 0, 0, 0, 0, 10, 10,
                                   -40)
    assert mission_ack(conn).type == M.MAV_MISSION_UNSUPPORTED_FRAME
    conn.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_MODE, 0, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 5, 0, 0, 0, 0, 0)
    wait_for(conn, "HEARTBEAT", 5, lambda m: m.get_srcSystem() == 1 and m.custom_mode == 5)  # LOITER
    conn.mav.mission_item_int_send(1, 1, 0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT, 2, 0, 0, 0,
                                   0, 0, pos.lat, pos.lon, 60.0)
    assert mission_ack(conn).type == M.MAV_MISSION_ERROR
    wait_for(conn, "STATUSTEXT", 5, lambda m: "GUIDED" in m.text)
    time.sleep(0.2)  # 4 s of vehicle time: it stays where it was
    assert at_rest(conn, here.x, here.y, 30.0, timeout=2)


def test_autopilot_version_reports_the_capabilities_the_vehicle_implements():
    sim = Sim(n=1)
    try:
        conn = sim.connect(1)
        conn.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0,
                                   0, 0)
        caps = wait_for(conn, "AUTOPILOT_VERSION", 5).capabilities
        for bit in ("MAVLINK2", "PARAM_FLOAT", "MISSION_FLOAT", "MISSION_INT", "COMMAND_INT",
                    "SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT", "FTP"):  # FTP: param.pck
            assert caps & getattr(M, f"MAV_PROTOCOL_CAPABILITY_{bit}"), bit
        for bit in ("SET_ATTITUDE_TARGET", "TERRAIN", "MISSION_FENCE", "MISSION_RALLY",
                    "FLIGHT_TERMINATION", "COMPASS_CALIBRATION"):
            assert not caps & getattr(M, f"MAV_PROTOCOL_CAPABILITY_{bit}"), bit
        conn.close()
    finally:
        sim.close()


def test_dronekit_connects_takes_off_and_flies_to_a_point_with_simple_goto():
    dronekit = pytest.importorskip("dronekit")
    sim = Sim("--speedup", "5", *PATIENT, n=1)
    vehicle = None
    try:
        vehicle = dronekit.connect(f"udpout:127.0.0.1:{sim.ports[1]}", wait_ready=True, timeout=30,
                                   heartbeat_timeout=15)
        vehicle.mode = dronekit.VehicleMode("GUIDED")
        deadline = time.monotonic() + 10
        while vehicle.mode.name != "GUIDED" and time.monotonic() < deadline:
            time.sleep(0.05)
        vehicle.armed = True
        while not vehicle.armed and time.monotonic() < deadline:
            time.sleep(0.05)
        assert vehicle.mode.name == "GUIDED" and vehicle.armed
        vehicle.simple_takeoff(20)
        deadline = time.monotonic() + 20
        while vehicle.location.global_relative_frame.alt < 19.9 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert vehicle.location.global_relative_frame.alt >= 19.9
        start = vehicle.location.global_relative_frame
        goal = dronekit.LocationGlobalRelative(start.lat + math.degrees(25 / 6_378_137.0), start.lon, 30)
        vehicle.simple_goto(goal)
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            here = vehicle.location.global_relative_frame
            north_m = math.radians(here.lat - start.lat) * 6_378_137.0
            if abs(north_m - 25) < 0.5 and abs(here.alt - 30) < 0.1:  # (MISSION_ITEM: float32 degrees, 0.4 m)
                break
            time.sleep(0.05)
        here = vehicle.location.global_relative_frame
        assert math.radians(here.lat - start.lat) * 6_378_137.0 == pytest.approx(25, abs=0.5)
        assert here.alt == pytest.approx(30, abs=0.1)
    finally:
        if vehicle is not None:
            vehicle.close()
        sim.close()
