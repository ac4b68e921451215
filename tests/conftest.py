"""Shared fixtures, and the two sets of tests, decided by the folder a file is in: ``tests/unit/`` holds the fast
in-process ones (``pytest -m unit``), ``tests/e2e/`` the ones that start real processes (uav-sim, agents, the
launcher, mosquitto, SITL, chromium, MAVProxy) or open sockets over loopback (``pytest -m e2e``). Plain ``pytest``
runs both. Helpers the files share are the package ``tests.support``."""

from pathlib import Path

import pytest

from sim_bridge.world import load_scenario

HERE = Path(__file__).resolve().parent
MARKER_OF_FOLDER = {HERE / "unit": pytest.mark.unit, HERE / "e2e": pytest.mark.e2e}


def pytest_collection_modifyitems(items):
    for item in items:
        path = Path(item.path).resolve()
        markers = [m for folder, m in MARKER_OF_FOLDER.items() if path.is_relative_to(folder)]
        if not markers:  # a file added at the old flat place would silently join no set
            raise pytest.UsageError(f"{item.path}: test files live in tests/unit/ (in-process) or tests/e2e/ "
                                    "(processes, sockets)")
        item.add_marker(markers[0])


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
