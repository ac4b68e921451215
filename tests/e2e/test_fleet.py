"""``uav-fleet up``: its summary and plots from a real ``uav-sim`` record, the whole fleet as real processes over
loopback (simulator, agents, multicast bus), a child that dies mid-flight, and options refused before anything
starts."""

from __future__ import annotations

import json
import os
import random
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread
from pymavlink import mavutil

from policies.checkpoint import load_policy, save_policy, shipped_policy_path
from sim_bridge.world import load_scenario
from tests.support.mavsim import REPO, Sim, free_base_port, guided_takeoff, processes_mentioning, wait_for
from uav_ctrl.fleet import main
from uav_ctrl.fleet.jsonl import read_jsonl
from uav_ctrl.fleet.plan import DEFAULT_BASE_PORT, make_plan, parser
from uav_ctrl.fleet.plots import split_users, write_plots
from uav_ctrl.fleet.summary import episode_rows, fleet_figures

pytestmark = pytest.mark.xdist_group("fleet")  # one worker: some of these use the launcher's default port block
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
ENV = {**os.environ, "PYTHONPATH": str(REPO)}


def _assert_png(path: Path) -> None:
    assert path.read_bytes()[:8] == PNG_SIGNATURE, f"{path} is not a PNG"
    image = imread(path)
    assert image.shape[0] > 200 and image.shape[1] > 200
    assert float(np.std(image[..., :3])) > 0.01, f"{path} is blank"


def _policy_for(n: int, path: Path) -> Path:
    """A real policy for ``n`` UAVs: the first ``n`` trained networks of the shipped 6-UAV checkpoint."""
    shipped = load_policy(shipped_policy_path(6))
    meta = {k: v for k, v in shipped.metadata.items()
            if k not in ("format", "format_version", "spec_version", "n_agents", "layer_sizes", "agent_index")}
    meta["scenario"] = {**meta["scenario"], "uav": {**meta["scenario"]["uav"], "count": n}}
    return save_policy(path, [(w[:n], b[:n]) for w, b in shipped.layers], meta)


def _fleet_cmd(out: Path, *args: str, bus: str | None = None) -> list[str]:
    # By default a multicast group port of its own, so that no other test's agents hear this fleet.
    bus = bus or f"udp://239.255.76.68:{random.randrange(20000, 60000)}"
    return [sys.executable, "-m", "uav_ctrl.fleet", "up", "--out", str(out), "--bus", bus, "--no-status", *args]


# -- (1) summary and plots from a real record ------------------------------------------------------------------
def test_summary_figures_and_plots_come_from_a_real_uav_sim_record(tmp_path):
    record = tmp_path / "record.jsonl"
    sim = Sim("--speedup", "20", "--record", str(record), n=2)
    try:
        conns = {sysid: sim.connect(sysid) for sysid in (1, 2)}
        starts = {}
        for sysid, conn in conns.items():
            guided_takeoff(conn, 210.0)
            starts[sysid] = wait_for(conn, "LOCAL_POSITION_NED")
        # Take control at the start position (that releases the episode), then fly apart and up, as agents would.
        deadline = time.monotonic() + 40
        rows: list[dict] = []
        while len([r for r in rows if r["step"] >= 1]) < 25:
            assert time.monotonic() < deadline, f"only {len(rows)} record rows"
            released = bool(rows)
            for sysid, conn in conns.items():
                p = starts[sysid]
                dx = (60.0 if p.x < 500 else -60.0) if released else 0.0
                conn.mav.set_position_target_local_ned_send(0, sysid, 1, mavutil.mavlink.MAV_FRAME_LOCAL_NED, 3576,
                                                            p.x + dx, p.y, -240.0 if released else p.z,
                                                            0, 0, 0, 0, 0, 0, 0, 0)
                while conn.recv_match(blocking=False) is not None:
                    pass
            time.sleep(0.05)
            rows = read_jsonl(record)[0]
        for conn in conns.values():
            conn.close()
    finally:
        sim.close()

    rows, bad = read_jsonl(record)
    assert bad == 0
    rows = episode_rows(rows)
    steps = [r for r in rows if r["step"] >= 1]
    figures = fleet_figures(rows)
    assert figures["steps"] == len(steps) >= 25
    assert figures["bits"] == pytest.approx(sum(r["bits"] for r in steps))
    assert figures["energy_j"] == pytest.approx(sum(r["energy_j"] for r in steps))
    assert figures["energy_j"] > 0
    assert figures["ee_bpj"] == pytest.approx(figures["bits"] / figures["energy_j"])
    assert figures["outage"] == pytest.approx(np.mean([r["outage"] for r in steps]))
    first10 = fleet_figures(rows, max_step=10)  # what the launcher counts for a 10-step episode
    assert first10["steps"] == 10
    assert first10["energy_j"] == pytest.approx(sum(r["energy_j"] for r in steps if r["step"] <= 10))

    if any("users" in r for r in rows):  # the record carries the users' positions: static ones never move
        static, mobile = split_users(rows)
        users = load_scenario().users
        assert (len(static), len(mobile)) == (users.static_count, users.mobile_count)
    plots = write_plots(rows, tmp_path / "plots")
    assert sorted(plots) == ["3d", "ee_outage", "top"]
    for path in plots.values():
        _assert_png(path)

    # The baselines' world is this one: policies.fleet_queries.same_world's users walk as uav-sim's did (0.1 m: the
    # record's
    # rounding), so the EE plot compares the fleet with random and grid on the same users.
    from policies.fleet_queries.same_world import main as same_world

    out = tmp_path / "baselines.json"
    assert same_world(["--steps", "20", "--json", str(out)]) == 0
    baselines = json.loads(out.read_text())
    assert set(baselines) == {"random", "grid"} and len(baselines["grid"]["steps"]) == 20
    from policies.env import BatchedFleetEnv

    env = BatchedFleetEnv(load_scenario(None, {"uav.count": 2}), n_worlds=1, seed=0)
    env.reset(0)
    for _ in range(20):
        env.step(np.full((1, 2), 6))  # any moves: the users walk the same
    row20 = next(r for r in rows if r["step"] == 20)
    recorded = np.array([row20["users"]["x_m"], row20["users"]["y_m"]])
    assert np.abs(env.world.user_xy_m[0] - recorded).max() <= 0.051
    _assert_png(write_plots(rows, tmp_path / "with_baselines", baselines)["ee_outage"])


# -- (2) the real fleet, end to end --------------------------------------------------------------------------
def test_fleet_up_flies_three_agents_and_writes_the_run_folder_then_leaves_no_process(tmp_path):
    policy = _policy_for(3, tmp_path / "n3.safetensors")
    out = tmp_path / "run"
    base = free_base_port(3)
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # a ground station listening, as QGroundControl on 14550
    gcs.bind(("127.0.0.1", 0))
    gcs.settimeout(0.5)
    done = subprocess.run(_fleet_cmd(out, "--uavs", "3", "--duration", "20", "--speedup", "20", "--policy",
                                     str(policy), "--base-port", str(base),
                                     "--gcs", f"udp:127.0.0.1:{gcs.getsockname()[1]}"),
                          capture_output=True, text=True, timeout=150, cwd=REPO, env=ENV)
    assert done.returncode == 0, done.stderr
    assert "completed" in done.stdout
    parser = mavutil.mavlink.MAVLink(None)
    heard, sources = set(), set()
    try:
        while True:
            data, source = gcs.recvfrom(4096)
            sources.add(source)
            for msg in parser.parse_buffer(data) or []:
                heard.add(msg.get_srcSystem())
    except TimeoutError:
        pass
    finally:
        gcs.close()
    assert heard == {1, 2, 3}  # every vehicle streamed to the ground station too ...
    assert len(sources) == 1  # ... from the fleet's one ground-station endpoint

    summary = json.loads((out / "summary.json").read_text())
    run = summary["run"]
    assert run["outcome"] == "completed" and run["uavs"] == 3 and run["steps"] == 20
    assert set(run["exit_codes"]) == {"uav-sim", "agent-1", "agent-2", "agent-3"}
    assert all(code == 0 for code in run["exit_codes"].values()), run["exit_codes"]

    rows = [r for r in read_jsonl(out / "record.jsonl")[0] if 1 <= r["step"] <= 20]
    assert len(rows) == 20
    fleet = summary["fleet"]
    assert fleet["steps"] == 20
    assert set(fleet["baselines"]) == {"random", "grid"} and all(b["ee_bpj"] > 0 for b in fleet["baselines"].values())
    assert summary["tlogs"] == [f"tlogs/vehicle-{j}.tlog" for j in (1, 2, 3)]
    assert fleet["bits"] == pytest.approx(sum(r["bits"] for r in rows))
    assert fleet["energy_j"] == pytest.approx(sum(r["energy_j"] for r in rows))
    assert fleet["ee_bpj"] == pytest.approx(fleet["bits"] / fleet["energy_j"])
    assert fleet["outage"] == pytest.approx(np.mean([r["outage"] for r in rows]))

    assert sorted(a["sysid"] for a in summary["agents"]) == [1, 2, 3]
    for agent in summary["agents"]:
        j = agent["agent_index"]
        decisions = [d for d in read_jsonl(out / "agents" / f"agent-{j + 1}.jsonl")[0] if d.get("type") == "decision"]
        assert agent["decisions"] >= 1 and decisions, f"agent {j} never decided"
        assert {d["sysid"] for d in decisions} == {agent["sysid"]}
        assert (out / "agents" / f"agent-{j + 1}.summary.json").is_file()
        assert agent["exit_code"] == 0 and "missed" in agent
    for name in ("trajectories_top.png", "trajectories_3d.png", "ee_outage.png"):
        _assert_png(out / "plots" / name)
    assert summary["missing"] == [] or summary["missing"] == [
        "users in plots/trajectories_top.png (the record has no user positions)"]
    for name in ("uav-sim.log", "agent-1.log", "agent-2.log", "agent-3.log"):
        assert (out / "logs" / name).is_file()
    assert summary["tlogs"] == [f"tlogs/vehicle-{s}.tlog" for s in (1, 2, 3)]
    tlog = mavutil.mavlink_connection(str(out / summary["tlogs"][1]))
    kinds = set()
    while (msg := tlog.recv_match()) is not None:
        kinds.add(msg.get_type())
    assert {"HEARTBEAT", "LOCAL_POSITION_NED", "NAMED_VALUE_INT", "SET_POSITION_TARGET_LOCAL_NED"} <= kinds

    assert processes_mentioning(str(out)) == []
    for i in range(3):  # the vehicles' ports are free again
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", base + 10 * i))


def _command_lines() -> list[str]:
    """Every process's command line on this host, as `ps` shows them to any user."""
    lines = []
    for entry in Path("/proc").iterdir():
        try:
            lines.append((entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace"))
        except OSError:
            continue
    return lines


def test_fleet_up_with_bus_mqtt_runs_a_private_broker_whose_password_no_command_line_shows(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen(_fleet_cmd(out, "--uavs", "2", "--duration", "10", "--speedup", "20", "--base-port",
                                       str(free_base_port(2)), bus="mqtt"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO, env=ENV)
    try:
        _wait_for_decision(proc, out / "agents" / "agent-2.jsonl")
        password = (out / "broker" / "agent.password").read_text().strip()
        key = (out / "bus.key").read_text().strip()
        shown = [line for line in _command_lines() if password in line or key in line]
        stdout, stderr = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, stderr
    assert len(password) >= 16 and len(key) == 64 and shown == []  # ps shows neither the password nor the key
    for secret in (out / "broker" / "agent.password", out / "bus.key"):
        assert secret.stat().st_mode & 0o777 == 0o600, f"{secret} is readable by others"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["run"]["exit_codes"]["mosquitto"] == 0
    assert summary["run"]["bus"].startswith("mqtt://fleet@127.0.0.1:")
    for agent in summary["agents"]:
        assert agent["decisions"] >= 1
        assert agent["bus"]["connects"] >= 1 and agent["bus"]["rx_accepted"] >= 1  # they heard each other
        assert agent["bus"]["rx_unsigned"] == 0 and agent["fleet"] == summary["run"]["fleet"]
    config = (out / "broker" / "mosquitto.conf").read_text()
    assert "allow_anonymous false" in config and "listener" in config and "127.0.0.1" in config
    for name in ("summary.json", "logs/agent-1.log", "logs/mosquitto.log", "logs/agent-2.log"):
        assert password not in (out / name).read_text(), f"{name} holds the password"
    assert processes_mentioning(str(out)) == []


def test_fleet_up_flies_vehicles_that_are_already_running_and_lists_what_it_lacks(tmp_path):
    sim = Sim("--speedup", "20", n=2)
    out = tmp_path / "run"
    try:
        vehicles = ",".join(f"udpout:127.0.0.1:{sim.ports[s]}" for s in sorted(sim.ports))
        done = subprocess.run(_fleet_cmd(out, "--vehicles", vehicles, "--duration", "8"),
                              capture_output=True, text=True, timeout=120, cwd=REPO, env=ENV)
    finally:
        sim.close()
    assert done.returncode == 0, done.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["record"] is None and not (out / "record.jsonl").exists()
    assert all(v is None for v in summary["fleet"].values())
    assert {"fleet.ee_bpj", "fleet.outage", "fleet.energy_j", "plots/ee_outage.png"} <= set(summary["missing"])
    assert sorted(a["sysid"] for a in summary["agents"]) == [1, 2]
    assert all(a["decisions"] >= 8 for a in summary["agents"])
    for name in ("trajectories_top.png", "trajectories_3d.png"):  # drawn from the agents' own positions
        _assert_png(out / "plots" / name)
    assert summary["run"]["vehicles"] == vehicles.split(",")
    assert processes_mentioning(str(out)) == []


def test_two_fleets_started_at_once_on_one_host_never_hear_each_other(tmp_path):
    """Item 1 of issue 15: `uav-fleet up --uavs 2` and `--uavs 3` at once, on the default bus."""
    runs = {2: tmp_path / "two", 3: tmp_path / "three"}
    policy3 = _policy_for(3, tmp_path / "n3.safetensors")
    procs = {}
    for n, out in runs.items():
        extra = ["--policy", str(policy3)] if n == 3 else []
        procs[n] = subprocess.Popen(_fleet_cmd(out, "--uavs", str(n), "--duration", "20", "--speedup", "20",
                                               "--base-port", str(free_base_port(n)), *extra,
                                               bus="udp"),
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO, env=ENV)
    try:
        results = {n: proc.communicate(timeout=180) for n, proc in procs.items()}
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
    summaries = {n: json.loads((out / "summary.json").read_text()) for n, out in runs.items()}
    assert summaries[2]["run"]["fleet"] != summaries[3]["run"]["fleet"]
    assert summaries[2]["run"]["bus"] != summaries[3]["run"]["bus"]  # a multicast group of its own
    for n, summary in summaries.items():
        assert procs[n].returncode == 0, results[n][1]
        assert summary["run"]["outcome"] == "completed"
        assert summary["run"]["bus_key"].startswith("bus.key")  # signed by default, with a key of the run's own
        assert (runs[n] / "bus.key").stat().st_mode & 0o777 == 0o600
        for agent in summary["agents"]:
            bus = agent["bus"]
            refused = {k: bus[f"rx_{k}"] for k in ("replayed", "forged", "unsigned", "expired", "out_of_order",
                                                   "malformed", "implausible", "other_fleet")}
            assert not any(refused.values()), f"fleet of {n}, agent {agent['sysid']} refused {refused}"
            assert bus["rx_accepted"] >= 10
            heard = {nb["sysid"] for d in read_jsonl(runs[n] / agent["files"]["decision_log"])[0]
                     if d.get("type") == "decision" for nb in d["neighbours"]}
            assert heard <= set(range(1, n + 1)) - {agent["sysid"]}
    for out in runs.values():
        assert processes_mentioning(str(out)) == []


def test_a_vehicle_taken_from_its_agent_ends_the_run_degraded_saying_which_and_why(tmp_path):
    """Item 5 of issue 15: a ground station switches vehicle 2 to BRAKE mid-episode; the run must not say
    "completed"."""
    out = tmp_path / "run"
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.settimeout(0.5)
    proc = subprocess.Popen(_fleet_cmd(out, "--uavs", "2", "--duration", "40", "--speedup", "10", "--base-port",
                                       str(free_base_port(2)), "--gcs", f"udp:127.0.0.1:{gcs.getsockname()[1]}"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO, env=ENV)
    try:
        record = out / "record.jsonl"
        deadline = time.monotonic() + 90
        while not (record.is_file() and any(r.get("step", 0) >= 5 for r in read_jsonl(record)[0])):
            assert proc.poll() is None and time.monotonic() < deadline, "the episode did not reach step 5"
            time.sleep(0.2)
        mav = mavutil.mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        vehicle2 = None
        while vehicle2 is None:  # vehicle 2's stream to the ground station: answer where it comes from
            data, addr = gcs.recvfrom(4096)
            if any(m.get_srcSystem() == 2 for m in mav.parse_buffer(data) or []):
                vehicle2 = addr
        brake = mavutil.mavlink.MAVLink_command_long_message(
            2, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0, mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 17,
            0, 0, 0, 0, 0)
        for _ in range(3):
            gcs.sendto(brake.pack(mav), vehicle2)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        gcs.close()
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 3, stderr  # degraded (README: exit status)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["run"]["outcome"] == "degraded"
    [gap] = summary["not_commanded"]
    assert gap["sysid"] == 2 and gap["final_mode"] == "BRAKE" and 20 <= gap["steps_not_commanded"] <= 35
    assert any("BRAKE" in why for why in gap["why"]), gap
    assert "vehicle 2 (agent 2) was not commanded" in stdout and "degraded" in stdout
    by_sysid = {a["sysid"]: a for a in summary["agents"]}
    assert by_sysid[1]["steps_not_commanded"] == 0 and by_sysid[2]["steps_not_commanded"] > 0
    assert isinstance(summary["fleet"]["late_targets"], int)
    assert processes_mentioning(str(out)) == []


def _wait_for_decision(proc: subprocess.Popen, log: Path, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not (log.is_file() and '"decision"' in log.read_text()):
        assert proc.poll() is None, f"uav-fleet exited: {proc.communicate()[1]}"
        assert time.monotonic() < deadline, f"no decision in {log}"
        time.sleep(0.2)


def test_ctrl_c_stops_the_agents_first_so_the_vehicles_are_left_in_brake_and_keeps_the_run(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen(_fleet_cmd(out, "--uavs", "2", "--duration", "600", "--speedup", "20", "--base-port",
                                       str(free_base_port(2))),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO, env=ENV)
    try:
        _wait_for_decision(proc, out / "agents" / "agent-2.jsonl")
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 128 + signal.SIGINT, stderr
    assert "interrupted" in stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["run"]["outcome"] == "interrupted"
    assert all(code == 0 for code in summary["run"]["exit_codes"].values()), summary["run"]["exit_codes"]
    assert 1 <= summary["fleet"]["steps"] < 600
    last = read_jsonl(out / "record.jsonl")[0][-1]  # the simulator outlived the agents and saw them brake
    assert [v["mode"] for v in last["vehicles"]] == ["BRAKE", "BRAKE"]
    assert processes_mentioning(str(out)) == []


def test_an_agent_that_dies_mid_flight_is_named_with_its_last_lines_and_the_rest_are_stopped(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen(_fleet_cmd(out, "--uavs", "2", "--duration", "600", "--speedup", "20", "--base-port",
                                       str(free_base_port(2))),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO, env=ENV)
    try:
        log = out / "agents" / "agent-2.jsonl"
        _wait_for_decision(proc, log)
        victims = processes_mentioning(f"--log {log}")
        assert len(victims) == 1
        os.kill(victims[0], signal.SIGKILL)
        _, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 1
    assert f"agent-2 (pid {victims[0]}) stopped early (killed by SIGKILL)" in stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["run"]["outcome"] == "failed" and "agent-2" in summary["run"]["failure"]
    assert summary["run"]["exit_codes"]["agent-1"] == 0 and summary["run"]["exit_codes"]["uav-sim"] == 0
    assert processes_mentioning(str(out)) == []


# -- (3) bad options are refused before anything starts --------------------------------------------------------
@pytest.fixture
def busy_udp_port():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    yield s.getsockname()[1]
    s.close()


def _refused(capsys, tmp_path, *argv: str) -> str:
    out = tmp_path / "never"
    assert main(["up", "--out", str(out), *argv]) == 2
    assert not out.exists()  # nothing started, nothing written
    return capsys.readouterr().err


@pytest.mark.parametrize(("argv", "expected"), [
    (["--uavs", "3"], ["--uavs 3", "shipped fleet sizes: [2, 4, 6"]),
    (["--uavs", "0"], ["--uavs 0", "1..255"]),
    (["--speedup", "0"], ["--speedup"]),
    (["--speedup", "nan"], ["--speedup", "positive"]),
    (["--duration", "-5"], ["--duration", "positive"]),
    (["--duration", "0.5"], ["--duration", "one decision step"]),
    (["--bus", "ftp://broker:21"], ["--bus ftp://broker:21", "mqtt"]),
    (["--vehicles", "serial:/dev/ttyUSB0"], ["--vehicles", "udpout:HOST:PORT"]),
    (["--vehicles", "udpout:127.0.0.1:14550", "--lockstep"], ["--lockstep", "--vehicles"]),
    (["--vehicles", "udpout:127.0.0.1:14550,udpout:127.0.0.1:14560", "--uavs", "4"], ["--vehicles names 2"]),
    (["--base-port", "80"], ["--base-port 80", "allowed: 1024.."]),
    (["--gcs", "127.0.0.1"], ["--gcs", "udp:HOST:PORT"]),
    (["--sitl", "/nonexistent/arducopter"], ["--sitl /nonexistent/arducopter", "not an executable", "./waf copter"]),
    (["--sitl", sys.executable, "--lockstep"], ["--lockstep cannot be used with --sitl"]),
    (["--sitl", sys.executable, "--vehicles", "udpout:127.0.0.1:14550"], ["--vehicles cannot be used with --sitl"]),
    (["--sitl", sys.executable, "--gcs", "udp:127.0.0.1:14550", "--gcs", "udp:127.0.0.1:14551"], ["give --gcs once"]),
    (["--sitl", sys.executable, "--sitl-defaults", "/nonexistent.parm"], ["--sitl-defaults /nonexistent.parm"]),
    (["--payload", "udpout:127.0.0.1:14550"], ["--payload", "give --vehicles too"]),
    (["--vehicles", "udpout:127.0.0.1:14550,udpout:127.0.0.1:14560", "--payload", "tcp:127.0.0.1:5762"],
     ["--payload names 1 links", "2 UAVs"]),
])
def test_bad_options_are_refused_naming_the_option(capsys, tmp_path, argv, expected):
    err = _refused(capsys, tmp_path, *argv)
    for text in expected:
        assert text in err


def test_bad_files_and_a_busy_port_are_refused_naming_the_option(capsys, tmp_path, busy_udp_port):
    assert "--policy" in _refused(capsys, tmp_path, "--policy", str(tmp_path / "missing.safetensors"))
    p6 = shipped_policy_path(6)
    err = _refused(capsys, tmp_path, "--uavs", "4", "--policy", str(p6))
    assert "--uavs 4" in err and "policy for 6 UAVs" in err
    short = tmp_path / "short.key"
    short.write_bytes(b"abc")
    assert "--bus-key" in _refused(capsys, tmp_path, "--bus-key", str(short))
    assert "--signing-key" in _refused(capsys, tmp_path, "--signing-key", str(short))
    err = _refused(capsys, tmp_path, "--uavs", "2", "--base-port", str(busy_udp_port))
    assert f"--base-port {busy_udp_port}" in err and "in use" in err
    taken = tmp_path / "taken"
    taken.mkdir()
    (taken / "summary.json").write_text("{}")
    assert main(["up", "--out", str(taken)]) == 2
    assert "--out" in capsys.readouterr().err and (taken / "summary.json").read_text() == "{}"


def test_a_busy_default_port_block_is_replaced_by_a_free_one_and_said(tmp_path):
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", DEFAULT_BASE_PORT))
    except OSError:
        pass  # already taken by someone else: just as busy
    try:
        plan = make_plan(parser().parse_args(["up", "--uavs", "2", "--out", str(tmp_path / "run")]))
    finally:
        s.close()
    assert plan.base_port != DEFAULT_BASE_PORT
    assert any(f"--base-port {plan.base_port}" in note for note in plan.notes)


def test_a_port_block_taken_between_the_plan_and_uav_sims_bind_is_left_for_the_next_free_one(tmp_path):
    """Two `uav-fleet up` started at once both found the default block free; the second's uav-sim then failed."""
    from uav_ctrl.fleet.run import FleetRun

    out = tmp_path / "run"
    plan = make_plan(parser().parse_args(["up", "--uavs", "2", "--duration", "5", "--speedup", "20", "--no-status",
                                          "--bus", f"udp://239.255.76.68:{random.randrange(20000, 60000)}",
                                          "--out", str(out)]))
    assert plan.base_port_auto
    thief = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the other launcher's uav-sim, a moment earlier
    thief.bind(("127.0.0.1", plan.base_port + 10))
    try:
        assert FleetRun(plan).run() == 0
    finally:
        thief.close()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["run"]["outcome"] == "completed" and summary["run"]["base_port"] > plan.base_port
    assert (out / "logs" / "uav-sim.attempt-1.log").is_file()  # the failed start's log is kept beside
    assert processes_mentioning(str(out)) == []


def test_a_long_take_off_is_not_taken_for_a_stall():
    """At speed-up 1 a real climb to 210 m takes longer than the stall limit: the release is progress."""
    from uav_ctrl.fleet.run import _Watchdog

    watchdog = _Watchdog(deploy_deadline=1000.0, stall_s=30.0, t0=0.0)
    assert watchdog.check(0, False, 0.0) is None
    assert watchdog.check(0, True, 70.0) is None  # step 0 arrives 70 s after the start
    assert watchdog.check(0, True, 99.0) is None
    assert "no new step for 31 s (at step 0)" in watchdog.check(0, True, 101.0)
    assert "did not all deploy" in _Watchdog(deploy_deadline=10.0, stall_s=30.0, t0=0.0).check(0, False, 11.0)


def test_a_skipped_decision_is_missed_but_lost_control_is_not_commanded():
    from uav_ctrl.fleet.summary import command_report

    def log(steps):
        return [{"type": "decision", "world_step": k} for k in steps]

    def rows(brake_from=None):
        return [{"step": k, "vehicles": [{"sysid": 1, "mode": "BRAKE" if brake_from is not None and k >= brake_from
                                          else "GUIDED"}]} for k in range(0, 21)]

    everything = range(20)
    assert command_report(0, 1, log(everything), 20, rows(), None)["steps_not_commanded"] == 0
    one_skipped = [k for k in everything if k != 7]  # the vehicle flew on to step 6's target
    assert command_report(0, 1, log(one_skipped), 20, rows(), None)["steps_not_commanded"] == 0
    three_skipped = [k for k in everything if not 7 <= k <= 9]
    report = command_report(0, 1, log(three_skipped), 20, rows(), None)
    assert (report["steps_not_commanded"], report["first_not_commanded"]) == (3, 7)
    braked = command_report(0, 1, log(range(12)), 20, rows(brake_from=13), None)
    assert braked["steps_not_commanded"] == 8 and braked["final_mode"] == "BRAKE"
    assert braked["why"][0] == "vehicle in BRAKE at 7 of those steps"
    taken_once = [k for k in everything if k != 15]  # one step out of GUIDED is lost control, however short
    assert command_report(0, 1, log(taken_once), 20, rows(brake_from=16)[:17] + rows()[17:], None)[
        "steps_not_commanded"] == 1
    no_steps = [{"type": "decision"}] * 17  # a vehicle that does not tell the world's step
    assert command_report(0, 1, no_steps, 20, [], {"missed": 1})["steps_not_commanded"] == 2
