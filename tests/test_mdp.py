"""Observation, actions and the reward of eq. 10-11, every branch."""

import numpy as np
import pytest

from policies.mdp import (
    ACTION_NAMES,
    SPEC_VERSION,
    AgentSpec,
    action_targets,
    encode_observation,
    neighbourhood_connectivity,
    reward,
)


@pytest.fixture
def spec(scenario):
    return AgentSpec.from_scenario(scenario)


def r(c_now, c_prev, nb_now, nb_prev, e_now=100.0, e_prev=100.0):
    return float(reward(np.array(c_now), np.array(c_prev), np.array(nb_now), np.array(nb_prev),
                        np.array(e_now), np.array(e_prev)))


def test_own_connectivity_term_is_plus_one_zero_minus_one():
    # Neighbourhood rose (+1) and equal energies (omega 0): the reward is 1 + {+1, 0, -1}.
    assert r(10, 9, 50, 40) == 2.0
    assert r(10, 10, 50, 40) == 1.0
    assert r(9, 10, 50, 40) == 0.0


def test_cooperative_factor_is_plus_one_only_when_the_neighbourhood_rose():
    assert r(10, 10, 51, 50) == 1.0
    assert r(10, 10, 50, 50) == -1.0  # equal is not a rise
    assert r(10, 10, 49, 50) == -1.0


def test_energy_term_is_the_relative_change_of_step_energy():
    # omega = (e_prev - e_now) / (e_now + e_prev)
    assert r(10, 10, 50, 50, e_now=178.3, e_prev=168.49) == pytest.approx(-1 + (168.49 - 178.3) / (178.3 + 168.49))
    assert r(10, 10, 50, 50, e_now=168.49, e_prev=468.49) == pytest.approx(-1 + 300 / 636.98)
    assert r(10, 10, 50, 50, e_now=0.0, e_prev=0.0) == -1.0  # a grounded UAV: no division by zero


def test_all_branches_combined():
    assert r(12, 10, 60, 50, e_now=150, e_prev=170) == pytest.approx(1 + 20 / 320 + 1)
    assert r(8, 10, 40, 50, e_now=170, e_prev=150) == pytest.approx(-1 - 20 / 320 - 1)


def test_neighbourhood_counts_itself_and_uavs_in_broadcast_range():
    pos = np.array([[0.0, 0, 210], [400, 0, 210], [0, 499, 210], [900, 0, 210]])
    served = np.array([10, 20, 30, 40])
    nb = neighbourhood_connectivity(pos, served, 500.0)
    assert nb.tolist() == [60, 70, 40, 60]
    nb = neighbourhood_connectivity(pos, served, 500.0, active=np.array([True, False, True, True]))
    assert nb.tolist() == [40, 50, 40, 40]  # the inactive UAV broadcasts nothing (but still counts itself)


def test_each_action_moves_one_step_and_stops_at_the_bounds(spec):
    pos = np.array([[500.0, 500.0, 300.0]])
    moves = {name: action_targets(spec, pos, np.array([k]))[0] - pos[0] for k, name in enumerate(ACTION_NAMES)}
    assert moves["+x"].tolist() == [20, 0, 0] and moves["-x"].tolist() == [-20, 0, 0]
    assert moves["+y"].tolist() == [0, 20, 0] and moves["-y"].tolist() == [0, -20, 0]
    assert moves["+z"].tolist() == [0, 0, 15] and moves["-z"].tolist() == [0, 0, -15]
    assert moves["hover"].tolist() == [0, 0, 0]
    edge = np.array([[945.0, 55.0, 395.0]])
    assert action_targets(spec, edge, np.array([0]))[0].tolist() == [950, 55, 395]
    assert action_targets(spec, edge, np.array([3]))[0].tolist() == [945, 50, 395]
    assert action_targets(spec, edge, np.array([4]))[0].tolist() == [945, 55, 400]


def test_an_action_outside_the_table_is_refused_by_name(spec):
    with pytest.raises(ValueError, match="0..6"):
        action_targets(spec, np.zeros((1, 3)), np.array([7]))


def test_observation_is_scaled_to_the_unit_interval(spec):
    obs = encode_observation(spec, np.array([[50.0, 950, 305], [500, 500, 210]]), np.array([40, 0]),
                             np.array([250.0, 168.49]))
    assert obs.dtype == np.float32
    assert obs[0] == pytest.approx([0.0, 1.0, 0.5, 0.1, 0.5])
    assert obs[1] == pytest.approx([0.5, 0.5, 0.0, 0.0, 168.49 / 500])
    outside = encode_observation(spec, np.array([[10.0, 990, 500]]), np.array([0]), np.array([0.0]))
    assert outside[0, :3].tolist() == [0.0, 1.0, 1.0]  # a vehicle reported outside the bounds is clipped


def test_spec_round_trips_and_refuses_another_version(spec):
    assert AgentSpec.from_dict(spec.to_dict()) == spec
    with pytest.raises(ValueError, match="version 99"):
        AgentSpec.from_dict({**spec.to_dict(), "version": 99})
    with pytest.raises(ValueError, match="missing"):
        AgentSpec.from_dict({"x_min_m": 0})
    assert spec.version == SPEC_VERSION
