import numpy as np
import pytest

from policies.baselines import WORLD_BASELINES, KMeansPolicy, RandomPolicy
from policies.baselines.kmeans import assign_min_distance, kmeans_centres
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
