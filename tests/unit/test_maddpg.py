import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

from policies.checkpoint import CheckpointError, load_policy, shipped_policy_path
from policies.evaluation.evaluate import main as uav_eval
from policies.maddpg import load_maddpg, policy_kind
from policies.maddpg.policy import clip_length
from policies.maddpg.train import MaddpgConfig, MaddpgTrainer

TINY = dict(uavs=3, episodes=4, worlds=2, steps=30, warmup=32, batch_size=32, replay_capacity=1000)


def test_maddpg_trains_saves_and_numpy_inference_equals_torch(tmp_path):
    trainer = MaddpgTrainer(MaddpgConfig(**TINY), tmp_path)
    before = [w.detach().clone() for w in trainer.actor.weights]
    assert trainer.train()
    assert trainer.updates_done > 0
    assert any(not torch.equal(a, w) for a, w in zip(before, trainer.actor.weights, strict=True))
    path = tmp_path / "policy.safetensors"
    assert policy_kind(path) == "maddpg-actor"
    policy = load_maddpg(path, n_agents=3)
    obs = np.random.default_rng(0).uniform(0, 1, (7, 3, 5)).astype(np.float32)
    with torch.no_grad():
        out = trainer.actor(torch.from_numpy(obs).transpose(0, 1)).transpose(0, 1).numpy()
    expected = clip_length(out * 20.0, 20.0)
    assert np.allclose(policy.moves_m(obs), expected, atol=1e-4)
    assert (np.linalg.norm(policy.moves_m(obs), axis=-1) <= 20.0 + 1e-4).all()
    meta = json.loads(path.with_suffix(".json").read_text())
    assert meta["altitude_m"] == 300.0 and meta["budget"]["episodes_run"] == 4
    rows = (tmp_path / "metrics.csv").read_text().splitlines()
    assert len(rows) == 1 + 2 and rows[0].startswith("round,episodes")


def test_one_loader_per_kind_refuses_the_other_by_name(tmp_path):
    MaddpgTrainer(MaddpgConfig(**{**TINY, "episodes": 2}), tmp_path).train()
    with pytest.raises(CheckpointError, match="maddpg-actor"):
        load_policy(tmp_path / "policy.safetensors")
    with pytest.raises(CheckpointError, match="mad-ddqn-policy"):
        load_maddpg(shipped_policy_path(2))
    with pytest.raises(CheckpointError, match="for 3 UAVs, not 4"):
        load_maddpg(tmp_path / "policy.safetensors", n_agents=4)


def test_uav_eval_flies_a_maddpg_checkpoint_in_the_interfering_world(tmp_path, capsys):
    MaddpgTrainer(MaddpgConfig(**{**TINY, "episodes": 2}), tmp_path).train()
    assert uav_eval(["--checkpoint", str(tmp_path / "policy.safetensors"), "--uavs", "3", "--episodes", "2",
                     "--steps", "20", "--no-progress"]) == 0
    assert "policy" in capsys.readouterr().out


def test_training_resumes_and_a_sigterm_saves_between_steps(tmp_path):
    args = [sys.executable, "-m", "policies.maddpg.train", "--uavs", "2", "--out", str(tmp_path), "--worlds", "2",
            "--steps", "40", "--warmup", "32", "--batch-size", "32", "--replay-capacity", "1000"]
    assert subprocess.run([*args, "--episodes", "2"], capture_output=True, timeout=120).returncode == 0
    assert len((tmp_path / "metrics.csv").read_text().splitlines()) == 2
    proc = subprocess.Popen([*args, "--episodes", "4000"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 90
        while len((tmp_path / "metrics.csv").read_text().splitlines()) < 3 and time.monotonic() < deadline:
            time.sleep(0.2)  # resumed: round 2 appends the third line
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, out.decode()
    assert b"resuming" in out and b"stopped after" in out
    state = torch.load(tmp_path / "state.pt", weights_only=False)
    assert state["round"] >= 2 and state["replay_size"] > 0
