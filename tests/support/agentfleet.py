"""Helpers for the agent daemon's tests: a checkpoint the test writes, agents as real processes, their logs."""

from __future__ import annotations

import json
import math
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from policies.checkpoint import save_policy
from policies.mdp import N_ACTIONS, AgentSpec
from policies.training.config import TrainConfig
from tests.support.mavsim import REPO


def write_checkpoint(path: Path, scenario, n_agents: int, seed: int = 0, scale: float = 1.0,
                     neighbour_slots: int = 0) -> Path:
    """A real policy file of ``n_agents`` networks with seeded weights: what uav-train writes, untrained, bit for
    bit (``tests/unit/test_support_checkpoint.py``), written with numpy alone: the agent's tests need no torch."""
    spec = AgentSpec.from_scenario(scenario, neighbour_slots=neighbour_slots)
    sizes = [spec.obs_dim, *TrainConfig().hidden_sizes, N_ACTIONS]
    layers = [(w * scale, b * scale) for w, b in untrained_layers(n_agents, sizes, seed)]
    meta = {"agent_spec": spec.to_dict(), "scenario": scenario.to_dict(), "seed": seed, "note": "test checkpoint"}
    return save_policy(path, layers, meta)


def untrained_layers(n_agents: int, sizes: list[int], seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """``[(W [N, in, out], b [N, out]), ...]`` as ``StackedDDQN(..., TrainConfig(seed=seed))`` starts them: per layer
    uniform in +-1/sqrt(fan_in) (torch.nn.Linear's initialisation), weights then biases. numpy's legacy
    ``RandomState`` is the Mersenne Twister that torch's CPU generator is, seeded alike, and torch makes a float32
    of one 32-bit draw: its low 24 bits over 2**24, scaled to the float32 bounds in double precision."""
    rng = np.random.RandomState(seed)

    def uniform(shape: tuple[int, ...], bound: float) -> np.ndarray:
        low, high = np.float32(-bound), np.float32(bound)
        draws = rng.randint(0, 2**32, size=int(np.prod(shape)), dtype=np.uint64) & ((1 << 24) - 1)
        unit = draws.astype(np.float64) * 2.0**-24
        return (unit * np.float64(np.float32(high - low)) + np.float64(low)).astype(np.float32).reshape(shape)

    layers = []
    for fan_in, fan_out in zip(sizes[:-1], sizes[1:], strict=True):
        bound = 1.0 / math.sqrt(fan_in)
        w = uniform((n_agents, fan_in, fan_out), bound)
        b = uniform((n_agents, 1, fan_out), bound)[:, 0]
        layers.append((w, b))
    return layers


def random_bus() -> str:
    """A multicast group and port of its own, so that tests never hear each other."""
    return f"udp://239.255.{random.randrange(1, 250)}.{random.randrange(1, 250)}:{random.randrange(20000, 60000)}"


class AgentProc:
    """One ``uav-agent`` process with its decision log and summary in ``folder``."""

    def __init__(self, folder: Path, port: int, policy: Path, *extra: str, sysid: int | None = None,
                 address: str | None = None):
        self.folder = folder
        folder.mkdir(parents=True, exist_ok=True)
        tag = f"{sysid or port}"
        self.log = folder / f"agent-{tag}.jsonl"
        self.summary_path = folder / f"agent-{tag}.summary.json"
        self.stderr_path = folder / f"agent-{tag}.stderr"
        cmd = [sys.executable, "-m", "uav_ctrl", "--connect", address or f"udpout:127.0.0.1:{port}", "--policy",
               str(policy),
               "--log", str(self.log), "--summary", str(self.summary_path), "--heartbeat-timeout", "2", *extra]
        self._stderr = open(self.stderr_path, "w")
        self.proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=self._stderr, cwd=REPO,
                                     env={**os.environ, "PYTHONPATH": str(REPO)})

    def records(self, kind: str = "decision") -> list[dict]:
        if not self.log.exists():
            return []
        out = []
        for line in self.log.read_text().splitlines():
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line being written
            if row.get("type") == kind:
                out.append(row)
        return out

    def decisions(self) -> list[dict]:
        return self.records("decision")

    def summary(self) -> dict:
        return json.loads(self.summary_path.read_text())

    def stderr(self) -> str:
        if not self._stderr.closed:
            self._stderr.flush()
        return self.stderr_path.read_text()

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._stderr.close()
        return self.proc.returncode


def wait_until(cond, timeout: float, what: str, poll: float = 0.1, procs=()) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return
        for p in procs:
            if p.proc.poll() is not None:
                raise AssertionError(f"agent exited with {p.proc.returncode} while waiting for {what}:\n{p.stderr()}")
        time.sleep(poll)
    details = "\n".join(p.stderr()[-2000:] for p in procs)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}\n{details}")


def steps_of(decisions: list[dict]) -> np.ndarray:
    return np.array([round(d["t_s"], 3) for d in decisions])
