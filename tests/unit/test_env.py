"""The PettingZoo ParallelEnv and the batched interface over the world."""

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

from policies.env import BatchedFleetEnv, parallel_env
from policies.mdp import neighbourhood_connectivity
from sim_bridge.world import World


def run(env, seed, steps, action_seed=0):
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(action_seed)
    history = [np.stack(list(obs.values()))]
    rewards = []
    for _ in range(steps):
        obs, rew, *_ = env.step({a: int(rng.integers(7)) for a in env.agents})
        history.append(np.stack(list(obs.values())))
        rewards.append(list(rew.values()))
    return np.array(history), np.array(rewards)


def test_passes_pettingzoo_parallel_api_test():
    parallel_api_test(parallel_env(episode__max_steps=200), num_cycles=250)


def test_passes_pettingzoo_parallel_api_test_with_neighbour_slots_and_the_difference_reward():
    env = parallel_env(episode__max_steps=60, neighbour_slots=3, reward="fleet_ee_difference")
    assert env.observation_space("uav_0").shape == (20,)
    parallel_api_test(env, num_cycles=60)


def test_passes_pettingzoo_parallel_seed_test():
    parallel_seed_test(lambda: parallel_env(episode__max_steps=100))


def test_unwrapped_world_is_the_world():
    env = parallel_env(uav__count=4)
    env.reset(seed=0)
    assert isinstance(env.unwrapped.world, World)
    assert env.unwrapped.world.uav_pos_m.shape == (1, 4, 3)
    assert env.possible_agents == ["uav_0", "uav_1", "uav_2", "uav_3"]


def test_same_seed_gives_the_same_episode_and_another_seed_a_different_one():
    a_obs, a_rew = run(parallel_env(), seed=7, steps=60)
    b_obs, b_rew = run(parallel_env(), seed=7, steps=60)
    c_obs, _ = run(parallel_env(), seed=8, steps=60)
    assert np.array_equal(a_obs, b_obs) and np.array_equal(a_rew, b_rew)
    assert not np.array_equal(a_obs[0], c_obs[0])
    # Users differ too, not only the start positions.
    e1, e2 = parallel_env(), parallel_env()
    e1.reset(seed=7)
    e2.reset(seed=8)
    assert not np.allclose(e1.world.user_pos_m, e2.world.user_pos_m)


def test_reset_without_seed_continues_the_stream():
    env = parallel_env()
    first, _ = env.reset(seed=3)
    second, _ = env.reset()
    assert not np.array_equal(first["uav_0"], second["uav_0"])


def test_episode_is_truncated_at_max_steps():
    env = parallel_env(episode__max_steps=5)
    env.reset(seed=0)
    for _ in range(5):
        assert env.agents
        _, _, term, trunc, _ = env.step({a: 6 for a in env.agents})
    assert all(trunc.values()) and not any(term.values())
    assert env.agents == []


def test_an_agent_with_an_empty_battery_terminates_and_leaves():
    env = parallel_env(battery__capacity_mah=1.0)  # 80 J: empty within the first step
    env.reset(seed=0)
    _, _, term, trunc, _ = env.step({a: 6 for a in env.agents})
    assert all(term.values()) and not any(trunc.values())
    assert env.agents == []


def test_reward_follows_eq_10_11_from_the_worlds_numbers():
    env = BatchedFleetEnv(n_worlds=1, seed=11)
    w = env.world
    rng = np.random.default_rng(0)
    for _ in range(30):
        served_prev, energy_prev = w.link.served_count.copy(), w.uav_energy_j.copy()
        nb_prev = neighbourhood_connectivity(w.uav_pos_m, served_prev, 500.0)
        _, rew, *_ = env.step(rng.integers(0, 7, (1, 6)))
        served, energy = w.link.served_count, w.uav_energy_j
        nb = neighbourhood_connectivity(w.uav_pos_m, served, 500.0)
        expected = (np.where(nb > nb_prev, 1, -1) + (energy_prev - energy) / (energy + energy_prev)
                    + np.sign(served - served_prev))
        assert rew == pytest.approx(expected)


def test_batched_env_steps_many_worlds_and_tracks_episode_metrics():
    env = BatchedFleetEnv(n_worlds=8, seed=1, episode__max_steps=20)
    obs = env.reset(seed=1)
    assert obs.shape == (8, 6, 5) and obs.dtype == np.float32
    for _ in range(20):
        obs, rew, term, trunc, info = env.step(np.full((8, 6), 4))  # everyone climbs
        assert rew.shape == (8, 6) and term.shape == (8, 6)
    assert trunc.all()
    assert env.episode.steps == 20
    assert np.all(env.episode.ee_bpj > 0)
    assert env.world.uav_pos_m[..., 2].min() == pytest.approx(400.0)  # 210 m + 20 x 15 m, stopped at the bound
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((2, 6), dtype=int))


def test_batched_worlds_match_single_worlds_with_the_same_start():
    """World b of a batch evolves exactly like a one-world env started from the same state."""
    batched = BatchedFleetEnv(n_worlds=3, seed=5, mobility__speed_noise_std_mps=0.0,
                              mobility__direction_noise_std_rad=0.0)
    single = BatchedFleetEnv(n_worlds=1, seed=0, mobility__speed_noise_std_mps=0.0,
                             mobility__direction_noise_std_rad=0.0)
    b = 2
    sw, bw = single.world, batched.world
    sw.uav_pos_m = bw.uav_pos_m[b:b + 1].copy()
    sw.set_user_positions(bw.user_pos_m[b:b + 1])
    for attr in ("speed_mps", "direction_rad", "mean_speed_mps", "mean_direction_rad", "_speed_pull", "_dir_pull"):
        getattr(sw.mobile, attr)[...] = getattr(bw.mobile, attr)[b:b + 1]
    single._init_episode()
    batched._init_episode()
    rng = np.random.default_rng(1)
    for _ in range(25):
        acts = rng.integers(0, 7, (3, 6))
        ob, rb, *_ = batched.step(acts)
        os_, rs, *_ = single.step(acts[b:b + 1])
        assert np.array_equal(ob[b], os_[0]) and np.array_equal(rb[b], rs[0])


def _numpy_only(env):
    """The same environment with every compiled path of the world switched off (the numpy reference)."""
    import dataclasses

    w = env.world
    w.compiled, w.radio = False, dataclasses.replace(w.radio, compiled=False)
    return env


@pytest.mark.parametrize("overrides", [{}, {"uav__count": 3, "battery__capacity_mah": 80.0},
                                       {"uav__count": 17, "antenna__pattern": "omni"}])
def test_compiled_world_gives_the_numpy_worlds_episode_bit_for_bit(overrides):
    pytest.importorskip("numba")
    compiled, plain = parallel_env(**overrides), _numpy_only(parallel_env(**overrides))
    assert compiled.world.compiled and compiled.world.radio.compiled and compiled._batched._compiled_mdp
    assert not plain._batched._compiled_mdp
    acts = np.random.default_rng(7).integers(0, 7, (400, compiled.world.n_uavs))
    for env in (compiled, plain):
        env.reset(seed=21)
    for row in acts:
        step = dict(zip(compiled.possible_agents, map(int, row), strict=True))
        (o1, r1, te1, tr1, i1), (o2, r2, te2, tr2, i2) = compiled.step(step), plain.step(step)
        assert (r1, te1, tr1, i1) == (r2, te2, tr2, i2)  # rewards, ends, served users, energy per agent
        assert all(np.array_equal(o1[a], o2[a]) for a in o1)
        a, b = compiled.world.snapshot(), plain.world.snapshot()
        assert all(np.array_equal(a[k], b[k]) for k in a), [k for k in a if not np.array_equal(a[k], b[k])]
    assert compiled._batched.episode.summary() == plain._batched.episode.summary()


@pytest.mark.parametrize("overrides", [{}, {"uav__count": 4, "battery__capacity_mah": 60.0,
                                           "antenna__pattern": "omni"}])
def test_compiled_batched_env_gives_the_numpy_envs_history_bit_for_bit(overrides):
    """Many worlds at once (more than one of the radio's chunks): observations, rewards, ends, the step's metrics
    and the episode totals of the compiled world and MDP equal the numpy path's, through battery deaths."""
    pytest.importorskip("numba")
    compiled = BatchedFleetEnv(n_worlds=70, seed=4, **overrides)
    plain = BatchedFleetEnv(n_worlds=70, seed=4, **overrides)
    _numpy_only(plain)
    assert compiled._compiled_mdp and not plain._compiled_mdp
    assert np.array_equal(compiled.reset(seed=4), plain.reset(seed=4))
    acts = np.random.default_rng(3).integers(0, 7, (150, 70, compiled.n_agents))
    for row in acts:
        a, b = compiled.step(row), plain.step(row)
        for x, y in zip(a[:4], b[:4], strict=True):
            assert np.array_equal(x, y)
        for name in ("bits", "energy_j", "ee_bpj", "outage", "jain"):
            assert np.array_equal(getattr(a[4]["metrics"], name), getattr(b[4]["metrics"], name)), name
    assert compiled.episode.summary() == plain.episode.summary()
    if overrides:
        assert not compiled.world.alive.all()  # the small battery emptied: the deaths were compared too


@pytest.mark.parametrize("bad", [7, -1])
def test_an_action_outside_the_table_is_refused_naming_the_moves(bad):
    """On the compiled MDP's path as on numpy's: no step is taken, the error names the allowed actions."""
    for env in (BatchedFleetEnv(n_worlds=2, seed=0), _numpy_only(BatchedFleetEnv(n_worlds=2, seed=0))):
        pos = env.world.uav_pos_m.copy()
        acts = np.full((2, env.n_agents), 6)
        acts[1, 2] = bad
        with pytest.raises(ValueError, match=r"actions must lie in 0\.\.6 \(\+x, -x, \+y, -y, \+z, -z, hover\)"):
            env.step(acts)
        assert np.array_equal(env.world.uav_pos_m, pos) and env.steps == 0
