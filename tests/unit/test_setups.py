"""The two set-ups of SPEC.md, one option each: the authors' world really keeps its map, its starts and its users
still; its reward and learner values reach the environment and the checkpoint; the letter's set-up is unchanged."""

import numpy as np
import pytest

from policies.checkpoint import load_policy
from policies.env import BatchedFleetEnv
from policies.training.config import TrainConfig
from policies.training.recipes import recipe_config
from policies.training.train import main
from sim_bridge.world import World, load_scenario
from sim_bridge.world.scenario import ScenarioError

SMALL = ["--uavs", "3", "--set", "users.static_count=60", "--set", "users.mobile_count=20", "--config",
         "batch_size=16", "--config", "replay_capacity=2000", "--config", "validation_worlds=2", "--no-progress"]


def _layout(world: World) -> tuple[np.ndarray, np.ndarray]:
    return world.uav_pos_m.copy(), world.user_pos_m


def test_the_authors_set_up_keeps_one_map_one_set_of_starts_and_still_users_in_every_episode_and_world():
    scenario = load_scenario(None, {"uav.count": 4}, setup="authors")
    world = World(scenario, n_worlds=3, seed=1)
    starts, users = _layout(world)
    assert np.array_equal(starts[0], starts[1]) and np.array_equal(users[0], users[2])  # same in every world
    for _ in range(5):
        world.step(world.uav_pos_m + [20.0, 0.0, 0.0])
    assert np.array_equal(world.user_pos_m, users)  # nobody moved, mobile users included
    world.reset(seed=2)  # another episode: the same map and starts
    again_starts, again_users = _layout(world)
    assert np.array_equal(again_starts, starts) and np.array_equal(again_users, users)
    # The letter's set-up draws both anew per episode and per world, and its mobile users move.
    letter = World(load_scenario(None, {"uav.count": 4}), n_worlds=3, seed=1)
    l_starts, l_users = _layout(letter)
    assert not np.array_equal(l_starts[0], l_starts[1]) and not np.array_equal(l_users[0], l_users[1])
    letter.step(letter.uav_pos_m)
    assert not np.array_equal(letter.user_pos_m, l_users)
    letter.reset(seed=2)
    assert not np.array_equal(letter.uav_pos_m, l_starts)
    # Another layout seed is another map.
    other = World(load_scenario(None, {"uav.count": 4, "episode.layout_seed": 7}, setup="authors"), seed=1)
    assert not np.array_equal(other.user_pos_m[0], users[0])


def test_the_authors_set_up_carries_its_reward_and_learner_values_and_the_letter_set_up_changes_nothing():
    authors = load_scenario(None, setup="authors")
    assert (authors.agent.coop_tie, authors.agent.neighbourhood_nearest) == (0.0, 3)
    assert authors.episode.layout == "fixed" and authors.mobility.speed_max_mps == 0.0
    assert load_scenario(None, setup="letter") == load_scenario(None)
    env = BatchedFleetEnv(authors.with_overrides({"uav.count": 5}))
    assert (env.spec.coop_tie, env.spec.neighbourhood_nearest, env.spec.version) == (0.0, 3, 3)
    config = recipe_config("letter", setup="authors")
    assert (config.setup, config.target_update_every, config.rmsprop_eps, config.epsilon_schedule) == \
        ("authors", 1000, 0.01, "per_episode")
    assert recipe_config("letter") == TrainConfig()
    # --config still wins over the set-up's values
    assert recipe_config("letter", setup="authors", target_update_every=7).target_update_every == 7
    with pytest.raises(ScenarioError, match="unknown set-up 'mine'; allowed: letter, authors"):
        load_scenario(None, setup="mine")
    with pytest.raises(ValueError, match="unknown set-up 'mine'; choose from letter, authors"):
        recipe_config("letter", setup="mine")


def test_per_episode_epsilon_falls_once_per_episode_by_one_over_episodes_plus_one_down_to_its_end():
    c = TrainConfig(epsilon_schedule="per_episode", episodes=250)
    steps = 1500
    decay = c.epsilon_decay_steps(250 * steps, steps)
    assert c.epsilon(0, decay, steps) == 1.0 and c.epsilon(steps - 1, decay, steps) == 1.0  # all of episode 0
    assert c.epsilon(steps, decay, steps) == pytest.approx(1 - 1 / 251)
    assert c.epsilon(100 * steps + 7, decay, steps) == pytest.approx(1 - 100 / 251)
    assert c.epsilon(249 * steps, decay, steps) == 0.01  # 1 - 249/251 = 0.008: held at epsilon_end
    linear = TrainConfig()
    assert linear.epsilon(steps, linear.epsilon_decay_steps(250 * steps, steps), steps) < 1 - 1 / 251


def test_uav_train_with_the_authors_set_up_records_it_in_the_checkpoint(tmp_path, capsys):
    out = tmp_path / "authors"
    assert main([*SMALL, "--setup", "authors", "--episodes", "2", "--steps", "30", "--out", str(out)]) == 0
    meta = load_policy(out / "policy.safetensors").metadata
    assert meta["setup"] == "authors" and meta["train_config"]["setup"] == "authors"
    assert meta["train_config"]["target_update_every"] == 1000 and meta["train_config"]["rmsprop_eps"] == 0.01
    assert meta["scenario"]["episode"]["layout"] == "fixed" and meta["scenario"]["mobility"]["speed_max_mps"] == 0
    assert (meta["agent_spec"]["coop_tie"], meta["agent_spec"]["neighbourhood_nearest"]) == (0.0, 3)
    rows = (out / "metrics.csv").read_text().splitlines()
    eps = [float(r.split(",")[3]) for r in rows[1:]]
    assert eps == pytest.approx([1.0, 1 - 1 / 3])  # epsilon of each episode's last step: once per episode
    # Resuming the same folder under the other set-up is refused rather than mixed in.
    assert main([*SMALL, "--episodes", "3", "--steps", "30", "--out", str(out)]) == 2
    assert "another scenario or configuration" in capsys.readouterr().err
