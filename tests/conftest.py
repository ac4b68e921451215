import pytest

from sim_bridge.world import load_scenario


@pytest.fixture
def scenario():
    return load_scenario()
