"""Zeng's rotary-wing propulsion model with the corrected sign, the climb term and the battery."""

import numpy as np
import pytest

from sim_bridge.world import PropulsionModel, World, load_scenario


@pytest.fixture
def model(scenario):
    return PropulsionModel.from_scenario(scenario)


def test_hover_power_is_p0_plus_pi(model):
    assert model.power_w(0.0) == pytest.approx(168.48, abs=0.02)


def test_power_minimum_is_126_w_near_10_2_mps(model):
    speed = np.linspace(0.0, 30.0, 30001)
    power = model.power_w(speed)
    assert speed[power.argmin()] == pytest.approx(10.2, abs=0.1)
    assert power.min() == pytest.approx(126.0, abs=0.1)


def test_power_at_20_mps(model):
    assert model.power_w(20.0) == pytest.approx(178.3, abs=0.1)


def test_induced_power_falls_with_speed_as_in_zeng_not_the_letters_typo(scenario):
    # Only the induced term: with the letter's "+" it would grow with speed.
    e = scenario.with_overrides({"energy.blade_profile_power_w": 0.0, "energy.fuselage_drag_ratio": 0.0})
    induced = PropulsionModel.from_scenario(e).power_w(np.array([0.0, 5.0, 10.0, 20.0]))
    assert induced[0] == pytest.approx(88.63)
    assert np.all(np.diff(induced) < 0)
    # Zeng eq. 12 at V = 10 m/s, v0 = 4.03 m/s, by hand: 88.63 * sqrt(sqrt(1 + V^4/(4 v0^4)) - V^2/(2 v0^2)).
    q = 10.0**2 / (2 * 4.03**2)
    assert induced[2] == pytest.approx(88.63 * np.sqrt(np.sqrt(1 + q * q) - q), rel=1e-9)


def test_climbing_adds_weight_times_climb_rate_and_descending_adds_nothing(model):
    assert model.power_w(0.0, 5.0) - model.power_w(0.0) == pytest.approx(20.0 * 5.0)
    assert model.power_w(0.0, -5.0) == pytest.approx(model.power_w(0.0))


def test_climb_term_can_be_switched_off_to_match_the_letter(scenario):
    off = PropulsionModel.from_scenario(scenario.with_overrides({"energy.climb_power": False}))
    assert off.power_w(0.0, 15.0) == pytest.approx(off.power_w(0.0))


def test_battery_holds_355_wh(scenario):
    assert scenario.battery.capacity_j == pytest.approx(1.279e6, rel=1e-3)


def test_world_charges_hover_energy_for_a_hovering_step_and_drains_the_battery(scenario):
    world = World(scenario, seed=3)
    world.step(world.uav_pos_m)
    assert world.uav_energy_j == pytest.approx(np.full((1, 6), 168.49), abs=1e-6)
    assert world.battery_j == pytest.approx(scenario.battery.capacity_j - world.uav_energy_j)


def test_world_charges_p20_for_a_20_m_move_in_one_second(scenario):
    world = World(scenario, seed=3)
    target = world.uav_pos_m.copy()
    target[..., 0] = np.where(target[..., 0] < 500, target[..., 0] + 20, target[..., 0] - 20)
    world.step(target)
    assert world.uav_energy_j == pytest.approx(np.full((1, 6), 178.300), abs=1e-2)


def test_empty_battery_ends_the_flight():
    tiny = load_scenario(overrides={"battery.capacity_mah": 1.0})  # 79.9 J: gone within the first step
    world = World(tiny, seed=1)
    world.step(world.uav_pos_m)
    assert not world.alive.any()
    assert world.battery_j == pytest.approx(0.0)
    before = world.uav_pos_m.copy()
    world.step(world.uav_pos_m + np.array([20.0, 0.0, 0.0]))
    assert np.array_equal(world.uav_pos_m, before)  # a dead UAV neither moves,
    assert not world.uav_energy_j.any()  # spends,
    assert not world.link.served_count.any()  # nor serves
