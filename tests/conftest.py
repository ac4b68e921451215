"""Shared fixtures, and the two sets of tests: ``pytest -m unit`` runs the fast ones alone (in-process: no child
process, no socket, no broker, no browser), ``pytest -m e2e`` the ones that fly real processes over loopback.
A file is e2e when it is listed in ``E2E_FILES``; every other test is unit."""

from pathlib import Path

import pytest

from sim_bridge.world import load_scenario

# Files whose tests start processes (uav-sim, agents, the launcher, mosquitto, SITL, chromium, MAVProxy) or
# open sockets.
E2E_FILES = frozenset({
    "test_agent.py", "test_agent_autopilot.py", "test_agent_link.py", "test_bus.py", "test_cli_errors.py",
    "test_fleet.py", "test_mavlink_vehicle.py", "test_payload.py", "test_sim_defects.py", "test_sim_dronekit.py",
    "test_sim_episode.py", "test_sim_gcs.py", "test_sim_reported.py", "test_sitl.py", "test_web.py",
    "test_vocab.py",
})


def pytest_collection_modifyitems(items):
    for item in items:
        item.add_marker(pytest.mark.e2e if Path(str(item.fspath)).name in E2E_FILES else pytest.mark.unit)


@pytest.fixture
def scenario():
    return load_scenario()


@pytest.fixture(autouse=True, scope="session")
def _one_torch_thread():
    """Training tests on one torch thread: two spinning BLAS threads on a busy 2-core machine run several times
    slower than one (the suite must stay inside CI's 10 minutes)."""
    try:
        import torch
    except ImportError:  # the agent's tests need no torch
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
