import pytest

from sim_bridge.world import load_scenario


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
