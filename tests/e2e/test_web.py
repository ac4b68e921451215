"""The live map (``uav-fleet up --web``, ``uav-fleet view``): a real short fleet watched in a real headless chromium,
the same run folder replayed, what the map computes from a run folder, and ``--web`` refused before anything
starts."""

from __future__ import annotations

import json
import math
import os
import random
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path
from types import SimpleNamespace

import pytest
import yaml

from sim_bridge.world import load_scenario
from tests.support.browser import Browser, chromium_path
from tests.support.mavsim import REPO, free_base_port, processes_mentioning
from uav_ctrl.fleet import main
from uav_ctrl.fleet.jsonl import read_jsonl
from uav_ctrl.fleet.mapfeed import RunFeed
from uav_ctrl.fleet.plots import split_users

pytestmark = pytest.mark.xdist_group("fleet")  # runs real fleets, as tests/e2e/test_fleet.py does
ENV = {**os.environ, "PYTHONPATH": str(REPO)}
needs_chromium = pytest.mark.skipif(chromium_path() is None,
                                    reason="no headless browser: apt-get install chromium (or set $CHROMIUM)")
STATE = "JSON.stringify(Object.assign({}, document.getElementById('state').dataset))"
CONE_RATIO = math.tan(math.radians(34.265))  # the shipped policies' scenario: antenna.cone_half_angle_deg


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_http(url: str, proc: subprocess.Popen, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with urllib.request.urlopen(url + "status.json", timeout=2) as resp:
                json.load(resp)
                return
        except OSError:
            assert proc.poll() is None, f"exited early: {proc.communicate()[1]}"
            assert time.monotonic() < deadline, f"nothing serves {url}"
            time.sleep(0.1)


def _state(browser: Browser) -> dict:
    return json.loads(browser.evaluate(STATE))


def _wait_state(browser: Browser, done, timeout_s: float = 20.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while not done(state := _state(browser)):
        assert time.monotonic() < deadline, f"the page never got there: {state}"
        time.sleep(0.1)
    return state


@pytest.fixture(scope="module")
def live_run(tmp_path_factory):
    """A real 2-UAV fleet with ``--web``, its page read in chromium every 0.2 s from the start to the end."""
    out = tmp_path_factory.mktemp("web") / "run"
    port = _free_tcp_port()
    url = f"http://127.0.0.1:{port}/"
    # 30 s of vehicle time at 10x: a take-off of about 4 s and an episode of 3 s of wall time, long enough for a page
    # loaded on a busy machine (the other test worker) to see the vehicles climb and fly.
    cmd = [sys.executable, "-m", "uav_ctrl.fleet", "up", "--out", str(out), "--no-status", "--uavs", "2",
           "--duration", "30", "--speedup", "10", "--web", f"127.0.0.1:{port}", "--base-port", str(free_base_port(2)),
           "--bus", f"udp://239.255.76.68:{random.randrange(20000, 60000)}"]
    reads = []
    with Browser() as browser:  # started first: the page loads while the fleet's processes start
        t0 = time.monotonic()
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO, env=ENV)
        try:
            _wait_http(url, proc)
            browser.goto(url)
            deadline = time.monotonic() + 90
            while time.monotonic() < deadline:
                state = _state(browser) | {"t": time.monotonic() - t0}
                reads.append(state)
                if state["phase"] == "finished":
                    break
                time.sleep(0.2)
            stdout, stderr = proc.communicate(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
    return SimpleNamespace(out=out, url=url, reads=reads, returncode=proc.returncode, stdout=stdout, stderr=stderr,
                           wall_s=time.monotonic() - t0)


def _positions(state: dict) -> list[list[float]]:
    return json.loads(state["positions"])


@needs_chromium
def test_the_live_page_shows_the_fleet_as_it_flies_and_how_the_run_ended(live_run):
    assert live_run.returncode == 0, live_run.stderr
    assert f"live map on {live_run.url}" in live_run.stderr
    out = live_run.out
    summary = json.loads((out / "summary.json").read_text())
    assert summary["run"]["outcome"] == "completed"
    reads = live_run.reads
    assert reads and reads[-1]["phase"] == "finished", reads[-1:]
    assert any(r["connected"] == "true" and r["live"] == "true" for r in reads)  # it was live, not a replay

    # N vehicles: from the agents' summaries before the release, from the record after it.
    shown = [r for r in reads if r["vehicles"] != "0"]
    assert shown and all(r["vehicles"] == "2" for r in shown if r["phase"] == "flying")
    assert max(int(r["vehicles"]) for r in reads) == 2
    for r in reads:
        if r["phase"] == "deploying" and r["vehicles"] != "0":  # before the release: as the agents see them
            assert r["source"] == "agents" and all(isinstance(c, str) for c in json.loads(r["controls"]))
    # It updates as the fleet moves: reads at different times show the vehicles elsewhere, at later steps.
    seen = {json.dumps(_positions(r)) for r in shown}
    assert len(seen) >= 2, "the vehicles never moved on the page"
    steps = sorted({int(r["step"]) for r in reads if r["step"]})
    assert len(steps) >= 2, steps

    # The last read is the record's last step, with the world's geometry and the run's figures.
    rows = read_jsonl(out / "record.jsonl")[0]
    last = reads[-1]
    assert int(last["frames"]) == len(rows) and int(last["step"]) == rows[-1]["step"]
    truth = {v["sysid"]: (v["x_m"], v["y_m"], v["h_m"]) for v in rows[-1]["vehicles"]}
    assert {p[0]: tuple(p[1:]) for p in _positions(last)} == truth
    for (_, _, _, h), r in zip(_positions(last), json.loads(last["cells"]), strict=True):
        assert r == pytest.approx(h * CONE_RATIO, abs=0.06)
    (a, pa), (b, pb) = sorted(truth.items())
    assert int(last["links"]) == (math.dist(pa, pb) <= 500.0)  # agent.broadcast_range_m, 3-D
    static, mobile = split_users(rows)
    assert (int(last["staticUsers"]), int(last["mobileUsers"])) == (len(static), len(mobile))
    assert len(static) > 0 and len(mobile) > 0
    assert float(last["ee"]) == pytest.approx(summary["fleet"]["ee_bpj"], rel=1e-9)  # steps 1 .. 20, as summary.json
    assert last["outcome"] == "completed"

    assert processes_mentioning(str(out)) == []
    with pytest.raises(OSError):  # the server stopped with the run
        urllib.request.urlopen(live_run.url, timeout=2)


@needs_chromium
def test_uav_fleet_view_replays_the_run_folder_with_play_pause_and_a_step_slider(live_run):
    out = live_run.out
    rows = read_jsonl(out / "record.jsonl")[0]
    summary = json.loads((out / "summary.json").read_text())
    proc = subprocess.Popen([sys.executable, "-m", "uav_ctrl.fleet", "view", str(out), "--web", "127.0.0.1:0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO, env=ENV)
    try:
        line = proc.stdout.readline()
        assert " on http://127.0.0.1:" in line, (line, proc.stderr.read() if proc.poll() is not None else "")
        url = line.split(" on ")[1].split()[0]
        with Browser() as browser:
            browser.goto(url)
            state = _wait_state(browser, lambda s: s["frames"] == str(len(rows)))
            assert state["live"] == "false" and state["phase"] == "finished" and state["vehicles"] == "2"
            assert int(_wait_state(browser, lambda s: s["step"] != "")["step"]) >= 0  # it plays by itself

            def slide(index: int) -> dict:
                browser.evaluate(f"(() => {{ const s = document.getElementById('slider'); s.value = {index}; "
                                 "s.dispatchEvent(new Event('input')); })()")
                state = _wait_state(browser, lambda s: s["step"] == str(rows[index]["step"]))
                truth = {v["sysid"]: [v["x_m"], v["y_m"], v["h_m"]] for v in rows[index]["vehicles"]}
                assert {p[0]: p[1:] for p in _positions(state)} == truth  # the record's step, as it was
                return state

            assert slide(3)["playing"] == "false"  # the slider pauses, and paused stays put
            time.sleep(0.6)
            assert _state(browser)["step"] == str(rows[3]["step"])
            browser.evaluate("(() => { const s = document.getElementById('speed'); s.value = '2'; "
                             "s.dispatchEvent(new Event('change')); document.getElementById('play').click(); })()")
            later = _wait_state(browser, lambda s: s["step"] not in ("", str(rows[3]["step"])))  # plays on
            assert int(later["step"]) > rows[3]["step"] and later["playing"] == "true"
            browser.evaluate("document.getElementById('play').click()")  # pause
            paused = _wait_state(browser, lambda s: s["playing"] == "false")
            time.sleep(0.6)
            assert _state(browser)["step"] == paused["step"]
            slide(0)
            state = slide(len(rows) - 1)
            assert float(state["ee"]) == pytest.approx(summary["fleet"]["ee_bpj"], rel=1e-9)
            assert state["outcome"] == "completed"
            text = browser.evaluate("document.getElementById('note').textContent")
            assert "run completed" in text and "summary.json" in text
        proc.send_signal(signal.SIGINT)
        assert proc.wait(10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate()


# -- what the map computes from a run folder (no browser) ---------------------------------------------------------
def _write_run(root: Path, pattern: str = "cone") -> None:
    (root / "agents").mkdir(parents=True)
    scenario = {"area": {"size_x_m": 800.0, "size_y_m": 600.0}, "uav": {"x_max_m": 750.0, "y_max_m": 550.0},
                "agent": {"broadcast_range_m": 100.0},
                "antenna": {"pattern": pattern, "cone_half_angle_deg": 45.0}}
    (root / "scenario.yaml").write_text(yaml.safe_dump(scenario))
    summary = {"sysid": 1, "control": "taking-off", "decisions": 0, "neighbours": 0,
               "vehicle": {"mode": "GUIDED", "armed": True, "pos_m": [100.0, 100.0, 50.0], "battery_pct": 97}}
    (root / "agents" / "agent-1.summary.json").write_text(json.dumps(summary))


def _row(step: int, users_x: list[float], uav2_x: float, bits: float = 100.0, energy_j: float = 10.0) -> dict:
    return {"t_s": 10.0 + step, "step": step, "ee_bpj": bits / energy_j, "outage": 0.5, "bits": bits,
            "energy_j": energy_j, "users": {"x_m": users_x, "y_m": [5.0, 6.0, 7.0]},
            "vehicles": [{"sysid": 1, "x_m": 100.0, "y_m": 100.0, "h_m": 200.0, "mode": "GUIDED", "served": 2,
                          "power_w": 170.0, "battery_j": 500.0},
                         {"sysid": 2, "x_m": uav2_x, "y_m": 100.0, "h_m": 200.0, "mode": "BRAKE", "served": 1}]}


def test_the_feed_reads_a_run_folder_as_it_grows(tmp_path):
    _write_run(tmp_path)
    feed = RunFeed(tmp_path, target_steps=2)
    assert feed.poll()
    assert feed.world["area"] == {"size_x_m": 800.0, "size_y_m": 600.0} and feed.world["note"] is None
    assert feed.world["antenna"]["footprint_ratio"] == pytest.approx(1.0)  # tan 45
    [agent] = feed.agents  # before the release: the vehicle as its agent sees it
    assert (agent["control"], agent["x"], agent["h"], agent["r"], agent["battery_pct"]) == ("taking-off", 100.0, 50.0,
                                                                                          50.0, 97)
    assert feed.frames == [] and not feed.poll()  # nothing new

    with (tmp_path / "record.jsonl").open("w") as f:
        f.write(json.dumps(_row(0, [1.0, 2.0, 3.0], uav2_x=150.0)) + "\n")
        f.write(json.dumps(_row(1, [1.0, 2.5, 3.0], uav2_x=150.0)) + "\n")
        f.write(json.dumps(_row(2, [1.0, 2.5, 9.0], uav2_x=400.0, bits=300.0, energy_j=10.0)) + "\n")
        f.write(json.dumps(_row(3, [1.0, 2.5, 9.0], uav2_x=400.0, bits=1e9))[:40])  # half-written
    assert feed.poll()
    assert [fr["step"] for fr in feed.frames] == [0, 1, 2]
    f0, f1, f2 = feed.frames
    assert [v["r"] for v in f0["vehicles"]] == [200.0, 200.0]  # h * tan(45)
    assert f0["links"] == [[1, 2, 50.0]] and f2["links"] == []  # 3-D distance within broadcast_range_m
    capacity_j = load_scenario().battery.capacity_j  # the scenario names no battery: the default one
    assert f0["vehicles"][0]["battery_pct"] == pytest.approx(100 * 500.0 / capacity_j, abs=0.1)
    assert f0["vehicles"][1]["mode"] == "BRAKE" and f0["vehicles"][1]["battery_pct"] is None
    assert f0["ee_so_far"] is None and f1["ee_so_far"] == 10.0 and f2["ee_so_far"] == 20.0  # (100 + 300) / 20
    assert feed.mobile == [1, 2]  # user 0 never moved: static
    (tmp_path / "summary.json").write_text(json.dumps({"run": {"outcome": "completed", "steps": 2, "uavs": 2},
                                                       "fleet": {"ee_bpj": 20.0, "outage": 0.5}}))
    assert feed.poll()
    assert feed.end["outcome"] == "completed" and feed.end["ee_bpj"] == 20.0
    with (tmp_path / "record.jsonl").open("a") as f:
        f.write("\n")  # the half line, finished: not JSON, counted and skipped
    feed.poll()
    assert len(feed.frames) == 3


def test_the_feed_knows_the_episode_from_summary_json_and_draws_no_cell_without_a_cone(tmp_path):
    _write_run(tmp_path, pattern="omni")
    with (tmp_path / "record.jsonl").open("w") as f:
        for k in range(4):  # steps 3 is after the episode of 2 steps (the vehicles as the agents left them)
            f.write(json.dumps(_row(k, [1.0, 2.0, 3.0], uav2_x=150.0, bits=100.0 * (k + 1))) + "\n")
    (tmp_path / "summary.json").write_text(json.dumps({"run": {"outcome": "degraded", "steps": 2, "uavs": 2},
                                                       "not_commanded": [{"sysid": 2, "steps_not_commanded": 1}]}))
    feed = RunFeed(tmp_path)
    feed.poll()
    assert feed.world["target_steps"] == 2 and feed.world["antenna"]["footprint_ratio"] is None
    assert [fr["in_episode"] for fr in feed.frames] == [False, True, True, False]
    assert feed.frames[-1]["ee_so_far"] == feed.frames[2]["ee_so_far"] == pytest.approx(500.0 / 20.0)
    assert all(v["r"] is None for fr in feed.frames for v in fr["vehicles"])
    assert feed.end["not_commanded"] == [{"sysid": 2, "steps": 1, "final_mode": None}]


def test_a_run_folder_without_scenario_yaml_is_drawn_in_the_default_world_and_says_so(tmp_path):
    (tmp_path / "agents").mkdir()
    (tmp_path / "agents" / "agent-1.summary.json").write_text(json.dumps({"sysid": 1, "control": "commanding"}))
    feed = RunFeed(tmp_path)
    feed.poll()
    assert "no scenario.yaml" in feed.world["note"] and feed.world["area"]["size_x_m"] == 1000.0
    assert feed.agents[0]["x"] is None  # no position told yet: not drawn


# -- --web refused before anything starts ----------------------------------------------------------------------
@pytest.fixture
def busy_tcp_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen()
    yield s.getsockname()[1]
    s.close()


def test_web_options_are_refused_naming_the_option(capsys, tmp_path, busy_tcp_port):
    out = tmp_path / "never"

    def refused(*argv: str) -> str:
        assert main(["up", "--out", str(out), "--uavs", "2", *argv]) == 2
        assert not out.exists()  # nothing started, nothing written
        return capsys.readouterr().err

    err = refused("--web", "203.0.113.5:8080")  # a documentation address: never reached, refused before a bind
    assert "--web 203.0.113.5:8080" in err and "not a loopback address" in err and "--web-public" in err
    err = refused("--web", "203.0.113.5:8080", "--web-public")  # allowed, but not an address of this host
    assert "--web 203.0.113.5:8080" in err and "cannot be bound" in err
    err = refused("--web", str(busy_tcp_port))
    assert f"--web {busy_tcp_port}" in err and f"TCP port {busy_tcp_port} on 127.0.0.1 is in use" in err
    for bad in ("http", "127.0.0.1:", "127.0.0.1:70000"):
        assert "allowed [HOST:]PORT" in refused("--web", bad)
    assert "give --web" in refused("--web-public")

    assert main(["view", str(tmp_path / "nothing-here")]) == 2
    assert "not a run folder" in capsys.readouterr().err
    (tmp_path / "agents").mkdir()
    assert main(["view", str(tmp_path), "--web", f"127.0.0.1:{busy_tcp_port}"]) == 2
    assert "in use" in capsys.readouterr().err
