"""Against the real autopilot: ArduCopter 4.6 SITL (``../shared/sitl/arducopter``, or ``$ARDUCOPTER_SITL``).

A 2-UAV fleet on SITL with the payload world (users served reach the agents through each autopilot's routing), an
agent started before its vehicle, and SITL killed mid-flight and started again. Every SITL process a test starts
is stopped by it. Skipped, with the reason, where the binary is absent (a user's fresh clone).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from policies.checkpoint import shipped_policy_path
from sim_bridge.payload.sitl import write_sitl_parameters
from sim_bridge.world import load_scenario
from tests.support.agentfleet import AgentProc, random_bus, wait_until
from tests.support.mavsim import REPO, processes_mentioning
from uav_ctrl.fleet.jsonl import read_jsonl
from uav_ctrl.fleet.sitl import first_free_instance


def _find_sitl() -> Path | None:
    for candidate in (os.environ.get("ARDUCOPTER_SITL"), REPO.parent / "shared" / "sitl" / "arducopter"):
        if candidate and Path(candidate).is_file() and os.access(candidate, os.X_OK):
            return Path(candidate)
    return None


SITL = _find_sitl()
pytestmark = [
    pytest.mark.skipif(SITL is None, reason="ArduCopter SITL not found: build it (./waf configure --board sitl && "
                       "./waf copter) and set ARDUCOPTER_SITL, or put it at ../shared/sitl/arducopter"),
    pytest.mark.xdist_group("sitl"),  # one worker: each picks a free SITL instance number, then binds it
]
ENV = {**os.environ, "PYTHONPATH": str(REPO)}
SPEEDUP = "10"


class SitlProc:
    """One ArduCopter SITL process in its own folder, with the scenario's kinematics parameters."""

    def __init__(self, folder: Path, *serials: str, sysid: int = 1, home: str = "53.3445804,-6.2536238,20,0",
                 instance: int | None = None):
        folder.mkdir(parents=True, exist_ok=True)
        parms = folder / "fleet.parm"
        write_sitl_parameters(load_scenario(), parms)
        self.folder = folder
        self.instance = first_free_instance(1) if instance is None else instance
        defaults = [str(SITL.parent / "copter.parm")] if (SITL.parent / "copter.parm").is_file() else []
        self.argv = [str(SITL), "--model", "+", "--speedup", SPEEDUP, "-I", str(self.instance), "-w",
                     "--sysid", str(sysid), "--home", home, "--defaults", ",".join([*defaults, str(parms)]),
                     *serials]
        self.proc: subprocess.Popen | None = None
        self.start()

    def start(self) -> None:
        self._log = open(self.folder / "sitl.log", "ab")
        self.proc = subprocess.Popen(self.argv, cwd=self.folder, stdin=subprocess.DEVNULL, stdout=self._log,
                                     stderr=subprocess.STDOUT)

    def kill(self, sig: int = signal.SIGKILL) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log.close()


def _events(agent: AgentProc, name: str) -> list[dict]:
    return [e for e in agent.records("event") if e.get("event") == name]


def test_a_two_uav_fleet_on_sitl_decides_every_step_and_the_users_served_reach_its_agents(tmp_path):
    steps = 100
    # As a user types it: no --out, so the run folder is relative (runs/fleet-...) to where it is started, while
    # each SITL runs in a folder of its own.
    done = subprocess.run([sys.executable, "-m", "uav_ctrl.fleet", "up", "--sitl", str(SITL), "--uavs", "2",
                           "--duration", str(steps), "--speedup", SPEEDUP, "--bus", random_bus(), "--no-status"],
                          cwd=tmp_path, env=ENV, capture_output=True, text=True, timeout=280)
    runs = sorted((tmp_path / "runs").glob("fleet-*"))
    out = runs[-1] if runs else tmp_path / "runs"
    try:
        assert done.returncode == 0, done.stdout + done.stderr
        summary = json.loads((out / "summary.json").read_text())
        assert summary["run"]["outcome"] == "completed" and summary["missing"] == []
        fleet = summary["fleet"]
        assert fleet["steps"] == steps and fleet["ee_bpj"] > 0 and fleet["energy_j"] > 0
        assert fleet["energy_source"].startswith("the autopilots' battery telemetry")
        # SITL's quad hovers at 300-400 W (its battery model); SPEC's rotary-wing model at 168 W
        assert 250 < fleet["energy_j"] / steps / 2 < 600
        assert fleet["model_energy_j"] > 0
        rows = [r for r in read_jsonl(out / "record.jsonl")[0] if 0 <= r["step"] <= steps]
        assert [r["step"] for r in rows] == list(range(steps + 1))
        for j, agent in enumerate(summary["agents"]):
            assert agent["decisions"] >= steps + 1 and agent["missed"] == 0, agent
            # The shipped 2-UAV policy observes its neighbour: though each autopilot keeps its own clock, the agents
            # tell each other's messages of the step by the world's step index (STEP). Before, every decision waited
            # to its limit (the next physics tick: 10 ms at 10x); measured here 0 and 25 of 101 (the two SITLs'
            # routing delays differ by a few ms, the tick's limit at 10x).
            assert agent["neighbour_waits_timed_out"] < 0.75 * steps, agent
            decisions = [d for d in read_jsonl(out / "agents" / f"agent-{j + 1}.jsonl")[0]
                         if d.get("type") == "decision"]
            served_at = {round(d["t_s"], 3): d["served"] for d in decisions}
            # every step's SERVED went from the payload world through the autopilot to the agent, which decided on it
            told = [(r["vehicles"][j]["vehicle_t_s"], r["vehicles"][j]["served"]) for r in rows]
            assert all(served_at.get(round(t, 3)) == n for t, n in told), (told[:5], list(served_at.items())[:5])
            assert sum(n for _, n in told) > 0  # users really served, not a stream of zeros
        for name in ("trajectories_top.png", "trajectories_3d.png", "ee_outage.png"):
            assert (out / "plots" / name).stat().st_size > 10_000
        assert (out / "sitl" / "vehicle-1" / "eeprom.bin").is_file()  # each SITL ran in its own folder
    finally:
        left = processes_mentioning(str(out))  # SITL (its --defaults are in the run folder), agents, the payload
        for pid in left:
            os.kill(pid, signal.SIGKILL)
    assert left == [], "processes left running after the fleet stopped"


def test_an_agent_started_before_its_tcp_vehicle_flies_it_and_flies_it_again_after_sitl_is_killed_and_restarted(
        tmp_path):
    """Refused while SITL is not up (a line per try, no traceback), the dropped TCP link when it is killed
    mid-flight, and the new boot: the same agent takes off and decides again."""
    instance = first_free_instance(1)
    port = 5760 + 10 * instance  # SITL's SERIAL0 TCP server of that instance
    agent = AgentProc(tmp_path, port, shipped_policy_path(2), "--bus", random_bus(), "--decide-on", "time",
                      "--agent-index", "0", sysid=1, address=f"tcp:127.0.0.1:{port}")
    sitl = None
    try:
        wait_until(lambda: agent.stderr().count("cannot connect to") >= 2, 20, "two refused tries", procs=[agent])
        sitl = SitlProc(tmp_path / "sitl", "--serial1", "none", "--serial2", "none", instance=instance)
        wait_until(lambda: len(agent.decisions()) >= 5, 120, "five decisions on SITL", procs=[agent])
        refused = agent.stderr().count("cannot connect to")
        sitl.kill()  # mid-flight, as a crash
        wait_until(lambda: "telemetry silent" in agent.stderr(), 30, "the agent noticing", procs=[agent])
        sitl.start()  # a fresh boot on the ground at home
        wait_until(lambda: len(_events(agent, "airborne")) >= 2 and len(_after_reboot(agent.decisions())) >= 5, 120,
                   "take-off again and five decisions on the new boot", procs=[agent])
    finally:
        agent.stop()
        if sitl is not None:
            sitl.kill(signal.SIGTERM)
    err = agent.stderr()
    assert "Traceback" not in err and "connected to tcp:127.0.0.1" in err
    assert agent.decisions()[0]["pos_m"][2] > 200  # took off to the start altitude (210 m) before deciding
    summary = agent.summary()
    assert summary["reconnects"] >= 1 and summary["startups"] >= 2 and summary["connect_refused"] >= refused
    assert all(d["pos_m"][2] > 200 for d in _after_reboot(agent.decisions()))  # taken off again before deciding


def _after_reboot(decisions: list[dict]) -> list[dict]:
    """The decisions on the vehicle's new boot: from where its clock went back."""
    for i in range(1, len(decisions)):
        if decisions[i]["t_s"] < decisions[i - 1]["t_s"]:
            return decisions[i:]
    return []


def test_a_users_own_sitl_gets_the_payload_world_on_its_second_link(tmp_path):
    """uav-fleet up --vehicles A --payload B: a SITL the user started (TCP SERIAL0 for the agent, SERIAL1 for the
    payload world), which the launcher neither starts nor stops; the episode starts where the vehicle is."""
    from tests.support.agentfleet import write_checkpoint

    instance = first_free_instance(1)
    agent_port, payload_port = 5760 + 10 * instance, 5762 + 10 * instance
    out = tmp_path / "run"
    policy = write_checkpoint(tmp_path / "one.safetensors", load_scenario(None, {"uav.count": 1}), 1)
    sitl = SitlProc(tmp_path / "sitl", "--serial2", "none", instance=instance)  # SERIAL0/1: TCP 5760/5762 + 10 k
    try:
        done = subprocess.run([sys.executable, "-m", "uav_ctrl.fleet", "up", "--vehicles",
                               f"tcp:127.0.0.1:{agent_port}", "--payload", f"tcp:127.0.0.1:{payload_port}",
                               "--policy", str(policy), "--duration", "20", "--out", str(out), "--bus", random_bus(),
                               "--no-status"], cwd=REPO, env=ENV, capture_output=True, text=True, timeout=240)
        assert done.returncode == 0, done.stdout + done.stderr
        assert sitl.proc.poll() is None  # the user's vehicle is theirs: still running
    finally:
        sitl.kill(signal.SIGTERM)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["run"]["outcome"] == "completed" and summary["fleet"]["steps"] == 20
    assert summary["fleet"]["energy_source"].startswith("the autopilots' battery telemetry")
    assert summary["agents"][0]["decisions"] >= 21 and summary["agents"][0]["missed"] == 0
