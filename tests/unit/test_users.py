"""Static hotspots and Gauss-Markov mobile users."""

import math

import numpy as np
import pytest

from sim_bridge.world import World, load_scenario
from sim_bridge.world.users import GaussMarkovUsers, box_muller, place_static_users


def test_gauss_markov_speeds_stay_in_0_15_and_users_stay_in_the_area(scenario):
    rng = np.random.default_rng(0)
    users = GaussMarkovUsers(scenario, rng, n_worlds=50)
    lo, hi = np.inf, -np.inf
    for _ in range(1500):
        users.step(1.0, rng)
        assert users.speed_mps.min() >= 0.0 and users.speed_mps.max() <= 15.0
        assert users.xy_m.min() >= 0.0 and users.xy_m[0].max() <= 1000.0 and users.xy_m[1].max() <= 1000.0
        lo, hi = min(lo, users.speed_mps.min()), max(hi, users.speed_mps.max())
    assert lo == 0.0 and hi == 15.0  # the clip is reached at both ends, so the test exercises it


def test_mobile_users_move_and_static_users_do_not(scenario):
    world = World(scenario, seed=4)
    before = world.user_pos_m.copy()
    for _ in range(10):
        world.step(world.uav_pos_m)
    moved = np.linalg.norm(world.user_pos_m - before, axis=-1)[0]
    assert np.all(moved[:200] == 0.0)
    assert np.mean(moved[200:] > 0) > 0.9


def test_speed_is_a_gauss_markov_process_around_each_users_mean():
    s = load_scenario(overrides={"mobility.alpha": 0.75})
    rng = np.random.default_rng(1)
    users = GaussMarkovUsers(s, rng, n_worlds=200)
    speeds = []
    for _ in range(400):
        users.step(1.0, rng)
        speeds.append(users.speed_mps.copy())
    speeds = np.array(speeds[50:])
    # Lag-1 autocorrelation of (speed - mean) is alpha (clipping at 0 and 15 lowers it a little).
    dev = speeds - speeds.mean(axis=0)
    rho = (dev[1:] * dev[:-1]).mean() / (dev * dev).mean()
    assert rho == pytest.approx(0.75, abs=0.05)
    # The long-run mean speed of a user follows its own mean speed.
    inner = (users.mean_speed_mps > 3) & (users.mean_speed_mps < 12)
    error = speeds.mean(axis=0)[inner] - users.mean_speed_mps[inner]
    assert abs(error.mean()) < 0.05 and np.sqrt(np.mean(error**2)) < 0.35  # sampling error alone is about 0.2


def test_with_memory_one_and_no_noise_a_user_flies_straight_and_reflects_off_the_edge():
    s = load_scenario(overrides={"mobility.alpha": 1.0})
    rng = np.random.default_rng(2)
    users = GaussMarkovUsers(s, rng, n_worlds=1)
    users.xy_m[:, 0, 0] = [990.0, 500.0]
    users.speed_mps[0, 0] = users.mean_speed_mps[0, 0] = 10.0
    users.direction_rad[0, 0] = users.mean_direction_rad[0, 0] = 0.0  # heading north, 10 m from the edge
    users._dir_pull[0, 0] = 0.0
    users.step(1.0, rng)
    assert users.xy_m[:, 0, 0] == pytest.approx([1000.0, 500.0])
    users.step(1.0, rng)
    assert users.xy_m[:, 0, 0] == pytest.approx([990.0, 500.0], abs=1e-3)  # bounced back
    assert math.cos(users.direction_rad[0, 0]) == pytest.approx(-1.0)
    assert math.cos(users.mean_direction_rad[0, 0]) == pytest.approx(-1.0)  # the mean heading is mirrored too


def test_static_users_cluster_in_hotspots(scenario):
    rng = np.random.default_rng(3)
    xy = place_static_users(scenario, rng, n_worlds=20)
    assert xy.shape == (20, 2, 200)
    assert xy.min() >= 0 and xy.max() <= 1000
    # 80 % of the users sit in 4 clusters of sigma 60 m: the nearest neighbour is much closer than uniform.
    d = np.linalg.norm(xy[0, :, :, None] - xy[0, :, None, :], axis=0)
    np.fill_diagonal(d, np.inf)
    assert np.median(d.min(axis=1)) < 20.0  # uniform placement of 200 users would give about 35 m


def test_box_muller_gives_independent_standard_normals():
    a, b = box_muller(np.random.default_rng(4).random((2, 200_000), dtype=np.float32))
    for z in (a, b):
        assert z.mean() == pytest.approx(0.0, abs=0.01) and z.std() == pytest.approx(1.0, abs=0.01)
        assert np.mean(np.abs(z) < 1.96) == pytest.approx(0.95, abs=0.005)
    assert np.corrcoef(a, b)[0, 1] == pytest.approx(0.0, abs=0.01)


def test_a_world_of_static_users_only_steps():
    """The authors' set-up: no mobile users at all (a crash once: reflection reduced an empty array)."""
    from sim_bridge.world import World

    world = World(load_scenario(None, {"users.mobile_count": 0, "uav.count": 2}), n_worlds=3, seed=0)
    before = world.user_pos_m.copy()
    world.step(world.uav_pos_m)
    assert np.array_equal(world.user_pos_m, before) and world.steps == 1
