"""One vocabulary across the tools (issue 17, item 5): --version, --uavs, --out DIR, the +- of uav-eval, the world
options of uav-fleet up, and benchmarks that parse their options and leave the committed results alone."""

from __future__ import annotations

import importlib
import json
import subprocess
import sys
from importlib import metadata

import pytest

from tests.support.mavsim import REPO

MAINS = {"uav-agent": "uav_ctrl.cli", "uav-fleet": "uav_ctrl.fleet", "uav-sim": "sim_bridge.sim",
         "uav-payload": "sim_bridge.payload.cli", "uav-train": "policies.training.train",
         "uav-eval": "policies.evaluation.evaluate"}


@pytest.mark.parametrize("tool", sorted(MAINS))
def test_every_console_script_prints_its_version(tool, capsys):
    with pytest.raises(SystemExit) as exc:
        importlib.import_module(MAINS[tool]).main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"{tool} {metadata.version('mad-ddqn-fleet')}"


def test_uav_eval_out_is_the_result_folder_and_says_what_its_intervals_are(tmp_path, capsys):
    from policies.evaluation.evaluate import main

    assert main(["--episodes", "3", "--steps", "5", "--uavs", "2", "--no-progress", "--out", str(tmp_path / "r"),
                 "--json", str(tmp_path / "r.json")]) == 0
    printed = capsys.readouterr().out
    assert "95 % interval" in printed and "standard error" not in printed
    result = json.loads((tmp_path / "r" / "result.json").read_text())
    assert result == json.loads((tmp_path / "r.json").read_text())
    assert result["ee_bpj_ci95"] == pytest.approx(4.303 * result["ee_bpj_sem"])  # t(0.975, 2)


def test_uav_eval_help_shows_the_grid_mode(capsys):
    from policies.evaluation.evaluate import main

    with pytest.raises(SystemExit):
        main(["--help"])
    assert "uav-eval grid" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["grid", "--help"])
    assert capsys.readouterr().out.startswith("usage: uav-eval grid")


def test_uav_fleet_up_flies_the_world_of_set_and_setup(tmp_path):
    from uav_ctrl.fleet.plan import make_plan, parser

    plan = make_plan(parser().parse_args(["up", "--uavs", "2", "--set", "radio.tx_power_dbm=23", "--setup",
                                          "authors", "--base-port", "40000", "--out", str(tmp_path / "run")]))
    assert plan.scenario["radio"]["tx_power_dbm"] == 23
    assert plan.scenario["episode"]["layout"] == "fixed" and plan.scenario["uav"]["count"] == 2


@pytest.mark.parametrize("script", ["bench_sim.py", "bench_sweep.py", "bench_receive.py", "eval_shipped.py"])
def test_a_benchmark_prints_its_help_and_runs_nothing(script):
    done = subprocess.run([sys.executable, str(REPO / "benchmarks" / script), "--help"], capture_output=True,
                          text=True, timeout=60, cwd=REPO)
    assert done.returncode == 0 and "--update" in done.stdout and "--out DIR" in done.stdout


def test_benchmarks_write_a_run_folder_unless_update(tmp_path, monkeypatch):
    import argparse

    monkeypatch.syspath_prepend(str(REPO / "benchmarks"))
    common = importlib.import_module("_common")
    monkeypatch.chdir(tmp_path)
    common.parse_args(argparse.ArgumentParser(), [])
    path = common.write("probe", {"x": 1})
    assert (tmp_path / path).parent.parent == tmp_path / "runs"  # relative to the working folder
    assert path.parent.name.startswith("bench-probe-") and json.loads(path.read_text())["x"] == 1
    common.parse_args(argparse.ArgumentParser(), ["--out", str(tmp_path / "mine")])
    assert common.write("probe", {}) == tmp_path / "mine" / "probe.json"
    common.parse_args(argparse.ArgumentParser(), ["--update"])
    assert common.output_dir("probe") == common.RESULTS
    common.parse_args(argparse.ArgumentParser(), [])  # the module's state back to a run folder


def test_ship_parses_its_arguments(tmp_path):
    def run(*args):
        return subprocess.run([sys.executable, "-m", "research.ship", *args], capture_output=True, text=True,
                              timeout=60, cwd=REPO)

    assert run("--help").returncode == 0
    done = run(str(tmp_path), "x")
    assert done.returncode == 2 and "not a training run folder" in done.stderr and "Traceback" not in done.stderr
