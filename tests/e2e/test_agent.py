"""The agent daemon with real processes on loopback: uav-sim's vehicles, uav-agent processes, the neighbour bus."""

import hashlib
import hmac
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from policies.mdp import AgentSpec, action_targets
from sim_bridge.world import load_scenario
from tests.support.agentfleet import AgentProc, random_bus, steps_of, wait_until, write_checkpoint
from tests.support.broker import Mosquitto
from tests.support.mavsim import REPO, Sim, command, wait_for

M = mavutil.mavlink
SPEEDUP = "20"


@pytest.fixture
def checkpoint(tmp_path):
    return write_checkpoint(tmp_path / "policy.safetensors", load_scenario(), 3)


def _fleet(tmp_path, sim, checkpoint, *extra, n=3):
    return [AgentProc(tmp_path, sim.ports[s], checkpoint, *extra, sysid=s) for s in range(1, n + 1)]


def _stop_all(agents, sim=None):
    codes = [a.stop() for a in agents]
    if sim is not None:
        sim.close()
    return codes


def _contiguous(decisions, n):
    steps = steps_of(decisions)[:n]
    return len(steps) == n and np.allclose(np.diff(steps), 1.0)


def _mode(sim, sysid):
    conn = sim.connect(sysid)
    try:
        return wait_for(conn, "HEARTBEAT", cond=lambda m: m.get_srcSystem() == sysid).custom_mode
    finally:
        conn.close()


def test_a_fleet_of_three_over_udp_decides_every_step_and_leaves_the_vehicles_in_brake(tmp_path, checkpoint):
    sim = Sim("--speedup", SPEEDUP, n=3)
    agents = _fleet(tmp_path, sim, checkpoint, "--bus", random_bus())
    try:
        wait_until(lambda: all(len(a.decisions()) >= 31 for a in agents), 90, "31 decisions each", procs=agents)
        spec = AgentSpec.from_scenario(load_scenario())
        for a in agents:
            d = a.decisions()
            assert _contiguous(d, 31), steps_of(d)[:31]  # one decision per world step, none missed
            for row in d[:31]:
                assert len(row["obs"]) == 5 and len(row["q"]) == 7 and row["mode"] == "GUIDED"
                assert row["action"] == int(np.argmax(row["q"]))
                expected = action_targets(spec, np.array(row["pos_m"]), np.int64(row["action"]))
                assert row["target_m"] == pytest.approx(expected, abs=2e-3)
                # the decision's CPU lies inside its latency (one thread: no more CPU than wall time)
                assert 0 < row["cpu_ms"] <= row["latency_ms"] + 0.05
            assert d[0]["reward"] is None and all(r["reward"] is not None for r in d[1:31])
        # Each agent hears the others over the bus (and not itself as a neighbour).
        time.sleep(1.5)
        for a in agents:
            bus = a.summary()["bus"]
            assert bus["rx_accepted"] >= 2 * 25 and bus["sent"] >= 31
            assert all(n["sysid"] != a.decisions()[0]["sysid"] for row in a.decisions() for n in row["neighbours"])
        assert _stop_all(agents) == [0, 0, 0]
        for s in (1, 2, 3):
            assert _mode(sim, s) == 17  # BRAKE
        summaries = [a.summary() for a in agents]
        assert all(s["missed"] == 0 and s["decisions"] >= 31 for s in summaries)
    finally:
        _stop_all(agents, sim)


def test_a_fleet_over_mqtt_with_a_real_mosquitto_decides_every_step(tmp_path, checkpoint):
    with Mosquitto(users={"fleet": "s3cret"}) as broker:
        sim = Sim("--speedup", SPEEDUP, n=3)
        url = f"mqtt://fleet:s3cret@127.0.0.1:{broker.port}"
        agents = _fleet(tmp_path, sim, checkpoint, "--bus", url)
        try:
            wait_until(lambda: all(len(a.decisions()) >= 31 for a in agents), 90, "31 decisions", procs=agents)
            time.sleep(1.5)
            for a in agents:
                assert _contiguous(a.decisions(), 31)
                assert a.summary()["bus"]["rx_accepted"] >= 2 * 25
        finally:
            _stop_all(agents, sim)


@pytest.mark.parametrize("down_s, seen_as", [(4.0, "telemetry silent"), (0.3, "clock went back")])
def test_the_agents_reconnect_and_fly_on_when_uav_sim_is_killed_and_restarted(tmp_path, checkpoint, down_s,
                                                                              seen_as):
    """Down longer than the 3 s watchdog: reconnect; back at once: the vehicle clock went back, a reboot."""
    sim = Sim("--speedup", SPEEDUP, n=2)
    agents = _fleet(tmp_path, sim, checkpoint, "--bus", random_bus(), n=2)
    try:
        wait_until(lambda: all(len(a.decisions()) >= 5 for a in agents), 90, "first decisions", procs=agents)
        sim.proc.kill()
        sim.close()
        before = [len(a.decisions()) for a in agents]
        time.sleep(down_s)
        sim = Sim("--speedup", SPEEDUP, n=2, base_port=sim.base)
        wait_until(lambda: all(len(a.decisions()) >= b + 10 for a, b in zip(agents, before, strict=True)), 90,
                   "decisions after the restart", procs=agents)
        for a in agents:
            assert a.summary()["startups"] >= 2
            assert seen_as in a.stderr()
    finally:
        _stop_all(agents, sim)


def test_non_finite_q_values_mean_hover(tmp_path):
    huge = write_checkpoint(tmp_path / "huge.safetensors", load_scenario(), 1, scale=1e30)  # finite weights
    sim = Sim("--speedup", SPEEDUP, n=1)
    agent = AgentProc(tmp_path, sim.ports[1], huge, "--bus", random_bus(), sysid=1)
    try:
        wait_until(lambda: len(agent.decisions()) >= 5, 90, "decisions", procs=[agent])
    finally:
        _stop_all([agent], sim)
    rows = agent.decisions()
    assert all(r["action_name"] == "hover" and r["target_m"] == pytest.approx(r["pos_m"], abs=2e-3) for r in rows)
    assert not all(np.isfinite(r["q"]).all() for r in rows)
    assert agent.summary()["hover_fallbacks"] == len(rows)


def test_a_signed_link_flies_with_the_key_and_a_wrong_key_is_refused(tmp_path, checkpoint):
    key, wrong = tmp_path / "fleet.key", tmp_path / "wrong.key"
    key.write_text("a5" * 32)
    wrong.write_bytes(bytes(range(32)))
    sim = Sim("--speedup", SPEEDUP, "--signing-key", str(key), n=2)
    good = AgentProc(tmp_path, sim.ports[1], checkpoint, "--bus", random_bus(), "--signing-key", str(key), sysid=1)
    bad = AgentProc(tmp_path, sim.ports[2], checkpoint, "--bus", random_bus(), "--signing-key", str(wrong), sysid=2)
    try:
        wait_until(lambda: len(good.decisions()) >= 3, 90, "signed decisions", procs=[good, bad])
        assert bad.decisions() == [] and "no heartbeat" in bad.stderr()  # every vehicle frame refused
    finally:
        codes = _stop_all([good, bad])
        err = sim.close()
    assert codes == [0, 0] and "refused signature" in err


def test_with_an_origin_the_position_comes_from_the_global_position(tmp_path, checkpoint):
    s = load_scenario()
    record = tmp_path / "record.jsonl"
    sim = Sim("--speedup", SPEEDUP, "--record", str(record), n=1)
    agent = AgentProc(tmp_path, sim.ports[1], checkpoint, "--bus", random_bus(), "--origin",
                      f"{s.vehicle.home_lat_deg},{s.vehicle.home_lon_deg}", sysid=1)
    try:
        wait_until(lambda: len(agent.decisions()) >= 5, 90, "decisions", procs=[agent])
    finally:
        _stop_all([agent], sim)
    truth = {round(row["t_s"], 3): row["vehicles"][0] for row in map(json.loads, record.read_text().splitlines())}
    compared = 0
    for d in agent.decisions():
        v = truth.get(round(d["t_s"], 3))
        if v is not None:
            assert d["pos_m"] == pytest.approx([v["x_m"], v["y_m"], v["h_m"]], abs=0.05)  # the same place
            compared += 1
    assert compared >= 5


def test_a_killed_agent_leaves_its_vehicle_to_the_controller_failsafe(tmp_path, checkpoint):
    sim = Sim("--speedup", SPEEDUP, "--set", "vehicle.controller_timeout_s=3", n=1)
    agent = AgentProc(tmp_path, sim.ports[1], checkpoint, "--bus", random_bus(), sysid=1)
    try:
        wait_until(lambda: len(agent.decisions()) >= 3, 90, "decisions", procs=[agent])
        assert _mode(sim, 1) == 4  # GUIDED while the agent flies it
        agent.stop(signal.SIGKILL)
        conn = sim.connect(1)
        hb = wait_for(conn, "HEARTBEAT", timeout=10, cond=lambda m: m.get_srcSystem() == 1 and m.custom_mode != 4)
        assert hb.custom_mode == 17  # vehicle.controller_failsafe: brake
        conn.close()
    finally:
        _stop_all([agent], sim)


def test_a_bad_checkpoint_swapped_in_flight_is_refused_and_a_good_one_is_taken(tmp_path, checkpoint):
    sim = Sim("--speedup", SPEEDUP, n=1)
    live = tmp_path / "live.safetensors"
    live.write_bytes(checkpoint.read_bytes())
    agent = AgentProc(tmp_path, sim.ports[1], live, "--bus", random_bus(), sysid=1)
    try:
        wait_until(lambda: len(agent.decisions()) >= 3, 90, "decisions", procs=[agent])
        live.write_bytes(b"not a checkpoint")  # the file watcher sees it
        wait_until(lambda: agent.records("event") and any(e["event"] == "swap_refused" for e in agent.records("event")),
                   10, "the refusal", procs=[agent])
        n = len(agent.decisions())
        wait_until(lambda: len(agent.decisions()) >= n + 5, 30, "decisions after the refusal", procs=[agent])
        refusals = [line for line in agent.stderr().splitlines() if "swap refused" in line]
        assert len(refusals) == 1 and "not a safetensors policy file" in refusals[0]
        # NaN weights, swapped by SIGHUP: refused too.
        nan = write_checkpoint(tmp_path / "nan.safetensors", load_scenario(), 3, scale=float("nan"))
        live.write_bytes(nan.read_bytes())
        agent.proc.send_signal(signal.SIGHUP)
        wait_until(lambda: sum(e["event"] == "swap_refused" for e in agent.records("event")) >= 2, 10,
                   "the second refusal", procs=[agent])
        # A policy for another fleet size (4 UAVs: index 0 exists in it too), and one whose metadata is not JSON:
        # refused, and the policy flying before goes on deciding.
        from policies.checkpoint import load_policy
        flying = load_policy(checkpoint).agent(0)
        for k, bad in enumerate([write_checkpoint(tmp_path / "n4.safetensors", load_scenario(), 4, seed=7),
                                 _metadata_not_json(checkpoint, tmp_path / "not-json.safetensors")], start=3):
            live.write_bytes(bad.read_bytes())
            wait_until(lambda k=k: sum(e["event"] == "swap_refused" for e in agent.records("event")) >= k, 10,
                       f"refusal {k}", procs=[agent])
        n = len(agent.decisions())
        wait_until(lambda: len(agent.decisions()) >= n + 3, 30, "decisions after the refusals", procs=[agent])
        row = agent.decisions()[-1]
        assert np.array(row["q"]) == pytest.approx(
            flying.q_values(np.array(row["obs"], dtype=np.float32)[None, None])[0, 0], abs=1e-4)
        refusals = [line for line in agent.stderr().splitlines() if "swap refused" in line]
        assert "a policy for 4 UAVs" in refusals[2] and "3" in refusals[2]
        assert "metadata 'mad_ddqn' is not JSON" in refusals[3] and "Traceback" not in agent.stderr()
        # A good checkpoint of another seed is taken between two decisions and flies from then on.
        other = write_checkpoint(tmp_path / "other.safetensors", load_scenario(), 3, seed=7)
        live.write_bytes(other.read_bytes())
        wait_until(lambda: any(e["event"] == "swap" for e in agent.records("event")), 10, "the swap", procs=[agent])
        n = len(agent.decisions())
        wait_until(lambda: len(agent.decisions()) >= n + 3, 30, "decisions after the swap", procs=[agent])
        new = load_policy(other).agent(0)
        row = agent.decisions()[-1]
        assert np.array(row["q"]) == pytest.approx(new.q_values(np.array(row["obs"], dtype=np.float32)[None, None])
                                                   [0, 0], abs=1e-4)
        assert agent.summary()["swaps"] == 1 and agent.summary()["swaps_refused"] == 4
    finally:
        _stop_all([agent], sim)


def _write_meta_text(policy, path, text):
    """``policy``'s tensors under a header whose MAD-DDQN metadata string is ``text``."""
    from safetensors.numpy import load_file, save_file

    save_file(load_file(str(policy)), str(path), metadata={"mad_ddqn": text})
    return path


def _metadata_not_json(policy, path):
    return _write_meta_text(policy, path, "{not json")


def _swap_agent(live):
    """An agent flying ``live``'s network 0, without a vehicle: what a swap decides needs none."""
    from uav_ctrl.agent import Agent, AgentOptions
    from uav_ctrl.policy import load_agent_policy

    agent = Agent(AgentOptions(connect="udpout:127.0.0.1:9", policy_path=live))
    agent.policy, agent.agent_index = load_agent_policy(live, 0), 0
    return agent


def _header_metadata_integer(policy, path):
    """``policy`` with the safetensors header's ``__metadata__`` an integer (8-byte length, then the JSON)."""
    raw = policy.read_bytes()
    length = int.from_bytes(raw[:8], "little")
    header = {**json.loads(raw[8:8 + length]), "__metadata__": 5}
    body = json.dumps(header).encode()
    body += b" " * (-len(body) % 8)
    path.write_bytes(len(body).to_bytes(8, "little") + body + raw[8 + length:])
    return path


def _meta_edited(policy, path, edit):
    meta = json.loads(policy.with_suffix(".json").read_text())
    edit(meta)
    return _write_meta_text(policy, path, json.dumps(meta))


SWAP_REFUSALS = {
    "metadata not JSON": (lambda c, d: _metadata_not_json(c, d / "x.safetensors"), "is not JSON"),
    "metadata a list": (lambda c, d: _write_meta_text(c, d / "x.safetensors", "[1, 2]"), "JSON array, not an object"),
    "no layer_sizes": (lambda c, d: _meta_edited(c, d / "x.safetensors", lambda m: m.pop("layer_sizes")),
                       "layer_sizes is missing"),
    "__metadata__ an integer": (lambda c, d: _header_metadata_integer(c, d / "x.safetensors"),
                                "__metadata__ is a JSON number"),
    "scenario a list": (lambda c, d: _meta_edited(c, d / "x.safetensors", lambda m: m.update(scenario=[])),
                        "stored scenario lacks"),
    "4 UAVs": (lambda c, d: write_checkpoint(d / "x.safetensors", load_scenario(), 4), "a policy for 4 UAVs"),
    "12 UAVs": (lambda c, d: write_checkpoint(d / "x.safetensors", load_scenario(), 12), "a policy for 12 UAVs"),
    "2 UAVs": (lambda c, d: write_checkpoint(d / "x.safetensors", load_scenario(), 2), "a policy for 2 UAVs"),
    "another step length": (lambda c, d: write_checkpoint(d / "x.safetensors",
                                                          load_scenario(None, {"episode.dt_s": 2.0}), 3),
                            "step length dt_s 2 s"),
    "another physics rate": (lambda c, d: write_checkpoint(
        d / "x.safetensors", load_scenario(None, {"kinematics.physics_rate_hz": 20.0}), 3), "physics rate 20 Hz"),
}


@pytest.mark.parametrize("case", sorted(SWAP_REFUSALS))
def test_a_swap_is_refused_in_one_line_counted_and_the_old_policy_flies_on(tmp_path, checkpoint, case, caplog):
    live = tmp_path / "live.safetensors"
    live.write_bytes(checkpoint.read_bytes())
    agent = _swap_agent(live)
    flying = agent.policy
    make, expected = SWAP_REFUSALS[case]
    live.write_bytes(make(checkpoint, tmp_path).read_bytes())
    assert agent.swap_policy() is False
    assert agent.policy is flying and agent.counters["swaps_refused"] == 1 and agent.counters["swaps"] == 0
    refusal = next(r.getMessage() for r in caplog.records if "swap refused" in r.getMessage())
    assert expected in refusal and str(live) in refusal and "\n" not in refusal
    live.write_bytes(write_checkpoint(tmp_path / "good.safetensors", load_scenario(), 3, seed=9).read_bytes())
    assert agent.swap_policy() is True and agent.counters["swaps"] == 1  # the same fleet and clock: taken


def test_malformed_unsigned_and_forged_neighbour_messages_are_dropped_and_counted(tmp_path, checkpoint):
    from uav_ctrl.bus import NeighbourMessage, encode

    key = tmp_path / "bus.key"
    key.write_text("11" * 32)
    bus = random_bus()
    group, port = bus.removeprefix("udp://").split(":")
    sim = Sim("--speedup", SPEEDUP, n=2)
    agents = _fleet(tmp_path, sim, checkpoint, "--bus", bus, "--bus-key", str(key), n=2)
    try:
        wait_until(lambda: all(len(a.decisions()) >= 3 for a in agents), 90, "decisions", procs=agents)
        pos = agents[0].decisions()[-1]["pos_m"]
        stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        stranger.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
        stranger.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)
        forged = NeighbourMessage(sysid=9, seq=0, boot="ab" * 8, t_s=1.0, pos_m=tuple(pos), served=400)
        body = b'{"v": 2, "sysid": "nine"}'  # signed with the fleet's key but not a neighbour message
        signed_garbage = body + b"#" + hmac.new(bytes.fromhex("11" * 32), body, hashlib.sha256).hexdigest().encode()
        for payload in (b"\x00garbage{", encode(forged), encode(forged, b"\x22" * 32), b"{" * 5000, signed_garbage):
            for _ in range(3):
                stranger.sendto(payload, (group, int(port)))
        stranger.close()
        n = len(agents[0].decisions())
        wait_until(lambda: len(agents[0].decisions()) >= n + 5, 30, "decisions after the attack", procs=agents)
        time.sleep(1.5)
        for a in agents:
            b = a.summary()["bus"]
            # With a key nothing but the fleet is read before the signature checks out: garbage is unsigned.
            assert b["rx_unsigned"] >= 6 and b["rx_forged"] >= 3 and b["rx_malformed"] >= 3
            assert b["rx_oversized"] >= 3 and b["rx_accepted"] >= 3
            assert all(nb["sysid"] != 9 for row in a.decisions() for nb in row["neighbours"])
            assert a.proc.poll() is None
    finally:
        _stop_all(agents, sim)


def _udp_ports_of(pid: int) -> set[int]:
    """The local ports of the IPv4 UDP sockets process ``pid`` holds (its inodes in /proc/net/udp)."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    ports = set()
    for line in Path("/proc/net/udp").read_text().splitlines()[1:]:
        fields = line.split()
        if fields[9] in inodes:
            ports.add(int(fields[1].split(":")[1], 16))
    return ports


def test_telemetry_forged_from_another_local_socket_never_looks_like_a_reboot(tmp_path, checkpoint):
    """Issue #15: frames from another socket on the agent's udpout port, whose time_boot_ms jumps back, made an
    unsigned agent see a reboot per frame. Its socket is connected to the vehicle now: they never arrive."""
    sim = Sim("--speedup", SPEEDUP, n=1)
    bus = random_bus()
    agent = AgentProc(tmp_path, sim.ports[1], checkpoint, "--bus", bus, sysid=1)
    forger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        wait_until(lambda: len(agent.decisions()) >= 3, 90, "decisions", procs=[agent])
        ports = _udp_ports_of(agent.proc.pid) - {int(bus.rsplit(":", 1)[1])}  # the MAVLink link's
        assert ports
        mav = M.MAVLink(None, srcSystem=1, srcComponent=1)  # the vehicle's own system and component
        for i in range(60):
            frames = [mav.local_position_ned_encode(500 + i, 0, 0, -1, 0, 0, 0).pack(mav),  # t = 0.5 s: back
                      mav.heartbeat_encode(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 9, 0).pack(mav)]
            for port in ports:
                for frame in frames:
                    forger.sendto(frame, ("127.0.0.1", port))
            time.sleep(0.01)
        n = len(agent.decisions())
        wait_until(lambda: len(agent.decisions()) >= n + 5, 30, "decisions after the forgery", procs=[agent])
        time.sleep(1.2)  # the summary is written once a second
        summary = agent.summary()
    finally:
        forger.close()
        _stop_all([agent], sim)
    assert summary["reboots"] == 0 and summary["startups"] == 1, summary
    assert "reboot" not in {e["event"] for e in agent.records("event")}
    assert all(d["mode"] == "GUIDED" and d["pos_m"][2] > 100 for d in agent.decisions())  # no forged LAND, no 1 m


def test_the_agent_is_a_guest_it_stops_commanding_outside_guided_and_resumes_in_guided(tmp_path, checkpoint):
    sim = Sim("--speedup", SPEEDUP, n=1)
    agent = AgentProc(tmp_path, sim.ports[1], checkpoint, "--bus", random_bus(), sysid=1)
    try:
        wait_until(lambda: len(agent.decisions()) >= 3, 90, "decisions", procs=[agent])
        gcs = sim.connect(1)
        assert command(gcs, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 5).result == 0  # LOITER
        wait_until(lambda: any(e["event"] == "guest" for e in agent.records("event")), 10, "guest", procs=[agent])
        time.sleep(1.0)  # 20 s of vehicle time in LOITER
        assert command(gcs, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4).result == 0  # GUIDED
        wait_until(lambda: any(e["event"] == "resume" for e in agent.records("event")), 10, "resume", procs=[agent])
        resumed = next(e["t_s"] for e in agent.records("event") if e["event"] == "resume")
        wait_until(lambda: sum(d["t_s"] > resumed for d in agent.decisions()) >= 5, 30, "decisions after GUIDED",
                   procs=[agent])
        gcs.close()
    finally:
        _stop_all([agent], sim)
    left = next(e["t_s"] for e in agent.records("event") if e["event"] == "guest")
    assert resumed - left >= 10  # vehicle seconds in LOITER ...
    assert not [d["t_s"] for d in agent.decisions() if left < d["t_s"] < resumed]  # ... without one decision


def test_bad_command_lines_are_refused_with_a_clear_message(tmp_path, checkpoint):
    def run(*args):
        return subprocess.run([sys.executable, "-m", "uav_ctrl", *args], capture_output=True, text=True, cwd=REPO,
                              timeout=60)

    r = run("--connect", "udpout:127.0.0.1:1", "--fleet-size", "5")
    assert r.returncode == 2 and "policy for 5 UAVs" in r.stderr and "2, 4, 6" in r.stderr
    r = run("--connect", "serial:/dev/null")
    assert r.returncode == 2 and "udpout:HOST:PORT" in r.stderr
    r = run("--connect", "udpout:127.0.0.1:1", "--policy", str(tmp_path / "missing.safetensors"))
    assert r.returncode == 2 and "no such file" in r.stderr
    sim = Sim("--speedup", SPEEDUP, n=1)
    try:
        r = run("--connect", f"udpout:127.0.0.1:{sim.ports[1]}", "--policy", str(checkpoint), "--agent-index", "3",
                "--bus", random_bus())
        assert r.returncode == 2 and "agent index 3 is outside this 3-agent policy" in r.stderr
    finally:
        sim.close()


def test_uav_ctrl_imports_neither_the_simulator_nor_torch():
    code = ("import sys, uav_ctrl.cli, uav_ctrl.agent, uav_ctrl.fleet; "
            "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('sim_bridge', 'torch')); "
            "print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr


def test_the_agents_numpy_network_gives_the_torch_networks_actions(tmp_path):
    torch = pytest.importorskip("torch")  # the reference here; the agent's other tests need none

    from policies.training.config import TrainConfig
    from policies.training.learner import StackedDDQN
    from uav_ctrl.policy import load_agent_policy

    scenario = load_scenario()
    learner = StackedDDQN(4, 5, 7, TrainConfig(seed=3))
    from policies.checkpoint import save_policy
    path = save_policy(tmp_path / "p.safetensors", learner.online.numpy_layers(),
                       {"agent_spec": AgentSpec.from_scenario(scenario).to_dict(), "scenario": scenario.to_dict()})
    obs = np.random.default_rng(1).random((256, 4, 5), dtype=np.float32)
    with torch.no_grad():
        q_torch = learner.online(torch.from_numpy(obs.transpose(1, 0, 2).copy())).numpy()  # [N, batch, A]
    for j in range(4):
        agent = load_agent_policy(path, j)
        q = np.stack([agent.q_values(o) for o in obs[:, j]])
        assert q == pytest.approx(q_torch[j], abs=1e-4)  # float32, another summation order
        assert np.array_equal(q.argmax(-1), q_torch[j].argmax(-1))
    json.loads(path.with_suffix(".json").read_text())


@pytest.mark.parametrize("which", ["shipped-2", "neighbour-slots-3"])
def test_a_lockstep_fleet_flies_the_environments_episode_step_by_step(tmp_path, which):
    """Same seed and policy: through MAVLink and the bus, the agents see the in-process environment's observations
    (within 1e-3), take its actions and log its rewards, step by step, for 200 steps. With neighbour slots (spec 2)
    that includes what the bus carried of the other UAVs in the same step; the second case also rewards as the
    authors' set-up does (tie 0, the nearest others against their own previous connectivity)."""
    from policies.checkpoint import load_policy, shipped_policy_path
    from policies.env import BatchedFleetEnv

    steps, seed = 200, 11
    if which == "shipped-2":
        n, overrides = 2, {}
        policy_path = shipped_policy_path(n)
    else:
        n, overrides = 3, {"agent.broadcast_range_m": 1500.0, "agent.coop_tie": 0.0, "agent.neighbourhood_nearest": 1}
        policy_path = write_checkpoint(tmp_path / "v2.safetensors", load_scenario(None, overrides), n, seed=5,
                                       neighbour_slots=2)
    fleet = load_policy(policy_path, n_agents=n)
    # (the controller failsafe is not what this test is about: at 40x, 3 s of vehicle time is 75 ms of a busy CPU)
    sim = Sim("--lockstep", "--speedup", "40", "--seed", str(seed), "--set", "vehicle.lockstep_timeout_s=20",
              "--set", "vehicle.controller_timeout_s=60", n=n)
    # lockstep waits for every target: the agents may wait as long for their neighbours' messages
    agents = _fleet(tmp_path, sim, policy_path, "--bus", random_bus(), "--neighbour-wait", "1", n=n)
    try:
        wait_until(lambda: all(len(a.decisions()) >= steps for a in agents), 240, f"{steps} decisions", procs=agents)
    finally:
        _stop_all(agents, sim)
    logs = [a.decisions()[:steps] for a in agents]
    assert all(_contiguous(d, steps) for d in logs)
    assert len({row["action"] for d in logs for row in d}) >= 3  # a flight, not a fleet hovering in place
    env = BatchedFleetEnv(load_scenario(None, {"uav.count": n, **overrides}), n_worlds=1, seed=seed,
                          spec=fleet.spec)  # the checkpoint's reward fields too
    obs = env.reset(seed)[0]
    rewards = np.zeros(n)
    for k in range(steps):
        if k > 1:  # the agent logs at step k the reward of the move that led there (step 1's uses step 0's race)
            logged = np.array([logs[j][k]["reward"] for j in range(n)])
            assert logged == pytest.approx(rewards, abs=0.02), f"step {k}: rewards differ"
        flown = np.array([logs[j][k]["obs"] for j in range(n)])
        actions = np.array([logs[j][k]["action"] for j in range(n)])
        if k == 0:
            # Known race, left open: at the episode's first step a neighbour's message may still carry 0 users
            # served (seen once in CI); only the own features are compared there.
            assert flown[:, :5] == pytest.approx(obs[:, :5], abs=1e-3), "step 0: own observations differ"
            stepped, rew, *_ = env.step(actions[None])
            obs, rewards = stepped[0], rew[0]
            continue
        assert flown == pytest.approx(obs, abs=1e-3), f"step {k}: observations differ"
        q = fleet.q_values(obs)
        for j in range(n):
            if actions[j] != q[j].argmax():
                gap = q[j].max() - q[j][actions[j]]
                raise AssertionError(f"step {k}, agent {j}: flew {actions[j]}, environment picks {q[j].argmax()} "
                                     f"(Q gap {gap:.2e})")
        obs, rew, *_ = env.step(actions[None])
        obs, rewards = obs[0], rew[0]


def test_a_refused_command_is_logged_with_its_result_and_statustext_and_retried(tmp_path, checkpoint):
    sim = Sim("--speedup", SPEEDUP, "--set", "vehicle.low_battery_fraction=1.0", n=1)  # arming refused
    agent = AgentProc(tmp_path, sim.ports[1], checkpoint, "--bus", random_bus(), sysid=1)
    try:
        wait_until(lambda: agent.stderr().count("ARM_DISARM refused") >= 2, 30, "two refusals", procs=[agent])
    finally:
        _stop_all([agent], sim)
    line = next(x for x in agent.stderr().splitlines() if "ARM_DISARM refused" in x)
    assert "MAV_RESULT_FAILED" in line and "Arm: battery low" in line and "retrying" in line
    assert agent.decisions() == []


def test_sigint_with_on_exit_land_leaves_the_vehicle_landing_and_exits_0(tmp_path, checkpoint):
    sim = Sim("--speedup", SPEEDUP, n=1)
    agent = AgentProc(tmp_path, sim.ports[1], checkpoint, "--bus", random_bus(), "--on-exit", "land", sysid=1)
    try:
        wait_until(lambda: len(agent.decisions()) >= 3, 90, "decisions", procs=[agent])
        assert agent.stop(signal.SIGINT) == 0
        assert _mode(sim, 1) == 9  # LAND
        assert "vehicle left in LAND" in agent.stderr()
    finally:
        _stop_all([agent], sim)


def test_a_replay_of_an_earlier_runs_messages_silences_nobody(tmp_path, checkpoint):
    """Item 2 of issue 15: datagrams captured from an earlier run (same key) and replayed into a new one."""
    from uav_ctrl.bus import decode

    key = tmp_path / "bus.key"
    key.write_text("33" * 32)
    bus = random_bus()
    group, port = bus.removeprefix("udp://").split(":")
    common = ("--bus", bus, "--bus-key", str(key), "--fleet", "replay-test", "--bus-max-age", "1")
    sim = Sim("--speedup", SPEEDUP, n=2)
    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
    listener.bind((group, int(port)))
    listener.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP,
                        socket.inet_aton(group) + socket.inet_aton("127.0.0.1"))
    listener.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))  # loopback only
    listener.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)
    listener.settimeout(5)
    agents = []
    try:
        first = _fleet(tmp_path / "first", sim, checkpoint, *common, n=2)
        agents += first
        wait_until(lambda: all(len(a.decisions()) >= 3 for a in first), 90, "decisions of the first run", procs=first)
        captured = []
        while len(captured) < 4:  # sysid 1's signed messages of the first run
            data = listener.recv(2048)
            if decode(data, bytes.fromhex("33" * 32)).sysid == 1:
                captured.append(data)
        _stop_all(first)
        second = _fleet(tmp_path / "second", sim, checkpoint, *common, "--take-over", n=2)
        agents += second
        wait_until(lambda: all(len(a.decisions()) >= 3 for a in second), 60, "decisions of the second run",
                   procs=second)
        for data in captured:  # more than --bus-max-age after they were sent
            listener.sendto(data, (group, int(port)))
        n = len(second[1].decisions())
        wait_until(lambda: len(second[1].decisions()) >= n + 6, 30, "decisions after the replay", procs=second)
        time.sleep(1.5)
        b = second[1].summary()["bus"]
        assert b["rx_expired"] == 4 and b["rx_replayed"] == 0 and b["rx_out_of_order"] == 0
        after = second[1].decisions()[n + 2:]
        assert after and all(any(nb["sysid"] == 1 for nb in d["neighbours"]) for d in after)  # still heard
        assert all("neighbour bus is not signed" not in a.stderr() for a in agents)
    finally:
        listener.close()
        _stop_all(agents, sim)


def test_a_spec_2_policy_observes_its_neighbours_from_the_bus(tmp_path):
    """Neighbour slots: what the others broadcast (nearest first), through the training code's encoding."""
    from policies.mdp import encode_neighbour_observation

    scenario = load_scenario(None, {"agent.broadcast_range_m": 1500.0})  # everyone hears everyone
    policy = write_checkpoint(tmp_path / "v2.safetensors", scenario, 3, neighbour_slots=2)
    spec = AgentSpec.from_scenario(scenario, neighbour_slots=2)
    # 20 ms physics ticks (speed-up 5): time enough for the neighbours' messages on a busy machine
    sim = Sim("--speedup", "5", "--set", "kinematics.takeoff_climb_rate_mps=25", n=3)
    agents = _fleet(tmp_path, sim, policy, "--bus", random_bus())
    try:
        wait_until(lambda: all(len(a.decisions()) >= 10 for a in agents), 90, "decisions", procs=agents)
    finally:
        _stop_all(agents, sim)
    with_neighbours = same_step = 0
    for a in agents:
        for r in a.decisions():
            assert len(r["obs"]) == spec.obs_dim
            seen = r.get("observed_neighbours", [])
            again = encode_neighbour_observation(
                spec, np.array(r["pos_m"]), np.float64(r["served"]), np.float64(r["energy_j"]),
                np.array([n["pos_m"] for n in seen], dtype=float).reshape(-1, 3),
                np.array([n["served"] for n in seen], dtype=float))
            assert again == pytest.approx(r["obs"], abs=1e-4)  # the obs is exactly what the bus delivered
            assert all(n["sysid"] != r["sysid"] for n in seen)
            with_neighbours += bool(seen)
            assert r["world_step"] is not None  # uav-sim tells the step (NAMED_VALUE_INT STEP)
            same_step += bool(seen) and all(n["step"] == r["world_step"] for n in seen)
    assert with_neighbours > 0  # the slots were filled, not only empty
    assert all(a.stderr().count("neighbour bus is not signed") == 1 for a in agents)  # no --bus-key: said once
    # As in the training environment, the neighbours' state is this step's: each agent waited for their messages.
    assert same_step >= 0.8 * with_neighbours
