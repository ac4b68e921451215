import dataclasses

import numpy as np
import pytest

from policies.baselines import WORLD_BASELINES, KMeansPolicy, RandomPolicy
from policies.baselines.kmeans import assign_min_distance, kmeans_centres, search_altitudes
from policies.env import BatchedFleetEnv
from policies.evaluation.engine import policy_step
from policies.evaluation.evaluate import main as uav_eval


def _run(policy, n_uavs=4, worlds=6, steps=250, seed=11):
    env = BatchedFleetEnv(n_worlds=worlds, seed=seed, uav__count=n_uavs, episode={"max_steps": steps})
    obs = env.reset(seed)
    for _ in range(steps):
        obs = policy_step(env, policy, obs)[0]
    return env.episode


def test_kmeans_covers_more_users_than_random_on_a_fixed_seed():
    km, rnd = _run(KMeansPolicy(seed=1)), _run(RandomPolicy(seed=1))
    assert km.outage.mean() < rnd.outage.mean() - 0.1
    assert km.ee_bpj.mean() > 1.3 * rnd.ee_bpj.mean()


def test_kmeans_finds_well_separated_clusters():
    rng = np.random.default_rng(0)
    truth = np.array([[100.0, 100.0], [900.0, 100.0], [500.0, 900.0]])
    points = (truth[rng.integers(0, 3, 300)] + rng.normal(0, 10, (300, 2)))[None]
    centres = kmeans_centres(points, 3, np.random.default_rng(1))[0]
    nearest = np.sqrt(((centres[:, None] - truth[None]) ** 2).sum(-1)).min(axis=0)
    assert (nearest < 5.0).all()


def test_assignment_is_a_permutation_of_least_total_distance_on_a_simple_case():
    uav = np.array([[[0.0, 0.0], [10.0, 0.0]]])
    centres = np.array([[[11.0, 0.0], [1.0, 0.0]]])
    assert assign_min_distance(uav, centres).tolist() == [[1, 0]]
    order = assign_min_distance(np.random.default_rng(2).uniform(0, 1000, (5, 6, 2)),
                                np.random.default_rng(3).uniform(0, 1000, (5, 6, 2)))
    assert (np.sort(order, axis=1) == np.arange(6)).all()


def test_kmeans_flies_to_its_plan_and_hovers_within_half_a_step():
    env = BatchedFleetEnv(n_worlds=2, seed=4, uav__count=3, episode={"max_steps": 80})
    policy = KMeansPolicy(seed=0, replan_every_steps=1000).bind(env)
    obs = env.reset(4)
    for _ in range(80):
        obs, *_ = env.step(policy.act(obs))
    err = np.abs(env.world.uav_pos_m - policy.targets_m)
    assert (err[..., :2] <= 10.0 + 1e-6).all() and (err[..., 2] <= 7.5 + 1e-6).all()
    assert (policy.act(obs) == 6).all()  # there: hover


def test_kmeans_without_the_world_says_how_to_give_it():
    assert WORLD_BASELINES["kmeans"] is KMeansPolicy
    with pytest.raises(TypeError, match="bind"):
        KMeansPolicy().act(np.zeros((1, 2, 5)))
    with pytest.raises(ValueError, match="replan_every_steps"):
        KMeansPolicy(replan_every_steps=0)


def test_uav_eval_runs_kmeans(capsys):
    assert uav_eval(["--policy", "kmeans", "--uavs", "2", "--episodes", "2", "--steps", "20", "--no-progress"]) == 0
    assert "kmeans" in capsys.readouterr().out


def _search_by_full_links(world, xy_m, heights_m):
    """The altitude search as first written: the world's whole link for every trial (the reference)."""
    b, n, _ = xy_m.shape
    pos = np.empty((b, n, 3))
    pos[..., :2] = xy_m
    total = lambda p: world.radio.link(p, world.user_xy_m, world.alive).rate_bps.sum(axis=1)  # noqa: E731
    best_rate, best_h = np.full(b, -1.0), np.full(b, heights_m[0])
    for h in heights_m:
        pos[..., 2] = h
        rate = total(pos)
        best_rate, best_h = np.where(rate > best_rate, rate, best_rate), np.where(rate > best_rate, h, best_h)
    alt = np.repeat(best_h[:, None], n, axis=1)
    for j in range(n):
        pos[..., 2] = alt
        for h in heights_m:
            pos[:, j, 2] = h
            rate = total(pos)
            best_rate, alt[:, j] = np.where(rate > best_rate, rate, best_rate), np.where(rate > best_rate, h, alt[:, j])
        pos[:, j, 2] = alt[:, j]
    return alt


@pytest.mark.parametrize("n_uavs, antenna", [(1, {}), (4, {}), (12, {}), (17, {}), (5, {"pattern": "omni"}),
                                             (6, {"side_lobe_gain_db": -20.0})])
def test_altitude_search_picks_what_the_full_link_search_picks(n_uavs, antenna):
    env = BatchedFleetEnv(n_worlds=12, seed=n_uavs, uav__count=n_uavs, antenna=antenna)
    w = env.world
    w.alive[::3, 0] = False  # a spent UAV transmits nothing
    xy = np.random.default_rng(n_uavs).uniform(0, 1000, (12, n_uavs, 2))
    heights = np.arange(210.0, 400.0 + 1e-9, 10.0)
    reference = _search_by_full_links(w, xy, heights)
    for radio in (w.radio, dataclasses.replace(w.radio, compiled=False)):  # compiled (with numba) and numpy
        assert np.array_equal(search_altitudes(radio, w._user_feat, w.alive, xy, heights), reference)


def _lloyd_by_one_hot(points_m, k, rng, iterations=10):
    """k-means as first written (one-hot products), the reference for the bincount sums."""
    b, u, _ = points_m.shape
    centres = kmeans_centres(points_m, k, rng, iterations=0)
    for _ in range(iterations):
        dist = np.sum(np.square(points_m[:, :, None, :] - centres[:, None, :, :]), axis=-1)
        onehot = dist.argmin(axis=2)[..., None] == np.arange(k)
        counts = onehot.sum(axis=1)
        sums = np.einsum("buk,bud->bkd", onehot.astype(float), points_m)
        centres = np.where(counts[..., None] > 0, sums / np.maximum(counts, 1)[..., None], centres)
    return centres


@pytest.mark.parametrize("worlds, users, k", [(3, 400, 1), (20, 400, 6), (4, 30, 17)])
def test_kmeans_centres_are_the_one_hot_lloyd_steps_bit_for_bit(worlds, users, k):
    points = np.random.default_rng(k).uniform(0, 1000, (worlds, users, 2))
    points[:, :5] = points[:, :1]  # coincident users: ties and empty clusters
    assert np.array_equal(kmeans_centres(points, k, np.random.default_rng(1)),
                          _lloyd_by_one_hot(points, k, np.random.default_rng(1)))
