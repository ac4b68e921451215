"""Which neighbours a spec-2 decision waits for at a world step: those that can be within broadcast range now.

One last heard farther than the range plus what it can fly since (twice the policy's longest move per step it is
behind) cannot enter the observation, so the decision does not wait for its message; a policy whose reward counts
the k nearest waits for everyone."""

from collections import Counter

import pytest

from sim_bridge.world import load_scenario
from tests.support.agentfleet import write_checkpoint
from uav_ctrl.bus.table import Neighbour
from uav_ctrl.policy import load_agent_policy
from uav_ctrl.steps import StepLoop
from uav_ctrl.vehicle import Vehicle


def _loop(tmp_path, **overrides) -> StepLoop:
    scenario = load_scenario(None, {"agent.broadcast_range_m": 300.0, "agent.horizontal_step_m": 20.0,
                                    "agent.vertical_step_m": 15.0, **overrides})
    loop = StepLoop(Vehicle("udpout:127.0.0.1:9"), Counter())
    loop.policy = load_agent_policy(write_checkpoint(tmp_path / "p.safetensors", scenario, 2, neighbour_slots=2), 0)
    return loop


def _at(x_m: float, step: int | None = 9, t_s: float = 9.0) -> Neighbour:
    return Neighbour(sysid=2, boot="0123456789abcdef", seq=1, t_s=t_s, pos_m=(x_m, 0.0, 100.0), served=3,
                     received_s=0.0, step=step)


def test_a_neighbour_out_of_reach_of_the_range_is_not_waited_for(tmp_path):
    loop, own = _loop(tmp_path), (0.0, 0.0, 100.0)
    reach_m = 2 * 25.0  # twice the longest move, hypot(20, 15) m, for the one step it is behind
    assert loop._may_be_in_range(_at(300.0 + reach_m), own, 10.0, 10)
    assert not loop._may_be_in_range(_at(300.0 + reach_m + 0.5), own, 10.0, 10)
    # three steps behind (it missed two): it may have flown three times as far
    assert loop._may_be_in_range(_at(300.0 + 3 * reach_m, step=7), own, 10.0, 10)
    assert not loop._may_be_in_range(_at(300.0 + 3 * reach_m + 0.5, step=7), own, 10.0, 10)
    # a fleet on one clock without STEP: steps behind by the vehicle time
    assert loop._may_be_in_range(_at(300.0 + 2 * reach_m, step=None, t_s=8.0), own, 10.0, None)
    assert not loop._may_be_in_range(_at(300.0 + 2 * reach_m + 0.5, step=None, t_s=8.0), own, 10.0, None)


@pytest.mark.parametrize("far_m", [400.0, 5000.0])
def test_a_policy_counting_its_k_nearest_waits_for_every_neighbour(tmp_path, far_m):
    loop = _loop(tmp_path, **{"agent.neighbourhood_nearest": 2, "agent.coop_tie": 0.0})
    assert loop._may_be_in_range(_at(far_m), (0.0, 0.0, 100.0), 10.0, 10)
