"""Training recipes: selected by name and recorded in the checkpoint; the difference reward on hand-made cases
and against the world's own radio; a short run of the project's recipe beats its untrained network."""

import json
from pathlib import Path

import numpy as np
import pytest

from policies.baselines import make_baseline
from policies.checkpoint import NumpyPolicy, load_policy
from policies.env import BatchedFleetEnv
from policies.evaluation.evaluate import evaluate
from policies.rewards import fleet_ee_difference
from policies.training.learner import StackedDDQN
from policies.training.recipes import RECIPES, recipe_config
from policies.training.train import main
from sim_bridge.world import World, load_scenario

HOVER_J = 168.48  # J, a hover step of the default propulsion model (SPEC.md: P(0) = 168.48 W)
SMALL = ["--uavs", "2", "--set", "users.static_count=60", "--set", "users.mobile_count=20", "--config",
         "batch_size=16", "--config", "replay_capacity=2000", "--config", "validation_worlds=2", "--no-progress"]


def test_the_letter_recipe_is_the_default_and_each_recipe_is_recorded_in_the_checkpoint(tmp_path):
    assert main([*SMALL, "--episodes", "1", "--steps", "20", "--out", str(tmp_path / "a")]) == 0
    letter = load_policy(tmp_path / "a" / "policy.safetensors").metadata
    assert (letter["recipe"], letter["reward"], letter["train_config"]["n_worlds"]) == ("letter", "letter", 1)
    assert main([*SMALL, "--recipe", "difference", "--episodes", "2", "--steps", "20", "--config", "n_worlds=3",
                 "--out", str(tmp_path / "d")]) == 0
    meta = load_policy(tmp_path / "d" / "policy.safetensors").metadata
    assert (meta["recipe"], meta["reward"], meta["setup"]) == ("difference", "fleet_ee_difference", "letter")
    assert meta["budget"]["worlds_per_step"] == 3 and meta["budget"]["transitions_per_agent"] == 2 * 20 * 3
    sel = meta["selection"]
    assert sel["validation_seed"] == meta["train_config"]["validation_seed"] and sel["validation_worlds"] == 2
    assert [s[0] for s in sel["snapshots"]] == [1, 2]
    assert sel["chosen_episode"] in (1, 2)
    assert sel["validation_ee_bpj"] == max(s[1] for s in sel["snapshots"]) or \
        sel["validation_ee_bpj"] == pytest.approx(max(s[1] for s in sel["snapshots"]), abs=0.1)
    # the .json beside the file says the same, and the last network is kept beside the chosen one
    assert json.loads((tmp_path / "d" / "policy.json").read_text())["recipe"] == "difference"
    assert load_policy(tmp_path / "d" / "policy_last.safetensors").metadata["selection"]["rule"].startswith("the last")


def test_an_unknown_recipe_or_reward_is_refused_by_name(capsys):
    with pytest.raises(ValueError, match="unknown recipe 'mine'; choose from letter, difference, neighbours, batched"):
        recipe_config("mine")
    with pytest.raises(SystemExit):
        main(["--recipe", "mine", "--out", "unused"])
    assert "invalid choice: 'mine'" in capsys.readouterr().err
    with pytest.raises(ValueError, match="reward='ee'"):
        recipe_config("letter", reward="ee")
    assert set(RECIPES) == {"letter", "difference", "neighbours", "batched"}
    assert recipe_config("neighbours").to_dict() == {**recipe_config("difference").to_dict(), "reward": "letter",
                                                     "recipe": "neighbours"}
    # batched is the letter's recipe with 16 worlds per step for 16 episodes and a snapshot every episode
    assert recipe_config("batched").to_dict() == {**recipe_config("letter").to_dict(), "recipe": "batched",
                                                  "n_worlds": 16, "episodes": 16, "validate_every": 1}


def two_uav_world(scenario, pos_m, users_m):
    sc = scenario.with_overrides({"uav.count": len(pos_m), "users.static_count": len(users_m),
                                  "users.mobile_count": 0})
    w = World(sc, n_worlds=1, seed=0)
    w.uav_pos_m[:] = np.array(pos_m, dtype=float)[None]
    w.set_user_positions(np.array(users_m, dtype=float))
    return w


def difference(w, energy_j=None):
    energy = np.full((1, w.n_uavs), HOVER_J) if energy_j is None else np.array([energy_j], dtype=float)
    return fleet_ee_difference(w.radio, w.uav_pos_m, w.user_xy_m, w.alive, energy, 1.0)[0], energy[0]


def test_a_uav_that_serves_nobody_earns_minus_what_its_energy_costs_the_fleets_ee(scenario):
    # UAV 0 above 10 users, UAV 1 far away above nobody (its cone reaches none of them: no service, no interference)
    w = two_uav_world(scenario, [[200, 200, 300], [800, 800, 300]], [[200 + 5 * i, 200] for i in range(10)])
    d, e = difference(w)
    bits = w.link.rate_bps.sum()
    assert w.link.served_count[0].tolist() == [10, 0]
    assert d[1] == pytest.approx(bits / e.sum() - bits / e[0], rel=1e-4)  # G - G without 1 (bits unchanged)
    assert d[1] < 0
    assert d[0] == pytest.approx(bits / e.sum(), rel=1e-4)  # without 0 nobody is served: G without 0 is 0


def test_a_uav_that_interferes_with_anothers_users_is_worth_less_than_one_that_does_not(scenario):
    users = [[500 + 5 * i, 500] for i in range(10)]
    apart = two_uav_world(scenario, [[500, 500, 300], [850, 850, 300]], users)
    close = two_uav_world(scenario, [[500, 500, 300], [560, 500, 300]], users)  # inside the same cone
    assert difference(close)[0][1] < difference(apart)[0][1]


def test_the_difference_reward_equals_the_fleet_ee_with_and_without_each_uav_from_the_worlds_radio(scenario):
    w = World(scenario.with_overrides({"uav.count": 4}), n_worlds=3, seed=1)
    w.uav_pos_m[..., 2] = [[260, 300, 340, 380]]
    w.refresh_link()
    energy = np.array([[170.0, 180.0, 400.0, 168.5]] * 3)
    d = fleet_ee_difference(w.radio, w.uav_pos_m, w.user_xy_m, w.alive, energy, 1.0)
    g = w.link.rate_bps.sum(-1) / energy.sum(-1)
    for j in range(4):
        active = w.alive.copy()
        active[:, j] = False
        without = w.radio.link(w.uav_pos_m, w.user_xy_m, active).rate_bps.sum(-1) / (energy.sum(-1) - energy[:, j])
        assert d[:, j] == pytest.approx(g - without, rel=1e-3, abs=2e3)  # float32 rates, bit/J
    assert np.abs(d).max() > 1e5  # not trivially zero


def test_the_environment_pays_the_difference_reward_scaled_and_nothing_to_an_empty_battery(scenario):
    env = BatchedFleetEnv(scenario, n_worlds=2, seed=3, reward="fleet_ee_difference", reward_scale_bpj=1e6,
                          uav__count=3)
    _, rew, *_ = env.step(np.full((2, 3), 6))
    w = env.world
    expected = fleet_ee_difference(w.radio, w.uav_pos_m, w.user_xy_m, w.alive, w.uav_energy_j, 1.0) / 1e6
    assert rew == pytest.approx(expected)
    with pytest.raises(ValueError, match="reward must be 'letter' or 'fleet_ee_difference', got 'ee'"):
        BatchedFleetEnv(scenario, reward="ee")


# Episodes of each recipe's short run below. The difference reward's greedy snapshots first fall below its untrained
# network and pass it from episode 4-5 on: after 4 episodes its best was 3.1-5.4 Mbit/J over seeds 0-5 (random: 4.6),
# after 8 it was 6.9-9.7 over seeds 0-9 (~9 s). The other recipes learn in the first episode: 4 are enough.
SHORT_RUN_EPISODES = {"difference": 8, "neighbours": 4, "batched": 4, "letter": 4}


@pytest.mark.parametrize("recipe", ["difference", "neighbours", "batched", "letter"])
def test_a_short_run_of_each_recipe_beats_its_untrained_network_on_the_validation_worlds(tmp_path, recipe):
    # 2 UAVs, 4 (difference: 8) episodes of 300 steps in 8 worlds: 1,200 (2,400) learning steps of batch 64, a few
    # seconds on one core. Torch's float results differ between CPUs and so does the run's path (the untrained
    # network does not): the margins below are over seeds 0-9 (0-5), each a different path, not one machine's.
    episodes = SHORT_RUN_EPISODES[recipe]
    out = tmp_path / "run"
    assert main(["--uavs", "2", "--recipe", recipe, "--episodes", str(episodes), "--steps", "300", "--seed", "1",
                 "--config", "validate_every=1",
                 "--config", "n_worlds=8", "--config", "batch_size=64", "--config", "replay_capacity=20000",
                 "--config", "validation_worlds=4", "--threads", "1", "--no-progress", "--out", str(out)]) == 0
    policy = load_policy(out / "policy.safetensors")
    scenario = load_scenario(policy.metadata["scenario"])
    config = recipe_config(recipe, seed=1)
    seed = config.validation_seed
    untrained = NumpyPolicy(StackedDDQN(2, policy.spec.obs_dim, 7, config).online.numpy_layers(), policy.metadata)
    # The reference is the best policy that learns nothing: the run's own untrained network (a run whose update does
    # nothing ships exactly it), random or hover moves. Seed 1's untrained network happens to be a good fixed policy
    # for difference and neighbours (5.1 Mbit/J; 1.7-6.4 over seeds 0-5); random is 4.6, hover 4.7.
    reference = {name: evaluate(p, scenario, episodes=4, seed=seed)["ee_bpj"]
                 for name, p in (("untrained", untrained), ("random", make_baseline("random", seed=seed)),
                                 ("hover", make_baseline("hover")))}
    # Learning is judged on the second half's snapshots: an early one can be a lucky fixed policy. With the reward's
    # sign flipped the difference recipe's first greedy snapshots are "always climb" (10.0 Mbit/J, more than any of
    # these short runs reach), then fall to 3.6-4.9 by the second half. The best of the second half was at least
    # 1.35x seed 1's reference over seeds 0-9 (difference; the others at least 1.6x over seeds 0-5), under 1.0x
    # with the reward flipped, exactly 1.0x with learning_rate=0: 1.2 leaves room both ways.
    sel = policy.metadata["selection"]
    late = max(ee for episode, ee in sel["snapshots"] if episode > episodes / 2)
    assert late > 1.2 * max(reference.values()), (reference, sel["snapshots"])
    # the shipped file is the chosen snapshot, the best of all: evaluated again on the same worlds it gives its EE
    assert sel["validation_ee_bpj"] == pytest.approx(max(ee for _, ee in sel["snapshots"]), abs=0.1)
    again = evaluate(policy, scenario, episodes=4, seed=seed)["ee_bpj"]
    assert again == pytest.approx(sel["validation_ee_bpj"], rel=1e-9)


SHIPPED = sorted((Path(__file__).resolve().parents[2] / "policies" / "checkpoints").glob("mad_ddqn*.safetensors"))


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_every_shipped_policy_loads_names_its_recipe_and_beats_random_on_a_fixed_seed(path):
    n = int(path.stem.rsplit("_n", 1)[-1])
    policy = load_policy(path, n_agents=n)
    meta = policy.metadata
    assert meta["recipe"] in RECIPES and "selection" in meta and "budget" in meta and "seed" in meta
    if path.stem.startswith("mad_ddqn_letter_"):
        assert meta["recipe"] == "letter"
    assert meta["setup"] == ("authors" if "_authors_" in path.stem else "letter")
    scenario = load_scenario(None, {"uav.count": n}, setup=meta["setup"])  # judged in the set-up it was made for
    ours = evaluate(policy, scenario, episodes=8, steps=600, seed=4242)
    rnd = evaluate(make_baseline("random", seed=4242), scenario, episodes=8, steps=600, seed=4242)
    assert ours["ee_bpj"] > rnd["ee_bpj"]


def test_uav_eval_finds_both_recipes_shipped_policies(capsys):
    from policies.evaluation.evaluate import main as uav_eval

    assert uav_eval(["--policy", "mad-ddqn-letter", "--uavs", "2", "--episodes", "1", "--steps", "3"]) == 0
    assert uav_eval(["--policy", "mad-ddqn", "--uavs", "6", "--episodes", "1", "--steps", "3"]) == 0
    assert uav_eval(["--setup", "authors", "--policy", "mad-ddqn-letter", "--uavs", "4", "--episodes", "1",
                     "--steps", "3"]) == 0  # the letter recipe trained in the authors' set-up
    assert uav_eval(["--policy", "mad-ddqn-letter", "--uavs", "3", "--episodes", "1", "--steps", "3"]) == 2
    err = capsys.readouterr().err
    assert "no shipped mad_ddqn_letter policy for 3 UAVs; shipped fleet sizes: [2, 4, 6, 8" in err


def test_the_energy_level_term_charges_a_step_by_its_energy_above_a_hover_step(scenario):
    plain = BatchedFleetEnv(scenario, n_worlds=2, seed=3)
    weighted = BatchedFleetEnv(scenario, n_worlds=2, seed=3, energy_level_weight=2.0)
    moves = np.zeros((2, scenario.uav.count), dtype=int)
    moves[:, 0] = 6  # UAV 0 hovers, the others fly +x
    plain.reset(3), weighted.reset(3)
    _, r_plain, *_ = plain.step(moves)
    _, r_weighted, *_ = weighted.step(moves)
    energy, hover_j = weighted.world.uav_energy_j, weighted.world.propulsion.hover_power_w * 1.0
    assert energy[:, 0] == pytest.approx(HOVER_J, rel=1e-4) and (energy[:, 1:] > HOVER_J).all()
    assert r_weighted == pytest.approx(r_plain - 2.0 * (energy - hover_j) / hover_j, abs=1e-6)
    assert r_weighted[:, 0] == pytest.approx(r_plain[:, 0], abs=1e-3)  # a hover step costs nothing extra
