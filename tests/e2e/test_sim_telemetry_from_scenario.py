"""What the vehicles report that the physics does not model comes from the scenario's ``vehicle:`` section."""

import os
import subprocess
import sys
import time

from pymavlink import mavutil

from tests.support.mavsim import REPO, Sim, command, wait_for

M = mavutil.mavlink


def test_gps_battery_cells_firmware_and_stream_interval_follow_the_scenario():
    sim = Sim("--set", "vehicle.gps_satellites=7", "--set", "vehicle.gps_hdop=1.5", "--set", "vehicle.gps_fix_type=2",
              "--set", "vehicle.battery_cells=4", "--set", "vehicle.firmware_version=4.6.2",
              "--set", "vehicle.heartbeat_interval_s=0.2", n=1)
    try:
        conn = sim.connect(1)
        gps = wait_for(conn, "GPS_RAW_INT")
        assert (gps.satellites_visible, gps.eph, gps.fix_type) == (7, 150, 2)
        cells = wait_for(conn, "BATTERY_STATUS").voltages
        assert cells[:4] == [5550] * 4 and cells[4:] == [65535] * 6  # 22.2 V over 4 cells
        assert command(conn, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION).result == 0
        version = wait_for(conn, "AUTOPILOT_VERSION").flight_sw_version
        assert version >> 8 == (4 << 16) | (6 << 8) | 2 and version & 0xFF == M.FIRMWARE_VERSION_TYPE_OFFICIAL
        wait_for(conn, "HEARTBEAT", cond=lambda m: m.get_srcSystem() == 1)
        beats, end = 0, time.monotonic() + 1.5
        while time.monotonic() < end:
            msg = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.1)
            beats += msg is not None and msg.get_srcSystem() == 1
        assert beats >= 4  # 5 Hz (7 in 1.5 s), not the usual 1 Hz (2 at most)
        conn.close()
    finally:
        sim.close()


def test_a_firmware_version_that_is_not_major_minor_patch_is_refused_naming_the_key():
    done = subprocess.run([sys.executable, "-m", "sim_bridge", "--uavs", "1", "--set", "vehicle.firmware_version=4.5"],
                          capture_output=True, text=True, cwd=REPO, timeout=20,
                          env={**os.environ, "PYTHONPATH": str(REPO)})
    assert done.returncode == 2 and "vehicle.firmware_version must look like '4.5.0'" in done.stderr
