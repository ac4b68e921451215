"""Energy efficiency (eq. 6), outage and fairness, and the main job that prints them."""

import json

import numpy as np
import pytest

from policies.baselines import HoverPolicy, RandomPolicy
from policies.evaluation.evaluate import evaluate, main
from sim_bridge.world import EpisodeMetrics, StepMetrics, jain_index


def test_step_ee_is_bits_over_joules():
    rate = np.array([[1e6, 2e6, 0.0, 0.0]])
    m = StepMetrics.compute(rate, np.array([[100.0, 200.0]]), np.array([[2, 0]]), dt_s=1.0)
    assert m.bits[0] == 3e6 and m.energy_j[0] == 300.0
    assert m.ee_bpj[0] == pytest.approx(1e4)
    assert m.outage[0] == pytest.approx(0.5)


def test_episode_ee_is_total_bits_over_total_joules_not_mean_of_ratios():
    ep = EpisodeMetrics(1, 2)
    for rate, energy in (([1e6, 1e6], [100.0]), ([0.0, 0.0], [300.0])):
        r = np.array([rate])
        ep.add(StepMetrics.compute(r, np.array([energy]), np.array([[int(sum(rate) > 0) * 2]]), 1.0), r, 1.0)
    assert ep.ee_bpj[0] == pytest.approx(2e6 / 400.0)
    assert ep.mean_step_ee_bpj[0] == pytest.approx((2e4 + 0) / 2)
    assert ep.outage[0] == pytest.approx(0.5)


@pytest.mark.parametrize("n_worlds, n_users, n_uavs", [(1, 400, 6), (3, 5, 2), (4, 130, 12), (2, 1000, 17),
                                                        (1, 4099, 9)])
def test_compiled_metrics_sum_as_numpy_does_bit_for_bit(n_worlds, n_users, n_uavs):
    """The compiled step metrics and episode totals (numpy's pairwise sums, blocks of 128 and the tree above them)
    give the numpy path's float64 bits, a world with no rate (Jain 0, EE 0 with no energy) included."""
    pytest.importorskip("numba")
    rng = np.random.default_rng(n_users)
    plain, compiled = EpisodeMetrics(n_worlds, n_users), EpisodeMetrics(n_worlds, n_users, compiled=True)
    assert compiled.compiled
    for _ in range(3):
        rate = (rng.random((n_worlds, n_users), dtype=np.float32) * 3e6 * (rng.random((n_worlds, n_users)) > 0.3))
        rate = rate.astype(np.float32)
        energy = rng.random((n_worlds, n_uavs)) * 400.0
        rate[0], energy[-1] = 0.0, 0.0
        served = rng.integers(0, 40, (n_worlds, n_uavs + 1))[:, 1:]  # a strided view, as the radio gives it
        a, b = (StepMetrics.compute(rate, energy, served, 0.5, compiled=c) for c in (False, True))
        for name in ("bits", "energy_j", "ee_bpj", "outage", "jain"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), name
        plain.add(a, rate, 0.5)
        compiled.add(b, rate, 0.5)
    assert plain.summary() == compiled.summary()
    assert np.array_equal(plain.user_bits, compiled.user_bits)


def test_jain_index():
    assert jain_index(np.array([1.0, 1.0, 1.0, 1.0])) == pytest.approx(1.0)
    assert jain_index(np.array([1.0, 0.0, 0.0, 0.0])) == pytest.approx(0.25)
    assert jain_index(np.zeros(4)) == 0.0


def test_hover_spends_exactly_hover_power_and_random_spends_more(scenario):
    hover = evaluate(HoverPolicy(), scenario, episodes=4, steps=50, seed=1)
    rnd = evaluate(RandomPolicy(1), scenario, episodes=4, steps=50, seed=1)
    assert hover["energy_j"] == pytest.approx(6 * 50 * 168.49, rel=1e-9)
    assert rnd["energy_j"] > hover["energy_j"]
    assert 0 < rnd["outage"] < 1 and rnd["ee_bpj"] > 0


def test_uav_eval_prints_and_writes_the_fleet_energy_efficiency(tmp_path, capsys):
    out = tmp_path / "r.json"
    assert main(["--episodes", "3", "--steps", "20", "--uavs", "4", "--set", "radio.tx_power_dbm=23",
                 "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "energy efficiency" in printed and "Mbit/J" in printed
    result = json.loads(out.read_text())
    assert result["uavs"] == 4 and result["episodes"] == 3 and result["ee_bpj"] > 0


def test_uav_eval_refuses_a_bad_override_with_the_reason(capsys):
    assert main(["--set", "radio.tx_power_dbm=loud", "--episodes", "1", "--steps", "1"]) == 2
    assert "radio.tx_power_dbm must be a number" in capsys.readouterr().err


def test_learning_curve_svg_draws_every_episode(tmp_path):
    import xml.dom.minidom

    from policies.training.curves import learning_curve_svg

    csv_path = tmp_path / "metrics.csv"
    rows = "".join(f"{i},{1 - i / 20},{1e6 + 1e5 * i}\n" for i in range(1, 21))
    csv_path.write_text("episode,epsilon,ee_bpj\n" + rows)
    svg = xml.dom.minidom.parseString(learning_curve_svg(csv_path, "test"))
    lines = svg.getElementsByTagName("polyline")
    assert len(lines) == 3 and all(len(p.getAttribute("points").split()) == 20 for p in lines)
