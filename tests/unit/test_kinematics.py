"""The point mass shared by the environment and the MAVLink vehicles."""

import numpy as np
import pytest

from sim_bridge.world import Kinematics, PropulsionModel


@pytest.fixture
def ideal(scenario):
    return Kinematics.from_scenario(scenario)


@pytest.fixture
def point_mass(scenario):
    return Kinematics.from_scenario(scenario.with_overrides({"kinematics.model": "point_mass"}))


def advance(k, pos, target, duration, vel=None):
    pos, target = np.array(pos, float), np.array(target, float)
    vel = np.zeros(3) if vel is None else np.array(vel, float)
    return k.advance(pos, vel, target, duration)


def test_one_agent_step_completes_within_one_second(ideal):
    pos, vel, _ = advance(ideal, [100, 100, 210], [120, 100, 210], 1.0)
    assert pos == pytest.approx([120, 100, 210])
    assert vel == pytest.approx([0, 0, 0])
    pos, _, _ = advance(ideal, [100, 100, 210], [100, 100, 225], 1.0)
    assert pos == pytest.approx([100, 100, 225])


def test_speed_limits_hold_horizontally_and_vertically(ideal):
    pos, vel, _ = advance(ideal, [0, 0, 210], [100, 0, 210], 1.0)
    assert pos == pytest.approx([20, 0, 210])
    assert np.linalg.norm(vel) == pytest.approx(20.0)
    pos, _, _ = advance(ideal, [0, 0, 210], [0, 0, 400], 2.0)
    assert pos == pytest.approx([0, 0, 240])  # 15 m/s


def test_diagonal_flight_is_a_straight_line_within_both_limits(ideal):
    # 60 m across and 60 m up: vertical is the binding limit (4 s at 15 m/s), so horizontal runs at 15 m/s too.
    pos, vel, _ = advance(ideal, [0, 0, 210], [60, 0, 270], 1.0)
    assert pos == pytest.approx([15, 0, 225])
    assert vel == pytest.approx([15, 0, 15])


def test_ideal_integration_is_exact_whatever_the_step(ideal, scenario):
    one_pos, _, one_energy = advance(ideal, [0, 0, 210], [35, 10, 222], 1.0)
    pos, vel, total = np.array([0.0, 0, 210]), np.zeros(3), 0.0
    for _ in range(10):
        pos, vel, energy = ideal.advance(pos, vel, np.array([35.0, 10, 222]), 0.1)
        total += energy
    assert pos == pytest.approx(one_pos)
    assert total == pytest.approx(one_energy)


def test_energy_of_a_move_is_power_at_its_speed_then_hover(ideal, scenario):
    p = PropulsionModel.from_scenario(scenario)
    _, _, energy = advance(ideal, [0, 0, 210], [10, 0, 210], 1.0)  # 0.5 s at 20 m/s, 0.5 s hovering
    assert energy == pytest.approx(0.5 * p.power_w(20.0) + 0.5 * p.hover_power_w)


def test_point_mass_respects_acceleration_and_speed_limits_and_stops_at_the_target(point_mass):
    pos, vel = np.array([0.0, 0, 210]), np.zeros(3)
    target = np.array([300.0, 0, 260])
    speeds = []
    for _ in range(400):
        new_pos, new_vel, _ = point_mass.advance(pos, vel, target, 0.1)
        assert np.linalg.norm(new_vel - vel) <= 5.0 * 0.1 + 1e-9
        assert np.hypot(*new_vel[:2]) <= 20.0 + 1e-9 and abs(new_vel[2]) <= 15.0 + 1e-9
        pos, vel = new_pos, new_vel
        speeds.append(np.linalg.norm(vel))
    assert pos == pytest.approx(target, abs=1e-3)
    assert np.linalg.norm(vel) == pytest.approx(0.0, abs=1e-3)
    assert max(speeds) > 19.0  # it did get up to cruise speed


def test_vertical_limit_override_gives_take_off_and_landing_rates(ideal):
    pos, _, _ = ideal.advance(np.array([0.0, 0, 0]), np.zeros(3), np.array([0.0, 0, 100]), 1.0,
                              max_vertical_speed_mps=5.0)
    assert pos == pytest.approx([0, 0, 5])


def test_batched_advance_matches_one_by_one(ideal):
    rng = np.random.default_rng(0)
    pos = rng.uniform(0, 500, (4, 6, 3))
    target = pos + rng.uniform(-40, 40, (4, 6, 3))
    bp, _, be = ideal.advance(pos, np.zeros_like(pos), target, 1.0)
    for b in range(4):
        for j in range(6):
            p, _, e = ideal.advance(pos[b, j], np.zeros(3), target[b, j], 1.0)
            assert bp[b, j] == pytest.approx(p) and be[b, j] == pytest.approx(e)


@pytest.mark.parametrize("overrides", [{"battery.capacity_mah": 60.0},
                                       {"energy.climb_power": True, "kinematics.max_vertical_speed_mps": 3.0}])
def test_compiled_flight_flies_and_drains_as_the_numpy_step_bit_for_bit(overrides):
    pytest.importorskip("numba")
    from sim_bridge.world import World, load_scenario

    s = load_scenario(overrides=overrides)
    compiled, plain = World(s, n_worlds=9, seed=5), World(s, n_worlds=9, seed=5)
    plain.compiled = False
    rng = np.random.default_rng(1)
    for _ in range(300):  # moves short and long, out of bounds and back; with 60 mAh batteries run out
        target = compiled.uav_pos_m + rng.choice([-40.0, 0.0, 20.0, 500.0], size=compiled.uav_pos_m.shape)
        a, b = compiled.step(target), plain.step(target)
        for name in ("uav_pos_m", "uav_vel_mps", "uav_energy_j", "battery_j", "alive"):
            assert np.array_equal(getattr(compiled, name), getattr(plain, name)), name
        assert np.array_equal(a.energy_j, b.energy_j) and np.array_equal(a.ee_bpj, b.ee_bpj)
    if "battery.capacity_mah" in overrides:
        assert not compiled.alive.any()
