"""Issue 16, ground stations that just work: SYS_STATUS bits of a vehicle with no fence enabled and the parameters
ground stations read at connect. Over real loopback sockets with pymavlink's codec."""

from __future__ import annotations

from mavsim import Sim, command, wait_for
from pymavlink import mavutil

M = mavutil.mavlink
# What ground stations read at connect: MAVProxy (arming, battery) and QGroundControl's set-up checks.
CONNECT_PARAMS = ("ARMING_CHECK", "BATT_MONITOR", "BATT_CAPACITY", "FRAME_CLASS", "FRAME_TYPE", "FENCE_ENABLE",
                  "RCMAP_ROLL", "RCMAP_PITCH", "RCMAP_THROTTLE", "RCMAP_YAW", "RC1_MIN", "RC4_TRIM", "COMPASS_DEV_ID",
                  "COMPASS_USE", "COMPASS_DEV_ID3", "COMPASS_USE3", "COMPASS_OFS_X", "INS_ACCOFFS_Z")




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


