"""A physics tick of the simulated fleet, the paths its speed depends on: every vehicle's target flight advanced in
one array call gives each vehicle the very numbers its own physics() gives (the kinematics are elementwise over
vehicles), whatever the mix of states; a tick's messages share one reading of the vehicle; a tick's packets go out
as one datagram when they fit."""

import numpy as np
import pytest

from sim_bridge.mavlink.copter import SimCopter, physics_all
from sim_bridge.mavlink.link import MAX_DATAGRAM_BYTES, coalesce
from sim_bridge.mavlink.modes import CopterMode
from sim_bridge.world import Kinematics


def _fleet(scenario, n=10):
    k = Kinematics.from_scenario(scenario)
    copters = [SimCopter(i + 1, i, scenario, k, np.array([50.0 + 80 * i, 900.0 - 70 * i])) for i in range(n)]
    for c in copters[:8]:  # 8 and 9 stay on the ground
        c.set_mode(CopterMode.GUIDED)
        c.arm(True)
        c.takeoff(15.0 + 7 * c.index)
    copters[3].params.set("WPNAV_SPEED", 700.0)  # a kinematics of its own
    copters[4].params.set("WPNAV_SPEED_DN", 120.0)  # a narrower descent than the kinematics'
    return copters


def _script(copters, tick, now_s):
    """The same commands to both fleets: targets after the climb, a velocity target, RTL, LAND, a battery drain."""
    if tick == 60:
        for c in copters[:6]:
            c.set_position_target(np.array([300.0 + 40 * c.index, 200.0 + 25 * c.index, 5.0 + 9 * c.index]), now_s)
        copters[6].set_velocity_target(np.array([2.0, -1.5, 0.5]), now_s)
    if tick == 150:
        copters[1].set_mode(CopterMode.RTL)
        copters[2].set_mode(CopterMode.LAND)
        copters[5].battery_j = copters[5].low_battery_j + 50.0  # about to start the battery failsafe


def _state(c):
    return (c.pos_m.tolist(), c.vel_mps.tolist(), c.battery_j, c.energy_step_j, c.power_w, c.yaw_rad, c.mode,
            c.armed, c.airborne, c.taking_off, list(c.events))


@pytest.mark.parametrize("model", ["ideal", "point_mass"])
def test_the_fleets_batched_physics_gives_every_vehicle_the_numbers_of_its_own_physics(scenario, model):
    s = scenario.with_overrides({"kinematics.model": model})
    alone, together = _fleet(s), _fleet(s)
    dt_s = 1.0 / s.kinematics.physics_rate_hz
    for tick in range(1, 400):
        now_s = tick * dt_s
        for fleet in (alone, together):
            _script(fleet, tick, now_s)
        for c in alone:
            c.physics(dt_s, now_s)
        physics_all(together, dt_s, now_s)
        assert [_state(c) for c in together] == [_state(c) for c in alone], f"tick {tick}"
    modes = {c.mode for c in together}
    assert {CopterMode.GUIDED, CopterMode.LAND}.issubset(modes) and any(c.airborne for c in together)


def test_coalescing_sends_a_tick_that_fits_as_one_datagram_and_nothing_for_no_packets():
    packets = [bytes([i]) * 100 for i in range(14)]
    assert coalesce(packets) == [b"".join(packets)] and len(coalesce(packets)[0]) == MAX_DATAGRAM_BYTES
    assert coalesce(packets + [b"x"]) == [b"".join(packets), b"x"]
    assert coalesce([]) == []


def test_a_ticks_streams_report_the_state_read_once_for_them_as_a_request_reports_it(scenario):
    """Every message of a tick reads one Reading of the vehicle: each packs to the bytes the same message asked for
    at that time packs to, and decodes to the vehicle's position, velocity and heading."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    c = _fleet(scenario)[0]
    dt_s = 1.0 / scenario.kinematics.physics_rate_hz
    for tick in range(1, 40):
        c.physics(dt_s, tick * dt_s)
    c.set_position_target(np.array([400.0, 350.0, 60.0]), 40 * dt_s)
    c.physics(dt_s, 40 * dt_s)
    now_s = 41 * dt_s
    c.physics(dt_s, now_s)
    sender, asker, receiver = (mavlink.MAVLink(None, srcSystem=1, srcComponent=1) for _ in range(3))

    def pack(msg):
        packet = msg.pack(sender)
        sender.seq += 1
        return packet

    c.events.clear()  # (the take-off's STATUSTEXT)
    streamed = c.telemetry(sender, now_s, pack)
    assert len(streamed) == len(c.out.streams)  # the first tick after boot: every stream is due
    decoded = {}
    for seq, packet in enumerate(streamed):
        msg = receiver.decode(bytearray(packet))
        decoded[msg.get_type()] = msg
        asker.seq = seq
        assert c.one_message(msg.get_msgId(), asker, now_s).pack(asker) == packet, msg.get_type()
    lat, lon, amsl = c.to_global(c.pos_m)
    g = decoded["GLOBAL_POSITION_INT"]
    assert (g.lat, g.lon, g.alt, g.relative_alt) == (int(lat * 1e7), int(lon * 1e7), int(amsl * 1000),
                                                       int(c.pos_m[2] * 1000))
    assert (g.vx, g.vy, g.hdg) == (int(c.vel_mps[0] * 100), int(c.vel_mps[1] * 100),
                                   int(np.degrees(c.yaw_rad) % 360 * 100)) and g.vx != 0
    local = decoded["LOCAL_POSITION_NED"]
    assert (local.x, local.y, local.z) == pytest.approx((c.pos_m[0], c.pos_m[1], -c.pos_m[2]), rel=1e-6)
    assert decoded["VFR_HUD"].groundspeed == pytest.approx(np.hypot(*c.vel_mps[:2]), rel=1e-6)
    assert decoded["GPS_RAW_INT"].lat == g.lat and decoded["GPS_RAW_INT"].time_usec == int(now_s * 1e6)


def test_vehicles_filling_the_one_stream_message_in_turn_each_send_their_own_state(scenario):
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    copters = _fleet(scenario)
    dt_s = 1.0 / scenario.kinematics.physics_rate_hz
    for tick in range(1, 80):
        physics_all(copters, dt_s, tick * dt_s)
    receiver = mavlink.MAVLink(None)
    for c in copters:
        mav = mavlink.MAVLink(None, srcSystem=c.sysid, srcComponent=1)
        packets = c.telemetry(mav, 8.0, lambda msg, mav=mav: msg.pack(mav))
        g = next(m for m in (receiver.decode(bytearray(p)) for p in packets) if m.get_type() == "GLOBAL_POSITION_INT")
        lat, lon, _ = c.to_global(c.pos_m)
        assert (g.get_srcSystem(), g.lat, g.lon, g.relative_alt) == (c.sysid, int(lat * 1e7), int(lon * 1e7),
                                                                     int(c.pos_m[2] * 1000))
    assert len({c.pos_m[2] for c in copters}) > 2  # climbing at their own rates to their own heights
