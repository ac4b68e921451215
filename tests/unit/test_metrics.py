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
