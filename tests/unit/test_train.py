"""uav-train over real, small training runs: resume, stopping by signal, episode length, terminal transitions, seeds."""

import csv
import itertools
import os
import signal

import numpy as np
import pytest
import torch

from policies.checkpoint import load_policy
from policies.seeding import STREAMS, derive_seed
from policies.training.config import TrainConfig
from policies.training.learner import StackedDDQN
from policies.training.train import STATE_FILE, Trainer, main
from sim_bridge.world import load_scenario

BATCH = 16
# A small world and a small batch: each run below trains a few dozen steps in well under a second.
SMALL = ["--uavs", "2", "--set", "users.static_count=60", "--set", "users.mobile_count=20", "--config",
         f"batch_size={BATCH}", "--config", "replay_capacity=2000", "--no-progress"]


def train(out, episodes, *extra):
    return main([*SMALL, "--episodes", str(episodes), "--out", str(out), *extra])


def logged_epsilons(out):
    with (out / "metrics.csv").open() as fh:
        return [float(row["epsilon"]) for row in csv.DictReader(fh)]


def test_resuming_with_more_episodes_continues_the_epsilon_schedule_instead_of_raising_it(tmp_path):
    out = tmp_path / "run"
    # Epsilon falls over all 2 x 30 steps planned at the first start.
    assert train(out, 2, "--steps", "30", "--config", "epsilon_decay_fraction=1.0") == 0
    assert train(out, 4, "--steps", "30", "--config", "epsilon_decay_fraction=1.0") == 0  # resume, train longer
    eps = logged_epsilons(out)  # each episode's last step
    assert len(eps) == 4
    assert all(later <= earlier for earlier, later in itertools.pairwise(eps)), eps
    assert eps[1] == pytest.approx(1.0 - 0.99 * 59 / 60)
    assert eps[2:] == [pytest.approx(0.01)] * 2
    budget = load_policy(out / "policy.safetensors").metadata["budget"]
    assert budget["epsilon_decay_steps"] == 60 and budget["episodes_run"] == 4


def test_sigterm_inside_a_learning_step_finishes_that_step_then_saves_a_whole_state_that_resumes(
        tmp_path, monkeypatch):
    out = tmp_path / "run"
    signalled_at = 7  # a real SIGTERM arrives in the middle of the 7th learning step, before its RMSprop update
    real_rmsprop, calls = StackedDDQN._rmsprop, []

    def rmsprop_with_a_signal_inside(self, grads):
        calls.append(None)
        if len(calls) == signalled_at:
            os.kill(os.getpid(), signal.SIGTERM)
        real_rmsprop(self, grads)

    monkeypatch.setattr(StackedDDQN, "_rmsprop", rmsprop_with_a_signal_inside)
    assert train(out, 2, "--steps", "40") == 130
    state = torch.load(out / STATE_FILE, weights_only=True)
    # That step ran to its end, its learning step included, and no step after it: the first learning step is the
    # batch's step, one per step after it.
    assert state["learner"]["learning_steps"] == signalled_at
    step = signalled_at + BATCH - 1
    assert state["env_steps"] == step and state["episode"] == 0
    assert state["replay"]["sizes"].tolist() == [step, step]  # both agents' transitions of every step, no more
    assert all(torch.isfinite(t).all() for t in state["learner"]["weights"] + state["learner"]["square_avg"])
    monkeypatch.undo()
    # Resuming runs the cut episode again from its start and completes the run.
    assert train(out, 2, "--steps", "40") == 0
    budget = load_policy(out / "policy.safetensors").metadata["budget"]
    assert budget["episodes_run"] == 2 and budget["env_steps"] == step + 2 * 40
    assert budget["learning_steps"] == step + 2 * 40 - BATCH + 1


def test_a_training_state_of_the_previous_version_is_refused_with_the_way_out(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    torch.save({"format": "mad-ddqn-train-state", "version": 1}, out / STATE_FILE)
    assert train(out, 1, "--steps", "20") == 2
    err = capsys.readouterr().err
    assert "version-1 training state" in err and "--restart" in err
    assert train(out, 1, "--steps", "20", "--restart") == 0


def test_an_episode_lasts_until_the_environment_truncates_it(tmp_path, capsys):
    # The scenario's episode.max_steps alone sets the length ...
    assert train(tmp_path / "a", 2, "--set", "episode.max_steps=20") == 0
    budget = load_policy(tmp_path / "a" / "policy.safetensors").metadata["budget"]
    assert budget["env_steps"] == 40 and budget["steps_per_episode"] == 20
    # ... and --steps is that same value, recorded in the scenario the policy was trained in.
    assert train(tmp_path / "b", 1, "--steps", "25") == 0
    meta = load_policy(tmp_path / "b" / "policy.safetensors").metadata
    assert meta["scenario"]["episode"]["max_steps"] == 25 and meta["budget"]["env_steps"] == 25
    # The training configuration has no second episode length that could disagree with it.
    assert train(tmp_path / "c", 1, "--config", "steps_per_episode=10") == 2
    assert "unknown training configuration keys ['steps_per_episode']" in capsys.readouterr().err


def test_a_uav_with_an_empty_battery_stores_one_terminal_transition_and_none_after(tmp_path):
    # 60 mAh x 22.2 V = 4.8 kJ: about 28 steps of hover, fewer when climbing; the episode ends when all are empty.
    scenario = load_scenario(overrides={"uav.count": 3, "users.static_count": 60, "users.mobile_count": 20,
                                        "episode.max_steps": 200, "battery.capacity_mah": 60.0})
    trainer = Trainer(scenario, TrainConfig(episodes=2, batch_size=BATCH, replay_capacity=2000, seed=1), tmp_path)
    trainer.run(progress=False)
    memory, episodes = trainer.memory, 2
    assert trainer.env_steps < episodes * 200  # every episode ended by the batteries, not by truncation
    assert len(set(memory.sizes.tolist())) > 1, "the UAVs should empty their batteries at different steps"
    for j, size in enumerate(memory.sizes):
        dones = memory.dones[:size, j]
        assert dones.sum() == episodes  # one terminal transition per episode ...
        assert dones[-1] == 1.0  # ... the last one each agent stored
    assert memory.sizes.max() <= trainer.env_steps


def test_the_random_streams_of_one_seed_are_distinct_reproducible_and_uncorrelated():
    draws = {name: np.random.default_rng(derive_seed(7, name)).random(2000) for name in STREAMS}
    for a, b in itertools.combinations(STREAMS, 2):
        assert abs(np.corrcoef(draws[a], draws[b])[0, 1]) < 0.1, (a, b)
    # the world of each episode is its own stream, the same on every resume, and differs from run seed to run seed
    assert derive_seed(7, "world", 3) == derive_seed(7, "world", 3)
    assert len({derive_seed(7, "world", 3), derive_seed(7, "world", 4), derive_seed(8, "world", 3)}) == 3
    with pytest.raises(ValueError, match="unknown random stream 'wrld'; streams: world, exploration"):
        derive_seed(7, "wrld")
    with pytest.raises(ValueError, match="seed"):
        TrainConfig(seed=-1)


@pytest.mark.parametrize(("field", "value", "expected"), [
    ("gamma", "x", "gamma takes a finite number"),
    ("gamma", "2", "gamma=2.0 (allowed: a number in [0, 1])"),
    ("batch_size", "1.5", "batch_size takes an integer"),
    ("hidden_sizes", "128,x", "hidden_sizes takes integers"),
    ("learning_rate", "nan", "learning_rate takes a finite number"),
    ("batch_size", "20000", "allowed: an integer in 1..replay_capacity (10000)"),
])
def test_a_bad_training_configuration_value_is_refused_naming_the_field_and_what_is_allowed(
        tmp_path, capsys, field, value, expected):
    assert main(["--config", f"{field}={value}", "--out", str(tmp_path / "run")]) == 2
    assert expected in capsys.readouterr().err
    assert not (tmp_path / "run").exists()
