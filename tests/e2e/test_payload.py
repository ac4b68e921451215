"""The payload world (``uav-payload``) without SITL: where it starts each UAV, the parameters it gives ArduCopter,
and its energy meter on vehicles whose battery telemetry is known (uav-sim's is SPEC's model)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from mavlink_common.geodesy import FlatEarth
from policies.env import BatchedFleetEnv
from sim_bridge.payload import PayloadError, PayloadWorld
from sim_bridge.payload.sitl import sitl_parameters
from sim_bridge.world import load_scenario
from tests.support.agentfleet import wait_until
from tests.support.mavsim import REPO, Sim, free_base_port, guided_takeoff

ENV = {**os.environ, "PYTHONPATH": str(REPO)}


def test_each_uav_starts_at_home_where_the_training_environment_starts_it():
    scenario = load_scenario(None, {"uav.count": 4})
    payload = PayloadWorld(scenario, [f"udpin:127.0.0.1:{20001 + 10 * i}" for i in range(4)], seed=7)
    env = BatchedFleetEnv(scenario, n_worlds=1, seed=7)
    area = FlatEarth(scenario.vehicle.home_lat_deg, scenario.vehicle.home_lon_deg)
    homes = payload.homes()
    xy = np.array([area.to_north_east(lat, lon) for lat, lon, _ in homes])
    assert xy == pytest.approx(env.world.uav_pos_m[0, :, :2], abs=1e-6)
    assert {amsl for *_, amsl in homes} == {scenario.vehicle.home_amsl_m}
    with pytest.raises(PayloadError, match="4 UAVs need 4 vehicle addresses, got 1"):
        PayloadWorld(scenario, ["udpin:127.0.0.1:20001"])


def test_sitl_parameters_fly_the_scenarios_kinematics_clamped_to_ardupilots_ranges_and_say_so():
    params = {name: (value, why) for name, value, why in sitl_parameters(load_scenario())}
    assert params["WPNAV_SPEED"] == (2000.0, "kinematics.max_horizontal_speed_mps = 20")
    assert params["WPNAV_SPEED_UP"][0] == 1000.0 and "clamped to ArduPilot's 10..1000" in params["WPNAV_SPEED_UP"][1]
    assert params["WPNAV_ACCEL"] == (500.0, "kinematics.max_acceleration_mps2 = 5")
    slow = {n: v for n, v, _ in sitl_parameters(load_scenario(None, {"kinematics.max_horizontal_speed_mps": 8.0}))}
    assert slow["WPNAV_SPEED"] == 800.0


def test_on_uav_sim_the_battery_energy_it_measures_is_the_rotary_wing_models(tmp_path):
    """uav-sim's SYS_STATUS carries SPEC's model power, so the payload world's two meters (battery telemetry, and the
    model of the reported velocity) must agree step by step: this checks the integration over each step's interval
    of every autopilot's own clock, the positions in the area frame and the release at the starts."""
    n, seed, steps = 2, 3, 20
    sim = Sim("--speedup", "20", "--seed", str(seed), "--set", "vehicle.controller_timeout_s=600", n=n)
    record = tmp_path / "payload.jsonl"
    links = ",".join(f"udpout:127.0.0.1:{sim.ports[s]}" for s in (1, 2))
    payload = None
    try:
        payload = subprocess.Popen([sys.executable, "-m", "sim_bridge.payload", "--uavs", str(n), "--vehicles", links,
                                    "--seed", str(seed), "--record", str(record), "--duration", str(steps)],
                                   cwd=REPO, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        conns = [sim.connect(s) for s in (1, 2)]
        for conn in conns:
            guided_takeoff(conn, 210.0)  # at home: where the environment starts each UAV
        wait_until(lambda: record.exists() and record.stat().st_size > 0, 60, "the release")
        start = np.array([[v["x_m"], v["y_m"], v["h_m"]] for v in json.loads(record.read_text().splitlines()[0])
                          ["vehicles"]])
        for k in range(3):  # a few moves: 20 m north for vehicle 1, 15 m up for vehicle 2, a step apart
            for j, conn in enumerate(conns):
                x, y, h = start[j] + (k + 1) * np.array([[20.0, 0, 0], [0, 0, 15.0]][j])
                conn.mav.set_position_target_local_ned_send(0, j + 1, 1, 1, 0x0DF8, x, y, -h, 0, 0, 0, 0, 0, 0, 0, 0)
            time.sleep(0.2)
        out, err = payload.communicate(timeout=60)
        assert payload.returncode == 0, err
    finally:
        if payload is not None:
            payload.kill()
            payload.wait()
        sim.close()
    assert "vehicle 1 ready sysid 1" in out and "vehicle 2 ready sysid 2" in out
    rows = [json.loads(line) for line in record.read_text().splitlines()]
    assert [r["step"] for r in rows] == list(range(steps + 1))
    env = BatchedFleetEnv(load_scenario(None, {"uav.count": n}), n_worlds=1, seed=seed)
    assert start == pytest.approx(env.world.uav_pos_m[0], abs=1.0)  # released where the environment starts
    last = np.array([[v["x_m"], v["y_m"], v["h_m"]] for v in rows[-1]["vehicles"]])
    assert last - start == pytest.approx(np.array([[60, 0, 0], [0, 0, 45]]), abs=0.1)  # GLOBAL_POSITION_INT in the area
    battery = np.array([[v["energy_j"] for v in r["vehicles"]] for r in rows[1:]])
    model = np.array([[v["model_energy_j"] for v in r["vehicles"]] for r in rows[1:]])
    assert battery.min() > 150  # a hover step is 168 J
    assert battery.max() > 250  # the climbs (W v_z on top)
    assert battery.sum() == pytest.approx(model.sum(), rel=0.02)
    assert np.median(np.abs(battery / model - 1)) < 0.01
    assert all(r["energy_source"] == "battery" for r in rows)
    assert sum(v["served"] for r in rows for v in r["vehicles"]) > 0


def test_a_udpin_autopilot_is_heard_from_its_address_only_and_again_from_a_new_port_after_its_silence():
    """SITL's udpclient sends to the payload world's udpin port; another source is dropped while the autopilot
    talks, and a restarted SITL, back from another source port, is heard once the old one has been silent."""
    import asyncio
    import socket

    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    from sim_bridge.payload.world import HOUSEKEEPING_S

    port = free_base_port(1)
    payload = PayloadWorld(load_scenario(None, {"uav.count": 1}), [f"udpin:127.0.0.1:{port}"], stale_s=0.3)
    ap = payload.autopilots[0]
    old, new = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)

    def heartbeat(sock, mode):
        sock.sendto(mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, mode,
                                         0).pack(mav), ("127.0.0.1", port))

    async def run():
        await payload.start()
        task = asyncio.create_task(payload.run())
        try:
            heartbeat(old, 4)
            await asyncio.sleep(0.1)
            assert ap.heard and ap.mode == "GUIDED"
            heartbeat(new, 9)  # while the autopilot talks: dropped
            await asyncio.sleep(0.1)
            assert ap.mode == "GUIDED" and ap.link.counters["foreign_source"] == 1
            await asyncio.sleep(HOUSEKEEPING_S + 0.5)  # silent past stale_s: the housekeeping lets its address go
            heartbeat(new, 9)
            await asyncio.sleep(0.1)
            assert ap.mode == "LAND" and ap.link.source == ("127.0.0.1", new.getsockname()[1])
        finally:
            payload.stop()
            await task
            payload.close()

    try:
        asyncio.run(run())
    finally:
        old.close()
        new.close()
