"""``uav-sim`` starts the episode where the training environment does: the hold, step 0, and lockstep equality.

Real ``uav-sim`` processes on loopback UDP, pymavlink clients; the reference is the in-process
``policies.env.BatchedFleetEnv`` built from the same scenario and seed.
"""

import json
import time

import numpy as np
import pytest

from policies.env import BatchedFleetEnv
from policies.mdp import action_targets
from sim_bridge.world import load_scenario
from tests.support.mavsim import Sim, drain, hold_here, send_target, set_streams, take_off, wait_at_altitude, wait_for

FAST_CLIMB = {"kinematics.takeoff_climb_rate_mps": 21.0}  # a 10 s take-off: the episode itself is unchanged
FEW_STREAMS = {"LOCAL_POSITION_NED": 0.1, "SYS_STATUS": 0.1}  # at the physics rate (10 Hz), the rest off


def sim_args(overrides: dict) -> list[str]:
    return [arg for key, value in overrides.items() for arg in ("--set", f"{key}={value}")]


def served_messages(conn, seconds: float) -> list:
    """Every SERVED heard on ``conn`` within ``seconds`` of wall time."""
    out, deadline = [], time.monotonic() + seconds
    while (left := deadline - time.monotonic()) > 0:
        try:
            out.append(wait_for(conn, "NAMED_VALUE_INT", left, lambda m: m.name == "SERVED"))
        except AssertionError:
            break
    return out


def read_rows(path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


@pytest.fixture(scope="module")
def held_run(tmp_path_factory):
    """Two vehicles deployed one after the other in real time (x20): what was heard in each phase, and the record."""
    overrides = {**FAST_CLIMB, "vehicle.controller_timeout_s": 1000, "vehicle.episode_start_timeout_s": 1000}
    record = tmp_path_factory.mktemp("held") / "run.jsonl"
    sim = Sim("--speedup", "20", "--record", str(record), *sim_args(overrides), n=2)
    seen = {}
    try:
        one, two = sim.connect(1), sim.connect(2)
        for conn in (one, two):
            set_streams(conn, {"LOCAL_POSITION_NED": 0.1})
        take_off(one)
        hold_here(one, wait_at_altitude(one))
        seen["one_deployed"] = served_messages(one, 1.0)  # 20 s of vehicle time: 20 steps if the world ran
        take_off(two)
        local_two = wait_at_altitude(two)
        seen["two_airborne_uncontrolled"] = served_messages(one, 1.0)
        hold_here(two, local_two)
        seen["first_served"] = [wait_for(c, "NAMED_VALUE_INT", 5, lambda m: m.name == "SERVED") for c in (one, two)]
        served_messages(one, 0.3)  # a few more steps
        one.close()
        two.close()
    finally:
        err = sim.close()
    return seen, read_rows(record), err, overrides


def test_no_step_before_every_vehicle_is_deployed_and_controlled_then_step_0(held_run):
    seen, rows, err, _ = held_run
    assert seen["one_deployed"] == []  # one vehicle deployed, the other on the ground: the world is held
    assert seen["two_airborne_uncontrolled"] == []  # airborne at its start, but no controller yet
    first = seen["first_served"]
    assert first[0].time_boot_ms == first[1].time_boot_ms  # one step for the fleet
    assert rows[0]["step"] == 0 and round(rows[0]["t_s"] * 1000) == first[0].time_boot_ms
    steps = [r["step"] for r in rows]
    assert steps == list(range(len(rows))) and len(rows) >= 3
    # Later steps every dt_s of vehicle time counted from the release tick, whatever its phase.
    gaps_ms = [round((b["t_s"] - a["t_s"]) * 1000) for a, b in zip(rows, rows[1:], strict=False)]
    assert gaps_ms == [1000] * (len(rows) - 1)
    assert "all 2 vehicles deployed" in err


def test_release_state_equals_the_training_environments_reset_state(held_run):
    _, rows, _, overrides = held_run
    env = BatchedFleetEnv(load_scenario(overrides={**overrides, "uav.count": 2}), n_worlds=1, seed=0)  # uav-sim's seed
    w = env.world
    start = rows[0]
    assert start["users"]["x_m"] == pytest.approx(w.user_pos_m[0, :, 0], abs=0.051)  # same users, unmoved
    assert start["users"]["y_m"] == pytest.approx(w.user_pos_m[0, :, 1], abs=0.051)
    pos = [[v["x_m"], v["y_m"], v["h_m"]] for v in start["vehicles"]]
    np.testing.assert_allclose(pos, w.uav_pos_m[0], atol=1e-3)  # the environment's start positions
    assert [v["served"] for v in start["vehicles"]] == w.link.served_count[0].tolist()
    assert all(v["target_late"] is False for v in start["vehicles"])
    # The users then walk as the environment's do (hovering vehicles: the environment's hover action).
    for row in rows[1:3]:
        env.step(np.full((1, 2), 6))
        assert row["users"]["x_m"] == pytest.approx(w.user_pos_m[0, :, 0], abs=0.051)
        assert [v["served"] for v in row["vehicles"]] == w.link.served_count[0].tolist()


def test_the_episode_starts_with_whoever_is_deployed_after_the_start_timeout(tmp_path):
    record = tmp_path / "run.jsonl"
    overrides = {**FAST_CLIMB, "vehicle.episode_start_timeout_s": 5, "vehicle.controller_timeout_s": 1000}
    sim = Sim("--speedup", "20", "--record", str(record), *sim_args(overrides), n=2)
    try:
        one = sim.connect(1)
        set_streams(one, {"LOCAL_POSITION_NED": 0.1})
        take_off(one)
        local = wait_at_altitude(one)
        hold_here(one, local)
        served = wait_for(one, "NAMED_VALUE_INT", 10, lambda m: m.name == "SERVED")
        assert served.time_boot_ms >= local.time_boot_ms + 5000
        one.close()
    finally:
        err = sim.close()
    assert "vehicle 2 not deployed; starting with 1" in err
    start = read_rows(record)[0]
    assert start["step"] == 0 and start["vehicles"][1]["h_m"] == 0.0 and start["vehicles"][1]["served"] == 0


def test_boot_start_runs_the_world_from_boot(tmp_path):
    sim = Sim("--speedup", "20", "--set", "vehicle.episode_start=boot", n=1)
    try:
        conn = sim.connect(1)
        served = served_messages(conn, 1.0)  # nobody flies, the world steps anyway
        conn.close()
    finally:
        sim.close()
    assert len(served) >= 3
    times = [m.time_boot_ms for m in served]
    assert all(t % 1000 == 0 for t in times) and all(b - a == 1000 for a, b in zip(times, times[1:], strict=False))


def test_a_target_that_comes_after_the_steps_first_tick_is_recorded_late(tmp_path):
    record = tmp_path / "run.jsonl"
    sim = Sim("--speedup", "10", "--record", str(record), *sim_args(FAST_CLIMB), n=1)
    try:
        conn = sim.connect(1)
        set_streams(conn, {"LOCAL_POSITION_NED": 0.1})
        take_off(conn)
        local = wait_at_altitude(conn)
        hold_here(conn, local)
        for _ in range(4):  # each reply waits for the telemetry of the step's first tick: late by construction
            served = wait_for(conn, "NAMED_VALUE_INT", 5, lambda m: m.name == "SERVED")
            wait_for(conn, "LOCAL_POSITION_NED", 5, lambda p, t=served.time_boot_ms: p.time_boot_ms > t)
            send_target(conn, local.x, local.y, -local.z)
        wait_for(conn, "NAMED_VALUE_INT", 5, lambda m: m.name == "SERVED")
        conn.close()
    finally:
        err = sim.close()
    rows = read_rows(record)
    assert rows[0]["vehicles"][0]["target_late"] is False  # step 0 waits for no target
    assert [r["vehicles"][0]["target_late"] for r in rows[1:5]] == [True] * 4
    late = int(err.split("late ")[1].split(";")[0])
    assert late >= 4 and "on time 0" in err


def read_step(conn):
    """This vehicle's messages up to its next SERVED: (SERVED, the last position, SYS_STATUS V x I per tick)."""
    local, powers_w = None, []
    while True:
        msg = conn.recv_match(type=["LOCAL_POSITION_NED", "SYS_STATUS", "NAMED_VALUE_INT"], blocking=True,
                              timeout=10)
        assert msg is not None, "no SERVED within 10 s"
        kind = msg.get_type()
        if kind == "LOCAL_POSITION_NED":
            local = msg
        elif kind == "SYS_STATUS":
            powers_w.append(msg.voltage_battery / 1000 * msg.current_battery / 100)
        elif msg.name == "SERVED":
            assert local is not None, "SERVED before any position of its tick"
            return msg, local, powers_w


def test_lockstep_fleet_over_mavlink_equals_the_environment_step_by_step(tmp_path):
    n, steps = 3, 32
    record = tmp_path / "run.jsonl"
    overrides = {**FAST_CLIMB, "vehicle.lockstep_timeout_s": 30}
    scenario = load_scenario(overrides={**overrides, "uav.count": n})
    env = BatchedFleetEnv(scenario, n_worlds=1, seed=7)
    actions = np.random.default_rng(3).integers(0, 7, size=(steps, n))
    tick_s = 1.0 / scenario.kinematics.physics_rate_hz
    sim = Sim("--lockstep", "--speedup", "10", "--seed", "7", "--record", str(record), *sim_args(overrides), n=n)
    heard = []  # per step: [(served, position, integrated energy)] per vehicle
    try:
        conns = [sim.connect(i + 1) for i in range(n)]
        for conn in conns:
            set_streams(conn, FEW_STREAMS)
            take_off(conn)
        at_altitude = [wait_at_altitude(conn) for conn in conns]
        for conn in conns:
            drain(conn)  # telemetry piled up while the others climbed: SERVED must find room
        for conn, local in zip(conns, at_altitude, strict=True):
            hold_here(conn, local)
        for k in range(steps + 1):
            step = [read_step(conn) for conn in conns]
            heard.append(step)
            if k == steps:
                break
            pos = np.array([[local.x, local.y, -local.z] for _, local, _ in step])
            for conn, target in zip(conns, action_targets(env.spec, pos, actions[k]), strict=True):
                send_target(conn, *target)
        for conn in conns:
            conn.close()
    finally:
        err = sim.close()
    rows = read_rows(record)
    assert "all 3 vehicles deployed" in err and "late 0;" in err
    w = env.world
    for k in range(steps + 1):
        if k:
            env.step(actions[k - 1][None])
        row = rows[k]
        assert row["step"] == k
        assert [v["served"] for v in row["vehicles"]] == w.link.served_count[0].tolist(), f"step {k}"
        assert [m.value for m, _, _ in heard[k]] == w.link.served_count[0].tolist()
        pos = np.array([[v["x_m"], v["y_m"], v["h_m"]] for v in row["vehicles"]])
        np.testing.assert_allclose(pos, w.uav_pos_m[0], atol=1e-3, err_msg=f"step {k}")
        heard_pos = np.array([[lo.x, lo.y, -lo.z] for _, lo, _ in heard[k]])
        np.testing.assert_allclose(heard_pos, w.uav_pos_m[0], atol=1e-3, err_msg=f"step {k}")
        assert all(v["target_late"] is False for v in row["vehicles"])
        for served, local, _ in heard[k]:
            assert local.time_boot_ms == served.time_boot_ms == round(row["t_s"] * 1000)  # the tick's telemetry first
        if k:
            energy = [v["energy_j"] for v in row["vehicles"]]
            np.testing.assert_allclose(energy, w.uav_energy_j[0], atol=0.5, err_msg=f"step {k}")
            # SYS_STATUS every tick of the step, its V x I the tick's mean power: the sum is the step's energy.
            assert [len(p) for _, _, p in heard[k]] == [scenario.episode.dt_s / tick_s] * n
            integrated = [sum(p) * tick_s for _, _, p in heard[k]]
            np.testing.assert_allclose(integrated, energy, atol=0.5, err_msg=f"step {k}")
    moved = {a for a in actions.flat}
    assert len(moved) == 7  # every action was flown
