"""The tests' checkpoint writer (``tests.support.agentfleet``) in a process of its own: it needs no torch."""

import subprocess
import sys

from policies.checkpoint import read_stacked
from sim_bridge.world import load_scenario
from tests.support.agentfleet import write_checkpoint
from tests.support.mavsim import REPO


def test_a_test_checkpoint_is_written_without_torch(tmp_path):
    code = ("import sys, pathlib; from sim_bridge.world import load_scenario; "
            "from tests.support.agentfleet import write_checkpoint; "
            f"write_checkpoint(pathlib.Path({str(tmp_path / 'p.safetensors')!r}), load_scenario(), 2); "
            "sys.exit(1 if any(m.split('.')[0] == 'torch' for m in sys.modules) else 0)")
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    tensors, meta = read_stacked(tmp_path / "p.safetensors")
    assert meta["n_agents"] == 2 and tensors["layer0.weight"].shape == (2, 5, 128)
    assert write_checkpoint(tmp_path / "q.safetensors", load_scenario(), 2).read_bytes() == \
        (tmp_path / "p.safetensors").read_bytes()
