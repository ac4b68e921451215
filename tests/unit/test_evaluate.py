"""uav-eval: a checkpoint sees the world through its own agent spec (or is refused), baselines draw on their own."""

import copy
import json

import numpy as np
import pytest

from policies.baselines import HoverPolicy
from policies.checkpoint import NumpyPolicy, load_policy, save_policy
from policies.evaluation.evaluate import _parser, _policy_from_args, evaluate, main
from policies.mdp import ACTION_NAMES, AgentSpec
from policies.training.config import TrainConfig
from policies.training.learner import StackedDDQN
from sim_bridge.world import World

HOVER = ACTION_NAMES.index("hover")


class Recording(HoverPolicy):
    """Hovers and keeps what it was shown."""

    def __init__(self):
        self.seen = []

    def act(self, obs):
        self.seen.append(obs.copy())
        return super().act(obs)


class RecordingCheckpoint(NumpyPolicy):
    """A loaded checkpoint that keeps the observations it was shown and the actions it chose."""

    def __init__(self, policy):
        super().__init__(policy.layers, policy.metadata)
        self.seen, self.chosen = [], []

    def act(self, obs):
        actions = super().act(obs)
        self.seen.append(obs.copy())
        self.chosen.append(actions)
        return actions


def checkpoint_trained_in(path, scenario, seed=2):
    meta = {"agent_spec": AgentSpec.from_scenario(scenario).to_dict(), "scenario": scenario.to_dict()}
    learner = StackedDDQN(scenario.uav.count, 5, 7, TrainConfig(seed=seed))
    return save_policy(path, learner.online.numpy_layers(), meta)


def test_uav_eval_draws_the_random_baseline_independently_of_the_worlds(scenario):
    seed = 3
    recorder = Recording()
    evaluate(recorder, scenario, episodes=64, steps=1, seed=seed)
    # The worlds' first draws are the UAVs' start positions, uniform in the bounds: normalised, the draws themselves.
    start_xy = recorder.seen[0][..., :2].ravel()
    baseline = _policy_from_args(_parser().parse_args(["--policy", "random", "--seed", str(seed)]), scenario)
    baseline_draws = copy.deepcopy(baseline.rng).random(start_xy.size)
    assert abs(np.corrcoef(start_xy, baseline_draws)[0, 1]) < 0.2
    # and every policy still sees the same worlds for the same seed
    again = Recording()
    evaluate(again, scenario, episodes=64, steps=1, seed=seed)
    assert np.array_equal(again.seen[0], recorder.seen[0])


def test_a_checkpoint_observes_and_moves_with_the_spec_it_was_trained_with(tmp_path, scenario):
    trained_in = scenario.with_overrides({"agent.energy_scale_j": 1000.0, "agent.horizontal_step_m": 10.0,
                                          "agent.vertical_step_m": 5.0, "users.static_count": 100})
    policy = RecordingCheckpoint(load_policy(checkpoint_trained_in(tmp_path / "p.safetensors", trained_in)))
    evaluate(policy, scenario, episodes=4, steps=4, seed=0)
    spec = AgentSpec.from_scenario(trained_in)
    # Energy of the last step is divided by the checkpoint's 1000 J, not the scenario's 500 J.
    hover_j = World(scenario).uav_energy_j[0, 0]
    assert policy.seen[0][..., 4] == pytest.approx(hover_j / 1000.0, rel=1e-5)
    # Each move is the checkpoint's step length (10 m, 5 m), not the scenario's (20 m, 15 m).
    chosen = np.stack(policy.chosen[:-1])
    assert (chosen != HOVER).any(), "the policy should move at least once for the test to mean anything"
    span = spec.bounds_hi_m - spec.bounds_lo_m
    pos = [obs[..., :3] * span + spec.bounds_lo_m for obs in policy.seen]
    for before, action, after in zip(pos[:-1], policy.chosen[:-1], pos[1:], strict=True):
        expected = np.clip(before + spec.action_moves_m[action], spec.bounds_lo_m, spec.bounds_hi_m)
        assert after == pytest.approx(expected, abs=0.05)


def test_uav_eval_refuses_a_checkpoint_in_a_world_larger_than_it_was_trained_in(tmp_path, scenario, capsys):
    path = checkpoint_trained_in(tmp_path / "small.safetensors", scenario.with_overrides({"uav.x_max_m": 500.0}))
    assert main(["--checkpoint", str(path), "--episodes", "2", "--steps", "3"]) == 2
    err = capsys.readouterr().err
    assert "outside the bounds the policy was trained in: x 50..950 m (policy: 50..500 m)" in err
    assert "--set uav.x_max_m=500" in err
    # A world inside the policy's bounds is evaluated (the policy still sees its own normalisation).
    assert main(["--checkpoint", str(path), "--episodes", "2", "--steps", "3", "--set", "uav.x_max_m=400"]) == 0
    assert "energy efficiency" in capsys.readouterr().out


def test_uav_eval_gives_the_same_result_on_two_threads(tmp_path, capsys):
    """``--threads``: the episodes' worlds split over threads, every per-episode number as on one."""
    results = []
    for threads in (1, 2):
        out = tmp_path / f"t{threads}.json"
        assert main(["--policy", "random", "--episodes", "130", "--steps", "15", "--seed", "4", "--threads",
                     str(threads), "--json", str(out), "--no-progress"]) == 0
        results.append(json.loads(out.read_text()))
    one, two = ({k: v for k, v in r.items() if k != "wall_s"} for r in results)
    assert one == two and len(one["per_episode_ee_bpj"]) == 130
    assert main(["--threads", "0"]) == 2 and "--threads must be at least 1" in capsys.readouterr().err
