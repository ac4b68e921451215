"""Scenario: every number of the world, the vehicles and the agents, loaded from YAML and checked.

The defaults, with their units and sources, live in ``sim_bridge/scenarios/default.yaml``; the dataclasses here
carry only the types and allowed ranges, so a number can never hide in code. A user's scenario file names only
what it changes. Unknown keys, wrong types and out-of-range values are refused with a :class:`ScenarioError`
naming the key and what is allowed.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from .scenario_checks import ScenarioError, check_relations, check_value

__all__ = ["SETUPS", "Scenario", "ScenarioError", "load_scenario", "default_scenario_text", "parse_override",
           "setup_scenario_text"]

# The named set-ups of SPEC.md ("Two set-ups to reproduce"): the world part of each is a scenario overlay in
# sim_bridge/scenarios/ (None: the defaults are that set-up). The training part lives in policies.training.setups.
SETUPS: dict[str, str | None] = {"letter": None, "authors": "authors.yaml"}


def _num(lo: float = -math.inf, hi: float = math.inf, *, lo_open: bool = False, hi_open: bool = False) -> Any:
    return field(metadata={"range": (lo, hi, lo_open, hi_open)})


def _choice(*choices: str) -> Any:
    return field(metadata={"choices": choices})


def _text(pattern: str, example: str) -> Any:
    return field(metadata={"pattern": pattern, "example": example})


@dataclass(frozen=True)
class Area:
    size_x_m: float = _num(0, lo_open=True)
    size_y_m: float = _num(0, lo_open=True)


@dataclass(frozen=True)
class Uav:
    count: int = _num(1, 1000)
    x_min_m: float = _num(0)
    x_max_m: float = _num(0)
    y_min_m: float = _num(0)
    y_max_m: float = _num(0)
    h_min_m: float = _num(0, lo_open=True)
    h_max_m: float = _num(0, lo_open=True)
    initial_altitude_m: float = _num(0)


@dataclass(frozen=True)
class Users:
    static_count: int = _num(0, 1_000_000)
    mobile_count: int = _num(0, 1_000_000)
    hotspot_count: int = _num(0, 1000)
    hotspot_sigma_m: float = _num(0)
    hotspot_share: float = _num(0, 1)
    hotspot_margin_m: float = _num(0)


@dataclass(frozen=True)
class Mobility:
    alpha: float = _num(0, 1)
    speed_min_mps: float = _num(0)
    speed_max_mps: float = _num(0)
    speed_noise_std_mps: float = _num(0)
    direction_noise_std_rad: float = _num(0)


@dataclass(frozen=True)
class Radio:
    carrier_frequency_hz: float = _num(0, lo_open=True)
    path_loss_exponent: float = _num(1, 8)
    tx_power_dbm: float = _num(-50, 60)
    noise_power_dbm: float = _num(-250, 0)
    bandwidth_hz: float = _num(0, lo_open=True)
    sinr_threshold_db: float = _num(-50, 80)


@dataclass(frozen=True)
class Antenna:
    pattern: str = _choice("cone", "omni")
    cone_half_angle_deg: float = _num(0, 90, lo_open=True, hi_open=True)
    side_lobe_gain_db: float = _num(-math.inf, 0)


@dataclass(frozen=True)
class Energy:
    blade_profile_power_w: float = _num(0)
    induced_power_w: float = _num(0)
    rotor_tip_speed_mps: float = _num(0, lo_open=True)
    hover_induced_velocity_mps: float = _num(0, lo_open=True)
    fuselage_drag_ratio: float = _num(0)
    air_density_kgpm3: float = _num(0)
    rotor_solidity: float = _num(0)
    rotor_disc_area_m2: float = _num(0)
    climb_power: bool = field(metadata={})
    weight_n: float = _num(0)


@dataclass(frozen=True)
class Battery:
    capacity_mah: float = _num(0, lo_open=True)
    nominal_voltage_v: float = _num(0, lo_open=True)

    @property
    def capacity_j(self) -> float:
        return self.capacity_mah * 1e-3 * 3600.0 * self.nominal_voltage_v


@dataclass(frozen=True)
class Kinematics:
    model: str = _choice("ideal", "point_mass")
    max_horizontal_speed_mps: float = _num(0, lo_open=True)
    max_vertical_speed_mps: float = _num(0, lo_open=True)
    max_acceleration_mps2: float = _num(0, lo_open=True)
    physics_rate_hz: float = _num(0, 10_000, lo_open=True)
    takeoff_climb_rate_mps: float = _num(0, lo_open=True)
    landing_descent_rate_mps: float = _num(0, lo_open=True)


@dataclass(frozen=True)
class Episode:
    dt_s: float = _num(0, 3600, lo_open=True)
    max_steps: int = _num(1, 10_000_000)
    layout: str = _choice("fresh", "fixed")
    layout_seed: int = _num(0, 2**63 - 1)


@dataclass(frozen=True)
class Agent:
    horizontal_step_m: float = _num(0)
    vertical_step_m: float = _num(0)
    broadcast_range_m: float = _num(0)
    energy_scale_j: float = _num(0, lo_open=True)
    coop_tie: float = _num(-1, 1)
    neighbourhood_nearest: int = _num(0, 1000)


@dataclass(frozen=True)
class Vehicle:
    home_lat_deg: float = _num(-90, 90)
    home_lon_deg: float = _num(-180, 180)
    home_amsl_m: float = _num(-500, 9000)
    controller_timeout_s: float = _num(0, lo_open=True)
    controller_failsafe: str = _choice("brake", "rtl", "land")
    low_battery_fraction: float = _num(0, 1)
    rtl_altitude_m: float = _num(0)
    peer_timeout_s: float = _num(0, lo_open=True)
    lockstep_timeout_s: float = _num(0, lo_open=True)
    episode_start: str = _choice("deployed", "boot")
    start_tolerance_m: float = _num(0)
    episode_start_timeout_s: float = _num(0, lo_open=True)
    max_peers: int = _num(1, 100_000)
    signature_memory_frames: int = _num(1, 10_000_000)
    velocity_timeout_s: float = _num(0, lo_open=True)
    log_interval_s: float = _num(0)
    heading_min_speed_mps: float = _num(0)
    battery_cells: int = _num(1, 100)
    full_throttle_power_w: float = _num(0, lo_open=True)
    gps_fix_type: int = _num(0, 8)
    gps_hdop: float = _num(0, 655.34)
    gps_vdop: float = _num(0, 655.34)
    gps_satellites: int = _num(0, 254)
    firmware_version: str = _text(r"\d{1,2}\.\d{1,2}\.\d{1,2}", "4.5.0")
    heartbeat_interval_s: float = _num(0, lo_open=True)
    position_interval_s: float = _num(0, lo_open=True)
    attitude_interval_s: float = _num(0, lo_open=True)
    vfr_hud_interval_s: float = _num(0, lo_open=True)
    sys_status_interval_s: float = _num(0, lo_open=True)
    battery_status_interval_s: float = _num(0, lo_open=True)
    gps_raw_interval_s: float = _num(0, lo_open=True)
    extended_sys_state_interval_s: float = _num(0, lo_open=True)


@dataclass(frozen=True)
class Scenario:
    """The whole scenario; sections mirror the YAML file. Build it with :func:`load_scenario`."""

    area: Area
    uav: Uav
    users: Users
    mobility: Mobility
    radio: Radio
    antenna: Antenna
    energy: Energy
    battery: Battery
    kinematics: Kinematics
    episode: Episode
    agent: Agent
    vehicle: Vehicle

    @property
    def n_users(self) -> int:
        return self.users.static_count + self.users.mobile_count

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """Plain nested dict (YAML/JSON-ready) that :func:`load_scenario` accepts back."""
        return dataclasses.asdict(self)

    def with_overrides(self, overrides: Mapping[str, Any]) -> Scenario:
        """A new scenario with ``{"section.key": value}`` or ``{"section": {...}}`` applied and checked."""
        return _build(_merge(self.to_dict(), _nest(overrides), "override"))


def default_scenario_text() -> str:
    """The shipped default scenario file, comments (units and sources) included."""
    return resources.files("sim_bridge.scenarios").joinpath("default.yaml").read_text(encoding="utf-8")


def setup_scenario_text(setup: str) -> str | None:
    """The scenario overlay of set-up ``setup`` (comments included), None for one that changes nothing."""
    if setup not in SETUPS:
        raise ScenarioError(f"unknown set-up {setup!r}; allowed: {', '.join(SETUPS)}")
    name = SETUPS[setup]
    return None if name is None else resources.files("sim_bridge.scenarios").joinpath(name).read_text("utf-8")


def load_scenario(
    path: str | Path | Mapping[str, Any] | None = None, overrides: Mapping[str, Any] | None = None,
    setup: str = "letter",
) -> Scenario:
    """Defaults, then set-up ``setup``'s overlay, then the file (or mapping) at ``path``, then ``overrides``
    (dotted keys or nested dicts)."""
    base = yaml.safe_load(default_scenario_text())
    overlay = setup_scenario_text(setup)
    if overlay is not None:
        base = _merge(base, yaml.safe_load(overlay), f"set-up {setup}")
    if path is not None:
        if isinstance(path, Mapping):
            user, origin = dict(path), "scenario"
        else:
            origin = str(path)
            try:
                text = Path(path).read_text(encoding="utf-8")
            except OSError as exc:
                raise ScenarioError(f"cannot read scenario file {origin}: {exc.strerror}") from exc
            try:
                user = yaml.safe_load(text)
            except yaml.YAMLError as exc:
                raise ScenarioError(f"{origin} is not valid YAML: {_yaml_problem(exc)}") from exc
            if user is None:
                user = {}
        if not isinstance(user, Mapping):
            raise ScenarioError(f"{origin}: a scenario must be a mapping of sections, got {type(user).__name__}")
        base = _merge(base, user, origin)
    if overrides:
        base = _merge(base, _nest(overrides), "override")
    return _build(base)


def parse_override(text: str) -> tuple[str, Any]:
    """``"radio.tx_power_dbm=23"`` -> ``("radio.tx_power_dbm", 23.0)``; the value is read as YAML."""
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise ScenarioError(f"override {text!r} must look like section.key=value")
    try:
        return key.strip(), yaml.safe_load(value)
    except yaml.YAMLError as exc:
        raise ScenarioError(f"override {text!r}: value is not valid YAML: {_yaml_problem(exc)}") from exc


def _yaml_problem(exc: yaml.YAMLError) -> str:
    """PyYAML's complaint on one line: the problem and where (its own message spans lines, with a caret)."""
    problem, mark = getattr(exc, "problem", None), getattr(exc, "problem_mark", None)
    if problem is None:
        return " ".join(str(exc).split())
    return problem if mark is None else f"{problem} at line {mark.line + 1}, column {mark.column + 1}"


# Section name -> its dataclass (annotations are strings under `from __future__ import annotations`).
_SECTION_TYPES: dict[str, type] = {
    f.name: globals()[f.type] if isinstance(f.type, str) else f.type for f in dataclasses.fields(Scenario)
}


def _nest(overrides: Mapping[str, Any]) -> dict[str, Any]:
    nested: dict[str, Any] = {}
    for key, value in overrides.items():
        section, dot, leaf = str(key).partition(".")
        if not dot:
            section, sep, leaf = str(key).partition("__")
            dot = sep
        if dot:
            nested.setdefault(section, {})[leaf] = value
        elif isinstance(value, Mapping):
            nested.setdefault(section, {}).update(value)
        else:
            raise ScenarioError(f"override {key!r} must name section.key (sections: {', '.join(_SECTION_TYPES)})")
    return nested


def _merge(base: dict[str, Any], user: Mapping[str, Any], origin: str) -> dict[str, Any]:
    merged = {k: dict(v) for k, v in base.items()}
    for section, values in user.items():
        if section not in _SECTION_TYPES:
            raise ScenarioError(f"{origin}: unknown section {section!r}; allowed: {', '.join(_SECTION_TYPES)}")
        if not isinstance(values, Mapping):
            raise ScenarioError(f"{origin}: section {section!r} must be a mapping of keys, got {values!r}")
        allowed = [f.name for f in dataclasses.fields(_SECTION_TYPES[section])]
        for key, value in values.items():
            if key not in allowed:
                raise ScenarioError(
                    f"{origin}: unknown key {section}.{key}; allowed in {section}: {', '.join(allowed)}"
                )
            merged[section][key] = value
    return merged


def _build(raw: Mapping[str, Any]) -> Scenario:
    sections = {}
    for section, cls in _SECTION_TYPES.items():
        values = raw.get(section, {})
        missing = [f.name for f in dataclasses.fields(cls) if f.name not in values]
        if missing:
            raise ScenarioError(f"section {section} lacks {', '.join(missing)} (the default scenario must hold all)")
        sections[section] = cls(**{f.name: check_value(section, f, values[f.name]) for f in dataclasses.fields(cls)})
    scenario = Scenario(**sections)
    check_relations(scenario)
    return scenario
