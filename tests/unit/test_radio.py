"""SINR, association, threshold, rate and the cone antenna (letter eq. 1-3, SPEC.md)."""

import math

import numpy as np
import pytest

from sim_bridge.world import RadioModel, World, load_scenario


def link_for(radio, uavs, users):
    """Link state of one world from plain lists: uavs [[x, y, h], ...], users [[x, y], ...]."""
    uav = np.array(uavs, float)[None]
    xy = np.array(users, float).T[None]
    return radio.link(uav, xy)


@pytest.fixture
def omni():
    return RadioModel.from_scenario(load_scenario(overrides={"antenna.pattern": "omni"}))


@pytest.fixture
def cone(scenario):
    return RadioModel.from_scenario(scenario)


def test_channel_gain_at_1m_is_minus_38_46_db(cone):
    beta = cone.rx_power_at_1m_w / 0.1  # P = 20 dBm = 0.1 W
    assert 10 * math.log10(beta) == pytest.approx(-38.46, abs=0.01)


def test_two_uav_sinr_worked_by_hand(omni):
    # UAV A at (0, 0, 200 m), UAV B at (300, 0, 200 m); beta P = 1.43801e-5 W at 1 m, noise 1e-16 W.
    # User 1 under A:      d_A^2 = 40,000, d_B^2 = 130,000 -> SINR = (1/40000) / (1/130000 + 1e-16/1.43801e-5)
    #                      = 3.249998 = 5.1188 dB > 5 dB: connected to A, rate = 1 MHz * log2(4.249998) = 2.0875 Mbit/s.
    # User 2 at (100, 0):  d_A^2 = 50,000, d_B^2 = 80,000  -> SINR = 1.599999 = 2.0412 dB < 5 dB: not connected.
    link = link_for(omni, [[0, 0, 200], [300, 0, 200]], [[0, 0], [100, 0]])
    sinr_db = 10 * np.log10(link.sinr[0])
    assert sinr_db[0] == pytest.approx(5.1188, abs=1e-3)
    assert sinr_db[1] == pytest.approx(2.0412, abs=1e-3)
    assert link.served_by[0].tolist() == [0, -1]
    assert link.rate_bps[0, 0] == pytest.approx(2.0875e6, rel=1e-4)
    assert link.rate_bps[0, 1] == 0.0
    assert link.served_count[0].tolist() == [1, 0]


def test_user_associates_with_the_strongest_uav(omni):
    link = link_for(omni, [[0, 0, 210], [1000, 0, 210], [500, 900, 210]], [[950, 0], [20, 10], [500, 880]])
    assert link.served_by[0].tolist() == [1, 0, 2]
    assert link.served_count[0].tolist() == [1, 1, 1]


def test_threshold_decides_connection(omni):
    # By symmetry the user halfway between two equal UAVs has SINR just under 0 dB.
    link = link_for(omni, [[0, 0, 210], [400, 0, 210]], [[200, 0]])
    assert link.sinr[0, 0] == pytest.approx(1.0, rel=1e-4) and link.served_by[0, 0] == -1
    low = RadioModel.from_scenario(load_scenario(overrides={"antenna.pattern": "omni", "radio.sinr_threshold_db": -1}))
    assert link_for(low, [[0, 0, 210], [400, 0, 210]], [[200, 0]]).served_by[0, 0] == 0


def test_without_interference_sinr_is_the_snr(omni):
    link = link_for(omni, [[0, 0, 300]], [[0, 0]])
    snr = omni.rx_power_at_1m_w / 300**2 / omni.noise_w
    assert link.sinr[0, 0] == pytest.approx(snr, rel=1e-5)


def test_cone_footprint_radius_is_0_681_h(cone):
    assert cone.footprint_ratio == pytest.approx(0.681, abs=5e-4)
    h = 300.0
    link = link_for(cone, [[500, 500, h]], [[500 + 0.680 * h, 500], [500, 500 - 0.683 * h]])
    assert link.served_by[0].tolist() == [0, -1]
    assert link.sinr[0, 1] == 0.0  # outside the main lobe nothing arrives (side-lobe gain 0)


def test_cone_blocks_interference_from_uavs_whose_footprint_misses_the_user(cone, omni):
    # B is 300 m away at 210 m: its footprint (143 m) misses the user, so A's SINR is its SNR.
    link = link_for(cone, [[0, 0, 210], [300, 0, 210]], [[10, 0]])
    snr = cone.rx_power_at_1m_w / (10**2 + 210**2) / cone.noise_w
    assert link.sinr[0, 0] == pytest.approx(snr, rel=1e-5)
    assert link_for(omni, [[0, 0, 210], [300, 0, 210]], [[10, 0]]).sinr[0, 0] < snr / 100


def test_side_lobe_gain_scales_power_outside_the_cone():
    radio = RadioModel.from_scenario(load_scenario(overrides={"antenna.side_lobe_gain_db": -20.0}))
    inside, outside = [[500.0, 500.0]], [[900.0, 500.0]]
    p_in = radio.received_power_w(np.array([[[500.0, 500, 210]]]), np.array(inside).T[None])
    p_out = radio.received_power_w(np.array([[[500.0, 500, 210]]]), np.array(outside).T[None])
    assert p_in[0, 0, 0] == pytest.approx(radio.rx_power_at_1m_w / 210**2, rel=1e-5)
    assert p_out[0, 0, 0] == pytest.approx(0.01 * radio.rx_power_at_1m_w / (400**2 + 210**2), rel=1e-5)


@pytest.mark.parametrize("n_uavs", [2, 6, 12, 20])
@pytest.mark.parametrize("pattern", ["cone", "omni"])
def test_association_sinr_and_rate_match_a_plain_float64_computation(n_uavs, pattern):
    """The fast path (float32, matrix product, tagged maxima) against the equations written out directly."""
    s = load_scenario(overrides={"uav.count": n_uavs, "antenna.pattern": pattern})
    radio = RadioModel.from_scenario(s)
    rng = np.random.default_rng(n_uavs)
    uav = np.concatenate([rng.uniform(50, 950, (5, n_uavs, 2)), rng.uniform(210, 400, (5, n_uavs, 1))], axis=-1)
    users = rng.uniform(0, 1000, (5, 2, 400)).astype(np.float32)
    link = radio.link(uav, users)

    d2 = ((users[:, None, 0, :] - uav[..., 0, None]) ** 2 + (users[:, None, 1, :] - uav[..., 1, None]) ** 2
          + uav[..., 2, None] ** 2)
    power = radio.rx_power_at_1m_w / d2
    if pattern == "cone":
        half_angle = math.radians(s.antenna.cone_half_angle_deg)
        power = np.where(d2 <= (uav[..., 2, None] / math.cos(half_angle)) ** 2, power, 0.0)
    best = power.max(axis=1)
    sinr = best / (power.sum(axis=1) - best + radio.noise_w)
    connected = sinr > radio.sinr_threshold
    served = np.where(connected, power.argmax(axis=1), -1)
    assert not connected.all()
    if pattern == "cone" or n_uavs == 2:
        assert connected.any()  # (omni fleets of 6 and more are interference-limited: nobody reaches 5 dB)
    margin = np.abs(10 * np.log10(np.maximum(sinr, 1e-30)) - s.radio.sinr_threshold_db) > 1e-3  # not on the edge
    assert np.array_equal(link.served_by[margin], served[margin])
    reached = sinr > 1e-6
    assert link.sinr[reached] == pytest.approx(sinr[reached], rel=1e-4)
    assert link.rate_bps == pytest.approx(np.where(connected, 1e6 * np.log2(1 + sinr), 0.0), rel=1e-4, abs=1e-3)
    counts = np.stack([(link.served_by == j).sum(axis=1) for j in range(n_uavs)], axis=1)
    assert np.array_equal(link.served_count, counts)


def test_an_inactive_uav_neither_serves_nor_interferes(omni):
    uav = np.array([[[0.0, 0, 210], [600, 0, 210]]])
    users = np.array([[[600.0], [0.0]]])
    both = omni.link(uav, users)
    only_first = omni.link(uav, users, active=np.array([[True, False]]))
    assert both.served_by[0, 0] == 1
    assert only_first.served_by[0, 0] == 0
    assert only_first.sinr[0, 0] == pytest.approx(omni.rx_power_at_1m_w / (600**2 + 210**2) / omni.noise_w, rel=1e-5)


def test_batched_worlds_are_independent(scenario):
    big = World(scenario, n_worlds=3, seed=5)
    for b in range(3):
        alone = big.radio.link(big.uav_pos_m[b:b + 1], big.user_xy_m[b:b + 1])
        assert np.array_equal(alone.served_by[0], big.link.served_by[b])
        assert np.array_equal(alone.rate_bps[0], big.link.rate_bps[b])


def test_snapshot_has_the_documented_arrays(scenario):
    snap = World(scenario, seed=2).snapshot()
    shapes = {"uav_pos_m": (6, 3), "uav_speed_mps": (6,), "uav_energy_j": (6,), "user_pos_m": (400, 2),
              "served_by": (400,), "sinr_db": (400,), "rate_bps": (400,)}
    for key, shape in shapes.items():
        assert snap[key].shape == shape, key
    connected = snap["served_by"] >= 0
    assert np.all(snap["sinr_db"][connected] > 5.0)
    assert np.all(snap["rate_bps"][~connected] == 0) and np.all(snap["rate_bps"][connected] > 0)


@pytest.mark.parametrize("side_lobe_db", [-3.0, -1.0, -10.0, -20.0])
@pytest.mark.parametrize("n_uavs", [6, 16])
def test_side_lobe_association_matches_a_brute_force_argmax(side_lobe_db, n_uavs):
    """With a finite side lobe the serving UAV is the strongest one, over many random worlds with UAVs switched off.

    The brute force is float64 and written out directly; users within 1e-4 of a tie, or of the threshold, may go
    either way (float32 and the tag bits), and must then be served by one of the tied UAVs or by none.
    """
    s = load_scenario(overrides={"uav.count": n_uavs, "antenna.side_lobe_gain_db": side_lobe_db,
                                 "radio.sinr_threshold_db": -6.0})
    radio = RadioModel.from_scenario(s)
    rng = np.random.default_rng(int(-side_lobe_db) * 100 + n_uavs)
    n_worlds = 200
    uav = np.concatenate([rng.uniform(0, 1000, (n_worlds, n_uavs, 2)),
                          rng.uniform(100, 400, (n_worlds, n_uavs, 1))], axis=-1)
    users = rng.uniform(0, 1000, (n_worlds, 2, 400)).astype(np.float32)
    active = rng.random((n_worlds, n_uavs)) < 0.8
    link = radio.link(uav, users, active)

    d2 = ((users[:, None, 0, :] - uav[..., 0, None]) ** 2 + (users[:, None, 1, :] - uav[..., 1, None]) ** 2
          + uav[..., 2, None] ** 2)
    cone_ratio = d2 / (uav[..., 2, None] / math.cos(math.radians(s.antenna.cone_half_angle_deg))) ** 2
    inside = cone_ratio <= 1.0
    gain = np.where(inside, 1.0, 10 ** (side_lobe_db / 10)) * active[..., None]
    power = gain * radio.rx_power_at_1m_w / d2
    order = np.sort(power, axis=1)
    best, second = order[:, -1], order[:, -2]
    sinr = best / (power.sum(axis=1) - best + radio.noise_w)
    served = np.where(sinr > radio.sinr_threshold, power.argmax(axis=1), -1)

    assert link.served_by.min() >= -1 and link.served_by.max() < n_uavs
    on_edge = (np.abs(cone_ratio - 1) < 1e-4).any(axis=1)  # float32 d^2 may put the user on either side of it
    clear = (best > second * (1 + 1e-4)) & (np.abs(sinr / radio.sinr_threshold - 1) > 1e-4) & ~on_edge
    assert (served[clear] >= 0).mean() > 0.2  # the test sees many served users, not only outages
    assert np.array_equal(link.served_by[clear], served[clear])
    chosen = np.take_along_axis(power, np.maximum(link.served_by, 0)[:, None], axis=1)[:, 0]
    unclear = ~clear & ~on_edge & (link.served_by >= 0)
    assert np.all(chosen[unclear] >= best[unclear] * (1 - 1e-4))
    # (float32 interference = total - best: ~1e-7 of the total, a 1e-3 relative error where the signal is 1e4x it)
    assert link.sinr[~on_edge] == pytest.approx(sinr[~on_edge].astype(np.float32), rel=1e-3, abs=1e-30)
    counts = np.stack([(link.served_by == j).sum(axis=1) for j in range(n_uavs)], axis=1)
    assert np.array_equal(link.served_count, counts)


@pytest.mark.parametrize("n_uavs, antenna", [(1, {}), (6, {}), (16, {}), (17, {}), (6, {"pattern": "omni"}),
                                             (6, {"side_lobe_gain_db": -20.0})])
def test_compiled_link_gives_the_numpy_links_numbers_bit_for_bit(n_uavs, antenna):
    pytest.importorskip("numba")
    import dataclasses

    overrides = {"uav.count": n_uavs, **{f"antenna.{key}": value for key, value in antenna.items()}}
    w = World(load_scenario(overrides=overrides), n_worlds=120, seed=n_uavs)
    rng = np.random.default_rng(n_uavs)
    pos = np.concatenate([rng.uniform(0, 1000, (120, n_uavs, 2)), rng.uniform(210, 400, (120, n_uavs, 1))], -1)
    active = rng.random((120, n_uavs)) > 0.2
    numpy_radio = dataclasses.replace(w.radio, compiled=False)
    for act in (None, active):
        fused, plain = w.radio.link(pos, w._user_feat, act), numpy_radio.link(pos, w._user_feat, act)
        for field in ("served_by", "sinr", "rate_bps", "served_count"):
            assert np.array_equal(getattr(fused, field).view(np.uint8), getattr(plain, field).view(np.uint8)), field
