"""Bad command lines of every console script: each is refused before anything starts with an error that names the
offending option or value, a non-zero exit status (2 unless the network was tried), and never a traceback.

Most cases call the script's ``main(argv)`` in this process (argparse's refusals raise SystemExit); the ones marked
``proc`` run the installed console script (or ``python -m``) as a subprocess, to prove the entry points and the
cases that reach the network (bounded by ``--connect-tries 1`` and a short ``--heartbeat-timeout``).
"""

from __future__ import annotations

import importlib
import json
import os
import shlex
import socket
import subprocess
import sys
import traceback
from dataclasses import dataclass
from pathlib import Path

import pytest
from safetensors.numpy import load_file, save_file

from policies.checkpoint import read_metadata, shipped_policy_path
from tests.support.mavsim import REPO

MAINS = {"uav-agent": "uav_ctrl.cli", "uav-fleet": "uav_ctrl.fleet", "uav-sim": "sim_bridge.sim",
         "uav-payload": "sim_bridge.payload.cli", "uav-train": "policies.training.train",
         "uav-eval": "policies.evaluation.evaluate"}
# The agent never waits long for a vehicle: a case that got as far as the network ends within a second.
AGENT = "--connect udpout:127.0.0.1:9 --connect-tries 1 --heartbeat-timeout 0.2"
TRAIN = "--episodes 1 --steps 2 --no-progress --threads 1"
EVAL = "--episodes 1 --steps 2"
PAYLOAD = "--vehicles udpin:127.0.0.1:{free}"


@dataclass(frozen=True)
class Case:
    tool: str
    argv: str            # shell words; {d}, {busy}, {free}, {block}, {closed}, {good2}, {python} filled in
    expected: tuple[str, ...]  # every one must appear in stderr: the option and/or the value at fault
    proc: bool = False   # through the console script, as a subprocess
    code: int = 2

    @property
    def id(self) -> str:
        return f"{self.tool} {self.argv}"


def _c(tool: str, argv: str, *expected: str, proc: bool = False, code: int = 2) -> Case:
    return Case(tool, argv, expected, proc, code)


CASES = [
    # -- uav-agent -------------------------------------------------------------------------------------------------
    _c("uav-agent", "", "--connect"),
    _c("uav-agent", "--connect serial:/dev/ttyUSB0", "--connect", "udpout:HOST:PORT"),
    _c("uav-agent", "--connect udpout:127.0.0.1", "--connect", "udpout:127.0.0.1"),
    _c("uav-agent", "--connect udpout:127.0.0.1:0", "--connect", "udpout:127.0.0.1:0"),
    _c("uav-agent", "--connect udpout:127.0.0.1:70000", "--connect", "70000"),
    _c("uav-agent", "--connect udpin:127.0.0.1:{busy} --connect-tries 1", "--connect", "{busy}", "in use"),
    _c("uav-agent", "--connect udpin:192.0.2.1:14550 --connect-tries 1", "--connect", "192.0.2.1"),
    _c("uav-agent", "--connect udpin:127.0.0.1:{busy} --connect-tries 1", "--connect", "in use", proc=True),
    _c("uav-agent", "--connect udpin:192.0.2.1:14550 --connect-tries 1", "--connect", "192.0.2.1", proc=True),
    _c("uav-agent", "--connect tcp:127.0.0.1:{closed} --connect-tries 2 --bus udp://239.255.9.9:{free}",
       "tcp:127.0.0.1:{closed}", "(try 2 of 2)", "giving up", proc=True, code=1),
    _c("uav-agent", f"{AGENT} --connect-tries -1", "--connect-tries", "-1"),
    _c("uav-agent", f"{AGENT} --fleet a/b", "--fleet", "a/b"),
    _c("uav-agent", f"{AGENT} --fleet {'x' * 33}", "--fleet", "1-32 characters"),
    _c("uav-agent", f"{AGENT} --bus-max-age 0", "--bus-max-age", "0"),
    _c("uav-agent", f"{AGENT} --bus-max-age inf", "--bus-max-age", "inf"),
    _c("uav-agent", f"{AGENT} --connect-tries 1.5", "--connect-tries", "1.5"),
    _c("uav-agent", f"{AGENT} --heartbeat-timeout nan", "--heartbeat-timeout", "nan"),
    _c("uav-agent", f"{AGENT} --heartbeat-timeout inf", "--heartbeat-timeout", "inf"),
    _c("uav-agent", f"{AGENT} --heartbeat-timeout 0", "--heartbeat-timeout"),
    _c("uav-agent", f"{AGENT} --neighbour-timeout -1", "--neighbour-timeout"),
    _c("uav-agent", f"{AGENT} --neighbour-wait nan", "--neighbour-wait"),
    _c("uav-agent", f"{AGENT} --fleet-size 5", "--fleet-size 5", "2, 4, 6"),
    _c("uav-agent", f"{AGENT} --fleet-size -3", "--fleet-size -3"),
    _c("uav-agent", f"{AGENT} --fleet-size abc", "--fleet-size", "abc"),
    _c("uav-agent", f"{AGENT} --uavs 5", "--uavs 5", "2, 4, 6"),
    _c("uav-agent", f"{AGENT} --uavs -3", "--uavs -3"),
    _c("uav-agent", f"{AGENT} --uavs abc", "--uavs", "abc"),
    _c("uav-agent", f"{AGENT} --uavs 4 --fleet-size 2", "--uavs 4", "--fleet-size 2", "disagree"),
    _c("uav-agent", f"{AGENT} --agent-index -1", "--agent-index"),
    _c("uav-agent", f"{AGENT} --policy {{good2}} --agent-index 7", "--agent-index 7", "2-agent policy"),
    _c("uav-agent", f"{AGENT} --sysid 0", "--sysid", "1..255"),
    _c("uav-agent", f"{AGENT} --sysid 256", "--sysid", "256"),
    _c("uav-agent", f"{AGENT} --policy {{d}}/missing.safetensors", "--policy", "missing.safetensors"),
    _c("uav-agent", f"{AGENT} --policy {{d}}/adir", "--policy", "adir"),
    _c("uav-agent", f"{AGENT} --policy {{d}}/garbage.safetensors", "--policy", "not a safetensors policy file"),
    _c("uav-agent", f"{AGENT} --policy {{d}}/not-json.safetensors", "--policy", "not-json.safetensors", "not JSON"),
    _c("uav-agent", f"{AGENT} --policy {{d}}/meta-list.safetensors", "--policy", "JSON array"),
    _c("uav-agent", f"{AGENT} --policy {{d}}/no-layer-sizes.safetensors", "--policy", "layer_sizes is missing"),
    _c("uav-agent", f"{AGENT} --policy {{d}}/meta-int.safetensors", "--policy", "__metadata__ is a JSON number"),
    _c("uav-agent", f"{AGENT} --policy {{d}}/no-scenario.safetensors", "--policy", "stored scenario"),
    _c("uav-agent", f"{AGENT} --policy {{d}}/not-json.safetensors", "--policy", "not JSON", proc=True),
    _c("uav-agent", f"{AGENT} --bus ftp://broker", "--bus", "ftp://broker"),
    _c("uav-agent", f"{AGENT} --bus udp://1.2.3.4:5", "--bus", "1.2.3.4"),
    _c("uav-agent", f"{AGENT} --bus udp://239.1.1.1:99999", "--bus", "99999"),
    _c("uav-agent", f"{AGENT} --bus udp://239.255.1.2:15000?iface=192.0.2.1", "--bus", "192.0.2.1"),
    _c("uav-agent", f"{AGENT} --bus udp://239.255.1.2:15000?iface=192.0.2.1", "--bus", "192.0.2.1", proc=True),
    _c("uav-agent", f"{AGENT} --bus udp://239.255.1.2:15000?iface=eth0", "--bus", "eth0"),
    _c("uav-agent", f"{AGENT} --bus udp://239.255.1.2:15000?ttl=3", "--bus", "ttl"),
    _c("uav-agent", f"{AGENT} --bus mqtt://", "--bus", "mqtt://"),
    _c("uav-agent", f"{AGENT} --bus mqtt://u:p@broker:1883 --bus-user x", "--bus", "credentials"),
    _c("uav-agent", f"{AGENT} --bus-key {{d}}/short.key", "--bus-key", "short.key"),
    _c("uav-agent", f"{AGENT} --bus-key {{d}}/odd-hex.key", "--bus-key", "odd number"),
    _c("uav-agent", f"{AGENT} --bus-key {{d}}/missing.key", "--bus-key", "missing.key"),
    _c("uav-agent", f"{AGENT} --bus-key {{d}}/adir", "--bus-key", "adir"),
    _c("uav-agent", f"{AGENT} --signing-key {{d}}/short.key", "--signing-key", "short.key"),
    _c("uav-agent", f"{AGENT} --signing-key {{d}}/garbage.key", "--signing-key", "garbage.key", "32 raw bytes"),
    _c("uav-agent", f"{AGENT} --signing-key {{d}}/missing.key", "--signing-key", "missing.key"),
    _c("uav-agent", f"{AGENT} --signing-key {{d}}/adir", "--signing-key", "adir"),
    _c("uav-agent", f"{AGENT} --bus-password-file {{d}}/missing.txt", "--bus-password-file", "missing.txt"),
    _c("uav-agent", f"{AGENT} --bus-password-file {{d}}/adir", "--bus-password-file", "adir"),
    _c("uav-agent", f"{AGENT} --origin 91,0", "--origin", "91,0"),
    _c("uav-agent", f"{AGENT} --origin abc", "--origin", "abc"),
    _c("uav-agent", f"{AGENT} --origin 1,2,3", "--origin", "1,2,3"),
    _c("uav-agent", f"{AGENT} --on-exit fly", "--on-exit", "fly"),
    _c("uav-agent", f"{AGENT} --decide-on never", "--decide-on", "never"),
    _c("uav-agent", f"{AGENT} --log /dev/null/x/a.jsonl", "--log", "/dev/null/x"),
    _c("uav-agent", f"{AGENT} --log /dev/null/x/a.jsonl", "--log", "/dev/null/x", proc=True),
    _c("uav-agent", f"{AGENT} --log {{d}}/adir", "--log", "adir", "folder"),
    _c("uav-agent", f"{AGENT} --log /proc/uav-agent/a.jsonl", "--log", "/proc/uav-agent"),
    _c("uav-agent", f"{AGENT} --summary /dev/null/x/s.json", "--summary", "/dev/null/x"),
    _c("uav-agent", f"{AGENT} --summary {{d}}/adir", "--summary", "adir", "folder"),
    # -- uav-fleet (every "up" gets an --out of its own unless it names one) ----------------------------------------
    _c("uav-fleet", "", "COMMAND"),
    _c("uav-fleet", "down", "down"),
    _c("uav-fleet", "up --uavs 0", "--uavs 0", "1..255"),
    _c("uav-fleet", "up --fleet -x", "--fleet"),
    _c("uav-fleet", "up --fleet 'two words'", "--fleet", "two words"),
    _c("uav-fleet", "up --uavs 3", "--uavs 3", "2, 4, 6"),
    _c("uav-fleet", "up --uavs 300", "--uavs 300"),
    _c("uav-fleet", "up --uavs x", "--uavs", "x"),
    _c("uav-fleet", "up --duration nan", "--duration", "nan"),
    _c("uav-fleet", "up --duration -5", "--duration", "-5"),
    _c("uav-fleet", "up --duration inf", "--duration", "inf"),
    _c("uav-fleet", "up --duration 0.5", "--duration", "one decision step"),
    _c("uav-fleet", "up --speedup 0", "--speedup", "0"),
    _c("uav-fleet", "up --speedup inf", "--speedup", "inf"),
    _c("uav-fleet", "up --seed -1", "--seed -1", "non-negative"),
    _c("uav-fleet", "up --seed -1", "--seed -1", proc=True),
    _c("uav-fleet", "up --seed x", "--seed", "x"),
    _c("uav-fleet", "up --uavs 2 --set uav.count=3", "--set", "uav.count 3", "--set uav.count=2"),
    _c("uav-fleet", "up --uavs 2 --set radio.tx_power_dbm=loud", "--set", "radio.tx_power_dbm", "loud"),
    _c("uav-fleet", "up --uavs 2 --set episode.dt_s=2", "--set", "episode.dt_s", "--set episode.dt_s=1"),
    _c("uav-fleet", "up --uavs 2 --set uav.x_min_m=0", "--set", "outside the bounds", "--set uav.x_min_m=50"),
    _c("uav-fleet", "up --uavs 2 --setup nosuch", "--setup", "nosuch"),
    _c("uav-fleet", "up --uavs 2 --scenario {d}/missing.yaml", "--scenario", "missing.yaml"),
    _c("uav-fleet", "up --uavs 2 --vehicles udpout:127.0.0.1:9,udpout:127.0.0.1:19 --set radio.tx_power_dbm=23",
       "--set", "--vehicles"),
    _c("uav-fleet", "up --base-port 80", "--base-port 80", "1024"),
    _c("uav-fleet", "up --base-port 70000", "--base-port 70000"),
    _c("uav-fleet", "up --uavs 2 --base-port {busy}", "--base-port {busy}", "in use"),
    # (the run folder is the last check: an explicit --base-port keeps these off the default block other tests fly)
    _c("uav-fleet", "up --uavs 2 --base-port {block} --out /dev/null/x", "--out /dev/null/x"),
    _c("uav-fleet", "up --uavs 2 --base-port {block} --out /dev/null/x", "--out /dev/null/x", proc=True),
    _c("uav-fleet", "up --uavs 2 --base-port {block} --out /proc/uav-fleet-run", "--out /proc/uav-fleet-run"),
    _c("uav-fleet", "up --out {d}/list.yaml", "--out", "list.yaml"),
    _c("uav-fleet", "up --out {d}/full", "--out", "full", "not an empty folder"),
    _c("uav-fleet", "up --policy {d}/missing.safetensors", "--policy", "missing.safetensors"),
    _c("uav-fleet", "up --policy {d}/garbage.safetensors", "--policy", "not a safetensors policy file"),
    _c("uav-fleet", "up --policy {d}/not-json.safetensors", "--policy", "not-json.safetensors", "not JSON"),
    _c("uav-fleet", "up --policy {d}/meta-list.safetensors", "--policy", "JSON array"),
    _c("uav-fleet", "up --policy {d}/no-layer-sizes.safetensors", "--policy", "layer_sizes is missing"),
    _c("uav-fleet", "up --policy {d}/meta-int.safetensors", "--policy", "__metadata__ is a JSON number"),
    _c("uav-fleet", "up --policy {d}/no-scenario.safetensors", "--policy", "stored scenario"),
    _c("uav-fleet", "up --policy {d}/episode-list.safetensors", "--policy", "stored scenario"),
    _c("uav-fleet", "up --policy {good2} --uavs 4", "--uavs 4", "policy for 2 UAVs"),
    _c("uav-fleet", "up --bus ftp://broker", "--bus ftp://broker"),
    _c("uav-fleet", "up --bus udp://1.2.3.4:5", "--bus", "1.2.3.4"),
    _c("uav-fleet", "up --bus udp://239.255.1.2:15000?iface=192.0.2.1", "--bus", "192.0.2.1"),
    _c("uav-fleet", "up --bus-key {d}/short.key", "--bus-key", "short.key"),
    _c("uav-fleet", "up --bus-key {d}/adir", "--bus-key", "adir"),
    _c("uav-fleet", "up --signing-key {d}/short.key", "--signing-key", "short.key"),
    _c("uav-fleet", "up --signing-key {d}/missing.key", "--signing-key", "missing.key"),
    _c("uav-fleet", "up --signing-key {d}/garbage.key", "--signing-key", "garbage.key"),
    _c("uav-fleet", "up --vehicles serial:/dev/ttyUSB0", "--vehicles", "serial:/dev/ttyUSB0"),
    _c("uav-fleet", "up --vehicles ,", "--vehicles", "at least one address"),
    _c("uav-fleet", "up --vehicles udpout:127.0.0.1:1,udpout:127.0.0.1:1", "--vehicles", "twice"),
    _c("uav-fleet", "up --vehicles udpin:192.0.2.1:14550,udpin:192.0.2.1:14560", "--vehicles", "192.0.2.1"),
    _c("uav-fleet", "up --vehicles udpout:127.0.0.1:1,udpout:127.0.0.1:2 --speedup 2", "--speedup", "--vehicles"),
    _c("uav-fleet", "up --vehicles udpout:127.0.0.1:1,udpout:127.0.0.1:2 --seed 3", "--seed", "--vehicles"),
    _c("uav-fleet", "up --payload udpout:127.0.0.1:1", "--payload", "--vehicles"),
    _c("uav-fleet", "up --gcs 127.0.0.1", "--gcs", "127.0.0.1"),
    _c("uav-fleet", "up --gcs udp:127.0.0.1:0", "--gcs", "udp:127.0.0.1:0"),
    _c("uav-fleet", "up --sitl {d}/missing-arducopter", "--sitl", "missing-arducopter"),
    _c("uav-fleet", "up --sitl {python} --lockstep", "--lockstep", "--sitl"),
    _c("uav-fleet", "up --sitl {python} --sitl-defaults {d}/missing.parm", "--sitl-defaults", "missing.parm"),
    # -- uav-sim ---------------------------------------------------------------------------------------------------
    _c("uav-sim", "--seed -1", "--seed", "'-1'", "non-negative"),
    _c("uav-sim", "--seed -1", "--seed", "'-1'", proc=True),
    _c("uav-sim", "--seed x", "--seed", "x"),
    _c("uav-sim", "--uavs 0", "--uavs", "0"),
    _c("uav-sim", "--uavs -2", "--uavs", "-2"),
    _c("uav-sim", "--speedup nan", "--speedup", "nan"),
    _c("uav-sim", "--speedup 0", "--speedup", "0"),
    _c("uav-sim", "--duration nan", "--duration", "nan"),
    _c("uav-sim", "--duration -1", "--duration", "-1"),
    _c("uav-sim", "--duration inf", "--duration", "inf"),
    _c("uav-sim", "--base-port -5", "--base-port", "-5"),
    _c("uav-sim", "--base-port 70000", "--base-port", "70000"),
    _c("uav-sim", "--port-stride 0", "--port-stride", "0"),
    _c("uav-sim", "--sysid-base 0", "--sysid-base", "0"),
    _c("uav-sim", "--sysid-base 254 --uavs 3", "--sysid-base", "254"),
    _c("uav-sim", "--sysids 1,x", "--sysids", "x"),
    _c("uav-sim", "--uavs 2 --sysids 0,300", "--sysids", "300"),
    _c("uav-sim", "--uavs 2 --sysids 1,1", "--sysids", "system id 1"),
    _c("uav-sim", "--uavs 2 --sysids 1", "--sysids", "2 vehicles"),
    _c("uav-sim", "--out foo", "--out", "foo"),
    _c("uav-sim", "--out udp:127.0.0.1:99999", "--out", "99999"),
    _c("uav-sim", "--signing-key {d}/short.key", "--signing-key", "short.key"),
    _c("uav-sim", "--signing-key {d}/garbage.key", "--signing-key", "garbage.key", "32 raw bytes"),
    _c("uav-sim", "--signing-key {d}/missing.key", "--signing-key", "missing.key"),
    _c("uav-sim", "--signing-key {d}/adir", "--signing-key", "adir"),
    _c("uav-sim", "--record /dev/null/x/r.jsonl", "--record", "/dev/null/x"),
    _c("uav-sim", "--record {d}/adir", "--record", "adir"),
    _c("uav-sim", "--scenario {d}/list.yaml", "list.yaml", "mapping"),
    _c("uav-sim", "--scenario {d}/unknown.yaml", "unknown.yaml", "tx_powr"),
    _c("uav-sim", "--scenario {d}/wrongtype.yaml", "radio.tx_power_dbm", "abc"),
    _c("uav-sim", "--scenario {d}/broken.yaml", "broken.yaml", "not valid YAML"),
    _c("uav-sim", "--scenario {d}/sectionint.yaml", "sectionint.yaml", "'uav'"),
    _c("uav-sim", "--scenario {d}/missing.yaml", "missing.yaml"),
    _c("uav-sim", "--scenario {d}/adir", "adir"),
    _c("uav-sim", "--set radio.tx_power_dbm=abc", "radio.tx_power_dbm", "abc"),
    _c("uav-sim", "--set foo", "foo", "section.key=value"),
    _c("uav-sim", "--set nosuch.key=1", "nosuch"),
    _c("uav-sim", "--set radio.tx_power_dbm=nan", "radio.tx_power_dbm", "nan"),
    _c("uav-sim", "--set uav.count=0", "uav.count"),
    _c("uav-sim", "--set radio.tx_power_dbm=[1", "radio.tx_power_dbm=[1", "YAML"),
    _c("uav-sim", "--host 192.0.2.1 --base-port {free}", "192.0.2.1"),
    _c("uav-sim", "--setup foo", "--setup", "foo"),
    # -- uav-payload -----------------------------------------------------------------------------------------------
    _c("uav-payload", "", "--vehicles"),
    _c("uav-payload", "--vehicles foo", "--vehicles", "foo"),
    _c("uav-payload", "--vehicles ''", "--vehicles", "at least one address"),
    _c("uav-payload", "--vehicles ,", "--vehicles", "at least one address"),
    _c("uav-payload", "--vehicles udpin:127.0.0.1:{free},udpin:127.0.0.1:{free}", "--vehicles", "twice"),
    _c("uav-payload", f"{PAYLOAD} --seed -1", "--seed", "'-1'", "non-negative"),
    _c("uav-payload", f"{PAYLOAD} --uavs 2", "2 UAVs", "vehicle addresses"),
    _c("uav-payload", f"{PAYLOAD} --duration nan", "--duration", "nan"),
    _c("uav-payload", f"{PAYLOAD} --duration nan", "--duration", "nan", proc=True),
    _c("uav-payload", f"{PAYLOAD} --duration -3", "--duration", "-3"),
    _c("uav-payload", f"{PAYLOAD} --record /dev/null/x/r.jsonl", "--record", "/dev/null/x"),
    _c("uav-payload", f"{PAYLOAD} --sitl-params /dev/null/x/p.parm", "--sitl-params", "/dev/null/x"),
    _c("uav-payload", f"{PAYLOAD} --sitl-params {{d}}/adir", "--sitl-params", "adir"),
    _c("uav-payload", f"{PAYLOAD} --signing-key {{d}}/short.key", "--signing-key", "short.key"),
    _c("uav-payload", f"{PAYLOAD} --signing-key {{d}}/missing.key", "--signing-key", "missing.key"),
    _c("uav-payload", f"{PAYLOAD} --scenario {{d}}/list.yaml", "list.yaml", "mapping"),
    _c("uav-payload", f"{PAYLOAD} --set energy.nosuch=1", "nosuch"),
    # -- uav-train (every case has an --out of its own unless it names one) ----------------------------------------
    _c("uav-train", "", "--out"),
    _c("uav-train", f"{TRAIN} --episodes 0", "episodes", "0"),
    _c("uav-train", f"{TRAIN} --episodes -1", "episodes", "-1"),
    _c("uav-train", f"{TRAIN} --steps 0", "--steps", "0"),
    _c("uav-train", f"{TRAIN} --seed -1", "seed", "-1"),
    _c("uav-train", f"{TRAIN} --save-every 0", "--save-every", "0"),
    _c("uav-train", f"{TRAIN} --save-every -1", "--save-every", "-1"),
    _c("uav-train", "--episodes 1 --steps 2 --no-progress --threads 0", "--threads", "0"),
    _c("uav-train", "--episodes 1 --steps 2 --no-progress --threads -1", "--threads", "-1"),
    _c("uav-train", f"{TRAIN} --config foo", "foo"),
    _c("uav-train", f"{TRAIN} --config nosuch=1", "nosuch"),
    _c("uav-train", f"{TRAIN} --config batch_size=abc", "batch_size", "abc"),
    _c("uav-train", f"{TRAIN} --config batch_size=-1", "batch_size", "-1"),
    _c("uav-train", f"{TRAIN} --config gamma=nan", "gamma", "nan"),
    _c("uav-train", f"{TRAIN} --target-update-every 0", "target_update_every", "0"),
    _c("uav-train", f"{TRAIN} --out /dev/null/x", "--out /dev/null/x"),
    _c("uav-train", f"{TRAIN} --out /dev/null/x", "--out /dev/null/x", proc=True),
    _c("uav-train", f"{TRAIN} --out {{d}}/list.yaml", "--out", "list.yaml"),
    _c("uav-train", f"{TRAIN} --out /proc/uav-train-run", "--out /proc/uav-train-run"),
    _c("uav-train", f"{TRAIN} --recipe foo", "--recipe", "foo"),
    _c("uav-train", f"{TRAIN} --scenario {{d}}/list.yaml", "list.yaml", "mapping"),
    _c("uav-train", f"{TRAIN} --scenario {{d}}/broken.yaml", "broken.yaml", "not valid YAML"),
    _c("uav-train", f"{TRAIN} --set episode.dt_s=0", "episode.dt_s"),
    _c("uav-train", f"{TRAIN} --uavs 0", "--uavs", "0"),
    _c("uav-train", f"{TRAIN} --setup foo", "--setup", "foo"),
    # -- uav-eval --------------------------------------------------------------------------------------------------
    _c("uav-eval", "--episodes 0", "--episodes"),
    _c("uav-eval", "--steps -1", "--steps"),
    _c("uav-eval", f"{EVAL} --seed -1", "--seed", "-1"),
    _c("uav-eval", f"{EVAL} --policy foo", "--policy", "foo"),
    _c("uav-eval", f"{EVAL} --checkpoint {{d}}/garbage.safetensors", "garbage.safetensors", "not a safetensors"),
    _c("uav-eval", f"{EVAL} --checkpoint {{d}}/missing.safetensors", "missing.safetensors"),
    _c("uav-eval", f"{EVAL} --checkpoint {{d}}/not-json.safetensors", "not-json.safetensors", "not JSON"),
    _c("uav-eval", f"{EVAL} --checkpoint {{d}}/meta-int.safetensors", "meta-int.safetensors", "__metadata__"),
    _c("uav-eval", f"{EVAL} --checkpoint {{good2}} --uavs 3", "policy for 2 UAVs, not 3"),
    _c("uav-eval", f"{EVAL} --uavs 5 --policy mad-ddqn", "5 UAVs"),
    _c("uav-eval", f"{EVAL} --json /dev/null/x/r.json", "--json", "/dev/null/x"),
    _c("uav-eval", f"{EVAL} --json /dev/null/x/r.json", "--json", "/dev/null/x", proc=True),
    _c("uav-eval", f"{EVAL} --json {{d}}/adir", "--json", "adir"),
    _c("uav-eval", f"{EVAL} --scenario {{d}}/unknown.yaml", "unknown.yaml", "tx_powr"),
    _c("uav-eval", f"{EVAL} --set uav.count=abc", "uav.count", "abc"),
    _c("uav-eval", f"{EVAL} --policy grid --grid-altitude nan", "altitude", "nan"),
    _c("uav-eval", f"{EVAL} --out /dev/null/x", "--out", "/dev/null/x"),
    _c("uav-eval", f"{EVAL} --policy random,foo", "foo"),
    _c("uav-eval", f"{EVAL} --uavs 2,x", "--uavs", "2,x"),
    _c("uav-eval", "--policy random,hover --episodes 0", "--episodes"),
    _c("uav-eval", f"{EVAL} --policy random,hover --json /dev/null/x/r.json", "--json", "/dev/null/x"),
]


# -- the files and ports the cases name ------------------------------------------------------------------------
def _write_policy_meta(path: Path, source: Path, text: str) -> None:
    save_file(load_file(str(source)), str(path), metadata={"mad_ddqn": text})


def _policy_with_header_metadata(path: Path, source: Path, value) -> None:
    """``source`` with the safetensors header's ``__metadata__`` replaced (8-byte length, then the JSON)."""
    raw = source.read_bytes()
    length = int.from_bytes(raw[:8], "little")
    body = json.dumps({**json.loads(raw[8:8 + length]), "__metadata__": value}).encode()
    body += b" " * (-len(body) % 8)
    path.write_bytes(len(body).to_bytes(8, "little") + body + raw[8 + length:])


def _make_files(d: Path) -> None:
    (d / "adir").mkdir()
    (d / "full").mkdir()
    (d / "full" / "summary.json").write_text("{}")
    (d / "short.key").write_bytes(b"zz")
    (d / "garbage.key").write_bytes(b"\xff" * 40)  # neither 32 raw bytes nor 64 hex digits
    (d / "odd-hex.key").write_text("abc" * 11)
    (d / "list.yaml").write_text("- a\n- b\n")
    (d / "unknown.yaml").write_text("radio:\n  tx_powr: 3\n")
    (d / "wrongtype.yaml").write_text("radio:\n  tx_power_dbm: abc\n")
    (d / "broken.yaml").write_text("radio: [1\n")
    (d / "sectionint.yaml").write_text("uav: 5\n")
    (d / "garbage.safetensors").write_bytes(os.urandom(100))
    good = shipped_policy_path(2)
    meta = read_metadata(good)
    _write_policy_meta(d / "not-json.safetensors", good, "{not json")
    _write_policy_meta(d / "meta-list.safetensors", good, "[1, 2]")
    _write_policy_meta(d / "no-layer-sizes.safetensors", good,
                       json.dumps({k: v for k, v in meta.items() if k != "layer_sizes"}))
    _write_policy_meta(d / "no-scenario.safetensors", good,
                       json.dumps({k: v for k, v in meta.items() if k != "scenario"}))
    _write_policy_meta(d / "episode-list.safetensors", good,
                       json.dumps({**meta, "scenario": {**meta["scenario"], "episode": []}}))
    _policy_with_header_metadata(d / "meta-int.safetensors", good, 5)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _free_block() -> int:
    """A base port whose two-vehicle block (base, base + 10) is free on 127.0.0.1 now."""
    while True:
        base = _free_udp_port()
        if base + 10 <= 65535:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                try:
                    s.bind(("127.0.0.1", base + 10))
                    return base
                except OSError:
                    pass


def _closed_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]  # bound, never listened, closed: a connect is refused


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    _make_files(d)
    busy = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    busy.bind(("127.0.0.1", 0))
    fields = {"d": str(d), "busy": busy.getsockname()[1], "free": _free_udp_port(), "block": _free_block(),
              "closed": _closed_tcp_port(), "good2": str(shipped_policy_path(2)), "python": sys.executable}
    yield fields
    busy.close()


def _argv(case: Case, fields: dict, out: Path) -> list[str]:
    argv = shlex.split(case.argv.format(**fields))
    if case.tool == "uav-fleet" and argv[:1] == ["up"] and "--out" not in argv:
        argv += ["--out", str(out)]
    if case.tool == "uav-train" and argv and "--out" not in argv:
        argv += ["--out", str(out)]
    return argv


def _run_in_process(tool: str, argv: list[str], capsys, caplog) -> tuple[int, str]:
    main = importlib.import_module(MAINS[tool]).main
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse
        code = exc.code
    except Exception:  # what a user would see as a traceback
        code, tb = 1, traceback.format_exc()
        return code, capsys.readouterr().err + tb
    return code, capsys.readouterr().err + caplog.text


def _script(tool: str) -> list[str]:
    exe = Path(sys.executable).parent / tool
    return [str(exe)] if exe.exists() else [sys.executable, "-m", MAINS[tool]]


def _run_script(tool: str, argv: list[str], cwd: Path) -> tuple[int, str]:
    done = subprocess.run([*_script(tool), *argv], capture_output=True, text=True, timeout=60, cwd=cwd,
                          env={**os.environ, "PYTHONPATH": str(REPO)})
    return done.returncode, done.stderr


@pytest.mark.timeout(60)
@pytest.mark.parametrize("case", CASES, ids=[c.id + (" [proc]" if c.proc else "") for c in CASES])
def test_a_bad_command_line_is_refused_naming_the_option(case, world, tmp_path, capsys, caplog, monkeypatch):
    monkeypatch.chdir(tmp_path)  # anything a refused case would write by default lands here, and is checked
    out = tmp_path / "out"
    argv = _argv(case, world, out)
    code, err = (_run_script(case.tool, argv, tmp_path) if case.proc
                 else _run_in_process(case.tool, argv, capsys, caplog))
    assert "Traceback" not in err, err
    assert code == case.code, err
    for text in case.expected:
        assert text.format(**world) in err, f"{text!r} not in: {err}"
    if code == 2 and not case.proc:
        lines = [line for line in err.splitlines() if line.strip()]
        assert len(lines) == 1 or "usage:" in err, err  # one line, or argparse's usage and error
    assert not out.exists() and not (tmp_path / "runs").exists()  # refused before anything started


def test_the_table_covers_every_console_script_with_enough_cases():
    assert {c.tool for c in CASES} == set(MAINS)
    assert len(CASES) >= 80 and len({(c.tool, c.argv, c.proc) for c in CASES}) == len(CASES)
    assert {c.tool for c in CASES if c.proc} == set(MAINS)
