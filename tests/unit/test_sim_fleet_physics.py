"""The fleet's physics tick: every vehicle's target flight advanced in one array call gives each vehicle the very
numbers its own physics() gives (the kinematics are elementwise over vehicles), whatever the mix of states."""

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
