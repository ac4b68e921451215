"""Scenario files: defaults with units and sources, and clear refusals of bad input."""

import re

import pytest
import yaml

from sim_bridge.world import ScenarioError, load_scenario, parse_override
from sim_bridge.world.scenario import default_scenario_text


def test_defaults_are_spec_values(scenario):
    assert scenario.area.size_x_m == 1000 and scenario.uav.count == 6
    assert (scenario.uav.h_min_m, scenario.uav.h_max_m) == (210, 400)
    assert (scenario.users.static_count, scenario.users.mobile_count) == (200, 200)
    assert scenario.radio.noise_power_dbm == -130 and scenario.radio.sinr_threshold_db == 5
    assert scenario.radio.carrier_frequency_hz == 2e9 and scenario.radio.bandwidth_hz == 1e6
    assert scenario.antenna.side_lobe_gain_db == float("-inf")
    assert scenario.episode.max_steps == 1500 and scenario.mobility.alpha == 0.75


def test_every_default_has_a_unit_or_meaning_and_a_source_in_its_comment():
    sources = ("paper", "SPEC.md", "authors' code", "Zeng", "Camp", "ours")
    leaves = [line for line in default_scenario_text().splitlines() if re.match(r"^\s+\w+:\s*\S", line)]
    assert len(leaves) > 50
    for line in leaves:
        value, _, comment = line.partition("#")
        assert comment.strip(), f"no comment: {line!r}"
        assert any(s in comment for s in sources), f"no source named: {line!r}"


def test_a_file_changes_only_what_it_names(tmp_path):
    path = tmp_path / "small.yaml"
    path.write_text("uav:\n  count: 3\nradio:\n  tx_power_dbm: 23\n")
    s = load_scenario(path)
    assert s.uav.count == 3 and s.radio.tx_power_dbm == 23.0 and s.radio.bandwidth_hz == 1e6


def test_to_dict_round_trips(scenario):
    assert load_scenario(scenario.to_dict()) == scenario
    assert load_scenario(yaml.safe_load(yaml.safe_dump(scenario.to_dict()))) == scenario


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("radio:\n  tx_power: 20\n", r"unknown key radio\.tx_power; allowed in radio: carrier_frequency_hz"),
        ("radios:\n  tx_power_dbm: 20\n", r"unknown section 'radios'; allowed: area, uav"),
        ("radio:\n  tx_power_dbm: loud\n", r"radio\.tx_power_dbm must be a number \(float\), got 'loud'"),
        ("uav:\n  count: 2.5\n", r"uav\.count must be a whole number, got 2\.5"),
        ("uav:\n  count: true\n", r"uav\.count must be a number"),
        ("energy:\n  climb_power: 1\n", r"energy\.climb_power must be true or false"),
        ("antenna:\n  pattern: dish\n", r"antenna\.pattern must be one of cone, omni, got 'dish'"),
        ("radio:\n  bandwidth_hz: -1\n", r"radio\.bandwidth_hz = -1\.0 is out of range; allowed: \(0, inf\]"),
        ("mobility:\n  alpha: 1.5\n", r"mobility\.alpha = 1\.5 is out of range; allowed: \[0, 1\]"),
        ("uav:\n  x_min_m: 900\n  x_max_m: 100\n", r"uav\.x_min_m \(900\.0\) <= uav\.x_max_m \(100\.0\)"),
        ("uav:\n  initial_altitude_m: 100\n", r"uav\.initial_altitude_m \(100\.0\) must lie in"),
        ("radio: 5\n", r"section 'radio' must be a mapping"),
        ("- 1\n- 2\n", r"a scenario must be a mapping of sections, got list"),
        ("radio: [\n", r"is not valid YAML"),
    ],
)
def test_bad_scenarios_are_refused_naming_the_key_and_what_is_allowed(tmp_path, text, message):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ScenarioError, match=message):
        load_scenario(path)


def test_missing_file_is_named(tmp_path):
    with pytest.raises(ScenarioError, match="cannot read scenario file .*nope.yaml"):
        load_scenario(tmp_path / "nope.yaml")


def test_yaml_1_1_exponents_without_sign_are_read_as_numbers(tmp_path):
    path = tmp_path / "f.yaml"
    path.write_text("radio:\n  carrier_frequency_hz: 5e9\n")
    assert load_scenario(path).radio.carrier_frequency_hz == 5e9


def test_overrides_by_dotted_key_double_underscore_or_section(scenario):
    assert scenario.with_overrides({"uav.count": 4}).uav.count == 4
    assert load_scenario(overrides={"uav__count": 5}).uav.count == 5
    assert load_scenario(overrides={"episode": {"max_steps": 10}}).episode.max_steps == 10
    assert parse_override("radio.tx_power_dbm=23") == ("radio.tx_power_dbm", 23)
    assert parse_override("antenna.pattern=omni") == ("antenna.pattern", "omni")
    with pytest.raises(ScenarioError, match="section.key=value"):
        parse_override("count")
    with pytest.raises(ScenarioError, match="unknown key uav.cnt"):
        scenario.with_overrides({"uav.cnt": 4})
