"""Observation, actions and the reward of eq. 10-11, every branch."""

import dataclasses

import numpy as np
import pytest

from policies import mdp_one
from policies.mdp import (
    ACTION_NAMES,
    SPEC_VERSION,
    SPEC_VERSIONS,
    AgentSpec,
    action_targets,
    encode_neighbour_observation,
    encode_observation,
    fleet_observation,
    nearest_neighbours,
    neighbourhood_connectivity,
    neighbourhood_totals,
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


def test_neighbour_slots_hold_the_nearest_heard_neighbours_offsets_and_users_then_zeros(scenario):
    spec = AgentSpec.from_scenario(scenario, neighbour_slots=3)
    assert spec.obs_dim == 20 and spec.version == SPEC_VERSION == 3
    own = np.array([500.0, 500.0, 300.0])
    neighbours = np.array([[500.0, 900.0, 300.0],   # 400 m: heard, second nearest
                           [600.0, 500.0, 240.0],   # 117 m: heard, nearest
                           [500.0, 50.0, 300.0],    # 450 m but flagged invalid (e.g. a stale entry)
                           [950.0, 950.0, 400.0]])  # 644 m: beyond the 500 m broadcast range
    obs = encode_neighbour_observation(spec, own, 40, 168.48, neighbours, np.array([20, 40, 80, 100]),
                                       np.array([True, True, False, True]))
    assert obs.shape == (20,) and obs.dtype == np.float32
    assert obs[:5] == pytest.approx(encode_observation(spec, own, np.array(40), np.array(168.48)))
    assert obs[5:10] == pytest.approx([100 / 500, 0.0, -60 / 500, 40 / 400, 1.0])
    assert obs[10:15] == pytest.approx([0.0, 400 / 500, 0.0, 20 / 400, 1.0])
    assert obs[15:].tolist() == [0.0] * 5  # nobody else heard: an empty slot
    # a drone that hears nobody, and the letter's observation (no slots) from the same call
    alone = encode_neighbour_observation(spec, own, 40, 168.48, np.zeros((0, 3)), np.zeros(0))
    assert alone[5:].tolist() == [0.0] * 15
    letter = AgentSpec.from_scenario(scenario)
    assert encode_neighbour_observation(letter, own, 40, 168.48, neighbours, np.ones(4)).shape == (5,)


def _same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


@pytest.mark.filterwarnings("ignore:overflow encountered in cast")  # an energy beyond float32: inf, as cast
@pytest.mark.parametrize("slots", [0, 1, 3, 7])
def test_one_uavs_observation_in_python_floats_is_the_array_codes_bit_for_bit(scenario, slots):
    """policies.mdp_one (the agent daemon's call, every step): mdp's numbers to the bit, for one UAV as for the
    fleet's batched call (NaN, -0.0, positions outside the bounds, neighbours at the range, ties in distance)."""
    spec = AgentSpec.from_scenario(scenario, neighbour_slots=slots)
    rng = np.random.default_rng(slots)
    r_m = spec.broadcast_range_m
    for i in range(600):
        own = rng.uniform(-200, 1200, 3) if i % 5 else rng.choice([0.0, -0.0, 50.0, 950.0, np.nan], 3)
        m = int(rng.integers(0, 9))
        nb = own + rng.uniform(-1.3, 1.3, (m, 3)) * r_m
        if m >= 2 and i % 3 == 0:
            nb[1] = own + (nb[0] - own)[[1, 0, 2]]  # the same distance as neighbour 0
            nb[0, 0] = own[0] + r_m  # exactly at the range
        served = rng.integers(0, spec.n_users + 50, m)
        c = int(rng.choice([0, 7, spec.n_users, spec.n_users + 9]))
        e = float(rng.choice([0.0, -0.0, 168.48, 1e300, np.inf, rng.uniform(0, 2000)]))
        one = mdp_one.neighbour_observation(spec, tuple(own), c, e, [tuple(p) for p in nb], served.tolist())
        array_code = encode_neighbour_observation(spec, own, np.float64(c), np.float64(e), nb, served.astype(float))
        batched = encode_neighbour_observation(spec, own[None], np.array([c]), np.array([e]), nb[None],
                                               served[None], np.ones((1, m), dtype=bool))[0]
        assert _same_bits(one, array_code) and _same_bits(one, batched), (i, one, array_code)
        own_only = encode_observation(spec, own, np.float64(c), np.float64(e))
        assert _same_bits(mdp_one.observation(spec, own, c, e), own_only), (i, own_only)


def test_one_uavs_target_in_python_floats_is_the_array_codes_bit_for_bit(spec):
    rng = np.random.default_rng(3)
    for i in range(300):
        pos = rng.uniform(-100, 1100, 3) if i % 7 else rng.choice([np.nan, 50.0, 400.0, 1e9], 3)
        for action in range(len(ACTION_NAMES)):
            expected = action_targets(spec, pos, np.int64(action))
            assert _same_bits(mdp_one.action_target(spec, tuple(pos), action), expected), (pos, action)
    with pytest.raises(ValueError, match="hover"):
        mdp_one.action_target(spec, (0.0, 0.0, 0.0), len(ACTION_NAMES))


def test_the_fleet_observation_gives_each_uav_the_others_and_never_itself(scenario):
    spec = AgentSpec.from_scenario(scenario, neighbour_slots=2)
    pos = np.array([[[100.0, 100, 300], [200, 100, 300], [900, 900, 300]]])
    obs = fleet_observation(spec, pos, np.array([[10, 20, 30]]), np.full((1, 3), 168.0),
                            active=np.array([[True, True, True]]))
    assert obs.shape == (1, 3, 15)
    assert obs[0, 0, 5:10] == pytest.approx([0.2, 0.0, 0.0, 20 / 400, 1.0])  # UAV 1 seen from UAV 0
    assert obs[0, 1, 5:10] == pytest.approx([-0.2, 0.0, 0.0, 10 / 400, 1.0])
    assert obs[0, 0, 10:].tolist() == [0.0] * 5 and obs[0, 2, 5:].tolist() == [0.0] * 10  # UAV 2 is out of range
    dead = fleet_observation(spec, pos, np.array([[10, 20, 30]]), np.full((1, 3), 168.0),
                             active=np.array([[True, False, True]]))
    assert dead[0, 0, 5:].tolist() == [0.0] * 10  # an inactive UAV broadcasts nothing


def test_older_specs_read_as_they_were_meant_and_cannot_carry_what_they_did_not_know(spec):
    later = ("neighbour_slots", "coop_tie", "neighbourhood_nearest")
    v1 = {k: v for k, v in spec.to_dict().items() if k not in later} | {"version": 1}
    old = AgentSpec.from_dict(v1)
    assert (old.version, old.neighbour_slots, old.obs_dim) == (1, 0, 5)
    assert (old.coop_tie, old.neighbourhood_nearest) == (-1.0, 0)  # the letter's reward
    with pytest.raises(ValueError, match="neighbour_slots must be a non-negative integer"):
        AgentSpec.from_dict({**v1, "neighbour_slots": 2})
    v2 = AgentSpec.from_dict({**v1, "version": 2, "neighbour_slots": 3})
    assert (v2.neighbour_slots, v2.coop_tie, v2.neighbourhood_nearest) == (3, -1.0, 0)
    with pytest.raises(ValueError, match="version 2 knows only the letter's reward"):
        AgentSpec.from_dict({**v1, "version": 2, "coop_tie": 0.0})
    assert SPEC_VERSIONS == (1, 2, 3)
    with pytest.raises(ValueError, match="version 4 is not supported"):
        AgentSpec.from_dict({**spec.to_dict(), "version": 4})


def test_the_tie_value_is_the_cooperative_term_when_the_neighbourhood_did_not_change():
    one = np.ones(3)
    nb_now, nb_prev = np.array([5.0, 5.0, 4.0]), np.array([4.0, 5.0, 5.0])  # rose, same, fell
    letter = reward(one, one, nb_now, nb_prev, one, one)
    authors = reward(one, one, nb_now, nb_prev, one, one, coop_tie=0.0)
    assert letter.tolist() == [1.0, -1.0, -1.0]
    assert authors.tolist() == [1.0, 0.0, -1.0]


def test_the_nearest_neighbourhood_is_the_k_nearest_others_at_any_range_against_their_own_past(spec):
    nearest = dataclasses.replace(spec, neighbourhood_nearest=2)
    # UAV 0 at the origin; 1 at 100 m, 2 at 300 m, 3 at 2 km (out of broadcast range, but among the 2 nearest of 3).
    pos = np.array([[0.0, 0, 300], [100, 0, 300], [300, 0, 300], [2000, 0, 300]])
    mask = nearest_neighbours(pos, 2)
    assert mask[0].tolist() == [0, 1, 1, 0]  # never itself
    assert mask[3].tolist() == [0, 1, 1, 0]  # 1 at 1900 m and 2 at 1700 m: both, whatever the range
    assert nearest_neighbours(pos, 2, active=np.array([True, False, True, True]))[0].tolist() == [0, 0, 1, 1]
    assert nearest_neighbours(pos[:2], 3)[0].tolist() == [0, 1]  # fewer others than k: all of them
    served_now, served_prev = np.array([10.0, 20, 30, 40]), np.array([99.0, 25, 30, 0])
    now, before = neighbourhood_totals(nearest, pos, served_now, served_prev, np.zeros(4))
    assert now[0] == 50 and before[0] == 55  # UAVs 1 and 2 now vs the same two a step earlier; own 10 vs 99 ignored
    # The letter's neighbourhood: itself and everyone within 500 m now, against j's own total of a step earlier.
    now, before = neighbourhood_totals(spec, pos, served_now, served_prev, np.full(4, 7.0))
    assert now.tolist() == [60, 60, 60, 40] and before.tolist() == [7.0] * 4
