"""What an agent meets on a real autopilot, checked on loopback without SITL: a TCP vehicle that is not listening,
a vehicle left in BRAKE (taken over only with ``--take-over``), the area frame placed by GPS_GLOBAL_ORIGIN, and
coordinates west and south of Greenwich on the command line."""

from __future__ import annotations

import socket

import pytest

from mavlink_common.geodesy import FlatEarth
from sim_bridge.world import load_scenario
from tests.support.agentfleet import AgentProc, random_bus, wait_until, write_checkpoint
from tests.support.mavsim import Sim, wait_for
from uav_ctrl.cli import options_from_args, parse_args

SPEEDUP = "20"


def _closed_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]  # bound, never listened, closed: connecting is refused


def test_a_tcp_vehicle_that_is_not_listening_is_tried_again_with_one_line_per_try_and_no_traceback(tmp_path):
    port = _closed_tcp_port()
    policy = write_checkpoint(tmp_path / "p.safetensors", load_scenario(), 1)
    agent = AgentProc(tmp_path, port, policy, "--bus", random_bus(), "--connect-tries", "3", sysid=1,
                      address=f"tcp:127.0.0.1:{port}")
    try:
        assert agent.proc.wait(30) == 1
    finally:
        agent.stop()
    err = agent.stderr()
    tries = [line for line in err.splitlines() if "cannot connect to" in line]
    assert len(tries) == 3 and "(try 3 of 3)" in tries[-1] and "trying again" in tries[0]
    assert "giving up: nothing listens on" in err and "Traceback" not in err


def test_negative_coordinates_are_read_as_an_origin_not_as_an_option(tmp_path):
    args = parse_args(["--connect", "udpout:127.0.0.1:14560", "--origin", "-35.363262,149.165237", "--fleet-size",
                       "2"])
    assert options_from_args(args).origin_deg == (-35.363262, 149.165237)
    assert parse_args(["--connect", "udpout:127.0.0.1:14560", "--origin=-35.36,-58.4"]).origin == (-35.36, -58.4)
    with pytest.raises(SystemExit):
        parse_args(["--connect", "udpout:127.0.0.1:14560", "--origin", "-35.36"])


def test_the_local_origin_the_vehicle_tells_places_it_in_the_area():
    area = FlatEarth(53.3438, -6.2546)
    home = area.to_lat_lon(623.3, 292.8)  # where ArduPilot booted: its EKF origin, LOCAL_NED's zero
    assert area.to_north_east(*home) == pytest.approx((623.3, 292.8), abs=1e-6)
    assert area.to_north_east(53.3438, -6.2546) == (0.0, 0.0)  # uav-sim's origin is the area's corner: offset 0


def test_a_vehicle_left_in_brake_waits_for_guided_and_is_taken_over_only_with_take_over(tmp_path):
    policy = write_checkpoint(tmp_path / "p.safetensors", load_scenario(), 1)
    sim = Sim("--speedup", SPEEDUP, "--set", "vehicle.controller_timeout_s=600", n=1)
    agents: list[AgentProc] = []
    try:
        first = AgentProc(tmp_path / "a", sim.ports[1], policy, "--bus", random_bus(), sysid=1)
        agents.append(first)
        wait_until(lambda: len(first.decisions()) >= 3, 60, "three decisions", procs=[first])
        assert first.stop() == 0  # leaves the vehicle flying in BRAKE
        conn = sim.connect(1)
        wait_for(conn, "HEARTBEAT", 10, lambda h: h.custom_mode == 17 and h.get_srcComponent() == 1)
        polite = AgentProc(tmp_path / "b", sim.ports[1], policy, "--bus", random_bus(), sysid=1)
        agents.append(polite)
        wait_until(lambda: "waiting for GUIDED" in polite.stderr(), 30, "the agent saying it waits", procs=[polite])
        before = len(polite.decisions())
        wait_for(conn, "HEARTBEAT", 10, lambda h: h.custom_mode == 17)  # a few seconds later: still BRAKE
        wait_for(conn, "HEARTBEAT", 10, lambda h: h.custom_mode == 17)
        assert len(polite.decisions()) == before == 0
        assert polite.stderr().count("waiting for GUIDED") == 1  # said once, clearly
        assert "--take-over" in polite.stderr()
        polite.stop()
        bold = AgentProc(tmp_path / "c", sim.ports[1], policy, "--bus", random_bus(), "--take-over", sysid=1)
        agents.append(bold)
        wait_until(lambda: len(bold.decisions()) >= 3, 60, "decisions after taking over", procs=[bold])
        assert "--take-over switches it to GUIDED" in bold.stderr()
        assert all(d["mode"] == "GUIDED" for d in bold.decisions())
    finally:
        for a in agents:
            a.stop()
        sim.close()
