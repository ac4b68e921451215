"""docs/model.md, the project's model reference, names every leaf key of the default scenario (fast, no processes).

A key added to ``sim_bridge/scenarios/default.yaml`` without a word in the reference fails here, so the reference
stays complete.
"""

from __future__ import annotations

from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[2]
DEFAULTS = ROOT / "sim_bridge" / "scenarios" / "default.yaml"
MODEL_DOC = ROOT / "docs" / "model.md"


def leaf_keys(tree: dict, prefix: str = "") -> list[str]:
    """Dotted names of every leaf of a nested mapping: ``{"radio": {"tx_power_dbm": 20}}`` -> ``radio.tx_power_dbm``."""
    keys = []
    for name, value in tree.items():
        dotted = f"{prefix}{name}"
        keys.extend(leaf_keys(value, dotted + ".") if isinstance(value, dict) else [dotted])
    return keys


def test_leaf_keys_flattens_nested_sections():
    assert leaf_keys({"a": {"b": 1, "c": {"d": 2}}, "e": 3}) == ["a.b", "a.c.d", "e"]


def test_every_default_key_is_documented():
    keys = leaf_keys(yaml.safe_load(DEFAULTS.read_text()))
    assert len(keys) > 50, "default.yaml parsed to too few keys"
    text = MODEL_DOC.read_text()
    missing = [key for key in keys if f"`{key}`" not in text]
    assert not missing, f"docs/model.md does not mention these default.yaml keys (as `section.key`): {missing}"


def test_readme_points_to_the_model_reference():
    readme = (ROOT / "README.md").read_text()
    assert "docs/model.md" in readme
