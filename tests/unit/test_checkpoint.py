"""Policy files: round trip, refusal of wrong files, loading without torch, and a real training run."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.numpy import save_file

from policies.checkpoint import CheckpointError, load_policy, save_policy
from policies.mdp import AgentSpec
from policies.training.config import TrainConfig
from policies.training.learner import StackedDDQN

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def learner():
    return StackedDDQN(4, 5, 7, TrainConfig(seed=2))


@pytest.fixture
def policy_file(tmp_path, learner, scenario):
    meta = {"agent_spec": AgentSpec.from_scenario(scenario).to_dict(), "note": "test"}
    return save_policy(tmp_path / "p.safetensors", learner.online.numpy_layers(), meta)


def test_policy_round_trips_and_acts_like_the_torch_network(policy_file, learner):
    policy = load_policy(policy_file, n_agents=4)
    obs = np.random.default_rng(0).random((32, 4, 5), dtype=np.float32)
    with torch.no_grad():
        q_torch = learner.online(torch.from_numpy(obs.transpose(1, 0, 2).copy())).numpy().transpose(1, 0, 2)
    assert policy.q_values(obs) == pytest.approx(q_torch, abs=1e-5)
    assert np.array_equal(policy.act(obs), q_torch.argmax(-1))
    assert policy.act(obs[0]).shape == (4,)
    single = policy.agent(2)
    assert np.array_equal(single.act(obs[:, 2:3]), policy.act(obs)[:, 2:3])
    meta = json.loads(policy_file.with_suffix(".json").read_text())
    assert meta["n_agents"] == 4 and meta["layer_sizes"] == [5, 128, 64, 7] and meta["note"] == "test"


def test_wrong_fleet_size_is_refused(policy_file):
    with pytest.raises(CheckpointError, match="policy for 4 UAVs, not 6"):
        load_policy(policy_file, n_agents=6)


def test_a_file_that_is_not_safetensors_is_refused(tmp_path):
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00not json at all, really")
    with pytest.raises(CheckpointError, match="not a safetensors policy file"):
        load_policy(bad)
    with pytest.raises(CheckpointError, match="no policy file"):
        load_policy(tmp_path / "missing.safetensors")


def test_safetensors_without_our_metadata_is_refused(tmp_path):
    path = tmp_path / "other.safetensors"
    save_file({"w": np.zeros((2, 2), np.float32)}, str(path))
    with pytest.raises(CheckpointError, match="no MAD-DDQN metadata"):
        load_policy(path)


def _rewrite(policy_file, tmp_path, edit_meta=None, edit_tensors=None):
    from safetensors.numpy import load_file

    tensors = load_file(str(policy_file))
    meta = json.loads(policy_file.with_suffix(".json").read_text())
    if edit_meta:
        edit_meta(meta)
    if edit_tensors:
        edit_tensors(tensors)
    path = tmp_path / "edited.safetensors"
    save_file(tensors, str(path), metadata={"mad_ddqn": json.dumps(meta)})
    return path


def test_another_spec_version_is_refused(policy_file, tmp_path):
    path = _rewrite(policy_file, tmp_path, edit_meta=lambda m: m.update(spec_version=99))
    with pytest.raises(CheckpointError, match="spec version 99"):
        load_policy(path)


def test_another_format_is_refused(policy_file, tmp_path):
    path = _rewrite(policy_file, tmp_path, edit_meta=lambda m: m.update(format_version=7))
    with pytest.raises(CheckpointError, match="version 7"):
        load_policy(path)


def test_weights_of_the_wrong_shape_are_refused(policy_file, tmp_path):
    def shrink(t):
        t["layer1.weight"] = t["layer1.weight"][:, :, :32].copy()

    with pytest.raises(CheckpointError, match="layer 1 should be weight"):
        load_policy(_rewrite(policy_file, tmp_path, edit_tensors=shrink))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_a_checkpoint_with_a_non_finite_weight_is_refused_naming_the_tensor(policy_file, tmp_path, bad):
    def poison(t):
        t["layer1.bias"][2, 5] = bad

    with pytest.raises(CheckpointError, match=r"tensor layer1\.bias holds 1 non-finite values \(NaN or infinite\)"):
        load_policy(_rewrite(policy_file, tmp_path, edit_tensors=poison))


def test_the_agent_side_loads_and_acts_without_torch(policy_file):
    code = (
        "import sys; sys.modules['torch'] = None\n"  # any import of torch now fails
        "import numpy as np\n"
        "from policies.checkpoint import load_policy\n"
        f"p = load_policy({str(policy_file)!r})\n"
        "print(p.act(np.zeros((4, 5), np.float32)).tolist())\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=60)
    assert out.returncode == 0, out.stderr
    assert len(json.loads(out.stdout)) == 4


def test_a_short_training_run_through_uav_train_writes_a_policy_that_loads_and_acts(tmp_path):
    out = tmp_path / "run"
    exe = Path(sys.executable).parent / "uav-train"
    cmd = [str(exe) if exe.exists() else sys.executable, *([] if exe.exists() else ["-m", "policies.training.train"]),
           "--uavs", "3", "--episodes", "2", "--steps", "150", "--config", "batch_size=64", "--out", str(out),
           "--no-progress", "--threads", "1"]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert done.returncode == 0, done.stderr
    policy = load_policy(out / "policy.safetensors", n_agents=3)
    assert policy.metadata["budget"]["env_steps"] == 300
    assert policy.metadata["budget"]["paper_budget"] is False
    assert policy.metadata["train_config"]["batch_size"] == 64
    assert policy.act(np.full((3, 5), 0.5, np.float32)).shape == (3,)
    rows = (out / "metrics.csv").read_text().splitlines()
    assert rows[0].startswith("episode,env_steps") and len(rows) == 3
    # Asking for more episodes resumes from the saved state instead of starting over.
    longer = cmd[:cmd.index("--episodes") + 1] + ["3"] + cmd[cmd.index("--episodes") + 2:]
    more = subprocess.run(longer, capture_output=True, text=True, timeout=300, env=env)
    assert more.returncode == 0, more.stderr
    assert "resuming" in more.stderr and "at episode 3 of 3 (2 episodes" in more.stderr
    assert len((out / "metrics.csv").read_text().splitlines()) == 4
    assert load_policy(out / "policy.safetensors").metadata["budget"]["env_steps"] == 450
    # Another scenario in the same folder is refused rather than mixed in.
    other = [*longer[:longer.index("--uavs") + 1], "4", *longer[longer.index("--uavs") + 2:]]
    refused = subprocess.run(other, capture_output=True, text=True, timeout=300, env=env)
    assert refused.returncode == 2 and "another scenario or configuration" in refused.stderr


def test_every_spec_version_loads_and_a_network_that_does_not_fit_its_neighbour_slots_is_refused(tmp_path, scenario):
    v2 = AgentSpec.from_scenario(scenario, neighbour_slots=3)
    wide = StackedDDQN(2, v2.obs_dim, 7, TrainConfig(seed=1))
    path = save_policy(tmp_path / "v2.safetensors", wide.online.numpy_layers(), {"agent_spec": v2.to_dict()})
    policy = load_policy(path)
    assert (policy.metadata["spec_version"], policy.spec.obs_dim) == (3, 20)
    assert policy.act(np.zeros((3, 2, 20), dtype=np.float32)).shape == (3, 2)
    with pytest.raises(ValueError, match=r"observations must end in \(2, 20\)"):
        policy.act(np.zeros((2, 5), dtype=np.float32))
    v1 = {k: v for k, v in AgentSpec.from_scenario(scenario).to_dict().items()
          if k not in ("neighbour_slots", "coop_tie", "neighbourhood_nearest")}
    narrow = StackedDDQN(2, 5, 7, TrainConfig(seed=1)).online.numpy_layers()
    old = load_policy(save_policy(tmp_path / "v1.safetensors", narrow, {"agent_spec": {**v1, "version": 1}}))
    assert (old.metadata["spec_version"], old.spec.neighbour_slots) == (1, 0)
    with pytest.raises(CheckpointError, match="network maps 5 -> 7, the spec needs 20 -> 7"):
        load_policy(save_policy(tmp_path / "bad.safetensors", narrow, {"agent_spec": v2.to_dict()}))


# -- damaged metadata: one CheckpointError naming the file and what is wrong, never another exception -------------
def _with_metadata(policy_file, tmp_path, text):
    """The policy's tensors with ``text`` as the header's MAD-DDQN metadata string."""
    from safetensors.numpy import load_file

    path = tmp_path / "damaged.safetensors"
    save_file(load_file(str(policy_file)), str(path), metadata={"mad_ddqn": text})
    return path


def _with_header(policy_file, tmp_path, edit):
    """The policy file with its JSON header edited by ``edit(header)``: 8-byte little-endian length, then JSON."""
    raw = policy_file.read_bytes()
    length = int.from_bytes(raw[:8], "little")
    header = json.loads(raw[8:8 + length])
    edit(header)
    body = json.dumps(header).encode()
    body += b" " * (-len(body) % 8)  # safetensors pads its header to 8 bytes
    path = tmp_path / "damaged.safetensors"
    path.write_bytes(len(body).to_bytes(8, "little") + body + raw[8 + length:])
    return path


def _meta_without(policy_file, *keys):
    meta = json.loads(policy_file.with_suffix(".json").read_text())
    for key in keys:
        meta.pop(key)
    return json.dumps(meta)


def _meta_with(policy_file, **fields):
    return json.dumps({**json.loads(policy_file.with_suffix(".json").read_text()), **fields})


DAMAGED_METADATA = {
    "not JSON": (lambda f, d: _with_metadata(f, d, "{not json"), "metadata 'mad_ddqn' is not JSON"),
    "a JSON list": (lambda f, d: _with_metadata(f, d, "[1, 2]"), "is a JSON array, not an object"),
    "a JSON string": (lambda f, d: _with_metadata(f, d, '"policy"'), "is a JSON string, not an object"),
    "no layer_sizes": (lambda f, d: _with_metadata(f, d, _meta_without(f, "layer_sizes")), "layer_sizes is missing"),
    "no n_agents": (lambda f, d: _with_metadata(f, d, _meta_without(f, "n_agents")), "n_agents is missing"),
    "layer_sizes a number": (lambda f, d: _with_metadata(f, d, _meta_with(f, layer_sizes=5)),
                             "layer_sizes must be a list of two or more positive integers, got 5"),
    "layer_sizes empty": (lambda f, d: _with_metadata(f, d, _meta_with(f, layer_sizes=[])),
                          "layer_sizes must be a list of two or more positive integers, got []"),
    "layer_sizes of strings": (lambda f, d: _with_metadata(f, d, _meta_with(f, layer_sizes=["5", "128", "64", "7"])),
                               "layer_sizes must be a list of two or more positive integers"),
    "n_agents a string": (lambda f, d: _with_metadata(f, d, _meta_with(f, n_agents="4")),
                          'n_agents must be a positive integer, got "4"'),
    "agent_spec a number": (lambda f, d: _with_metadata(f, d, _meta_with(f, agent_spec=3)), "bad agent spec"),
    "agent_spec field a string": (lambda f, d: _with_metadata(f, d, _meta_with(
        f, agent_spec={**json.loads(f.with_suffix(".json").read_text())["agent_spec"], "x_max_m": "far"})),
        "x_max_m must be a finite number, got 'far'"),
    "__metadata__ an integer": (lambda f, d: _with_header(f, d, lambda h: h.__setitem__("__metadata__", 5)),
                                "__metadata__ is a JSON number, not an object"),
    "__metadata__ a list": (lambda f, d: _with_header(f, d, lambda h: h.__setitem__("__metadata__", ["a"])),
                            "__metadata__ is a JSON array, not an object"),
    "mad_ddqn an integer": (lambda f, d: _with_header(f, d, lambda h: h["__metadata__"].__setitem__("mad_ddqn", 7)),
                            "metadata 'mad_ddqn' is a JSON number, not a string"),
    "header a list": (lambda f, d: _with_header(f, d, lambda h: h.clear()), "no MAD-DDQN metadata"),
}


@pytest.mark.parametrize("case", sorted(DAMAGED_METADATA))
def test_damaged_metadata_is_refused_with_one_line_naming_the_file(policy_file, tmp_path, case):
    make, expected = DAMAGED_METADATA[case]
    path = make(policy_file, tmp_path)
    with pytest.raises(CheckpointError) as refused:
        load_policy(path)
    text = str(refused.value)
    assert str(path) in text and expected in text and "\n" not in text
