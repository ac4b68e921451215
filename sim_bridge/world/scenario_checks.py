"""The scenario's checks: each value against its field's type and range, and the constraints between keys.

The field metadata they read (ranges, choices, patterns) is declared beside the fields in :mod:`.scenario`.
"""

from __future__ import annotations

import dataclasses
import math
import re
from typing import Any

__all__ = ["ScenarioError", "check_relations", "check_value"]


class ScenarioError(ValueError):
    """A scenario file or override that cannot be used; the message names the key and what is allowed."""


_YAML11_EXPONENT = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+")


def check_value(section: str, f: dataclasses.Field, value: Any) -> Any:
    """``value`` for field ``f`` of ``section``, converted to its type, or a :class:`ScenarioError` naming the key."""
    name = f"{section}.{f.name}"
    ftype = f.type if not isinstance(f.type, str) else {"float": float, "int": int, "bool": bool, "str": str}[f.type]
    if ftype is bool:
        if not isinstance(value, bool):
            raise ScenarioError(f"{name} must be true or false, got {value!r}")
        return value
    if ftype is str and "pattern" in f.metadata:
        if not (isinstance(value, str) and re.fullmatch(f.metadata["pattern"], value)):
            raise ScenarioError(f"{name} must look like {f.metadata['example']!r}, got {value!r}")
        return value
    if ftype is str:
        choices = f.metadata["choices"]
        if value not in choices:
            raise ScenarioError(f"{name} must be one of {', '.join(choices)}, got {value!r}")
        return value
    if ftype is float and isinstance(value, str) and _YAML11_EXPONENT.fullmatch(value.strip()):
        value = float(value)  # YAML 1.1 reads 1e9 (no dot, no exponent sign) as a string: take the number meant
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(f"{name} must be a number ({ftype.__name__}), got {value!r}")
    if ftype is int:
        if isinstance(value, float) and not value.is_integer():
            raise ScenarioError(f"{name} must be a whole number, got {value!r}")
        value = int(value)
    else:
        value = float(value)
        if math.isnan(value):
            raise ScenarioError(f"{name} must be a number, got NaN")
    lo, hi, lo_open, hi_open = f.metadata["range"]
    if value < lo or value > hi or (lo_open and value == lo) or (hi_open and value == hi):
        lo_s = f"{'(' if lo_open else '['}{lo:g}"
        hi_s = f"{hi:g}{')' if hi_open else ']'}"
        raise ScenarioError(f"{name} = {value!r} is out of range; allowed: {lo_s}, {hi_s}")
    return value



def check_relations(s: Any) -> None:
    """Constraints between keys, each named with the values that break it."""
    u = s.uav

    def need(ok: bool, message: str) -> None:
        if not ok:
            raise ScenarioError(message)

    need(u.x_min_m <= u.x_max_m <= s.area.size_x_m,
         f"uav.x_min_m ({u.x_min_m}) <= uav.x_max_m ({u.x_max_m}) <= area.size_x_m ({s.area.size_x_m}) must hold")
    need(u.y_min_m <= u.y_max_m <= s.area.size_y_m,
         f"uav.y_min_m ({u.y_min_m}) <= uav.y_max_m ({u.y_max_m}) <= area.size_y_m ({s.area.size_y_m}) must hold")
    need(u.h_min_m <= u.h_max_m, f"uav.h_min_m ({u.h_min_m}) must not exceed uav.h_max_m ({u.h_max_m})")
    need(u.h_min_m <= u.initial_altitude_m <= u.h_max_m,
         f"uav.initial_altitude_m ({u.initial_altitude_m}) must lie in [uav.h_min_m, uav.h_max_m] "
         f"= [{u.h_min_m}, {u.h_max_m}]")
    m = s.mobility
    need(m.speed_min_mps <= m.speed_max_mps,
         f"mobility.speed_min_mps ({m.speed_min_mps}) must not exceed mobility.speed_max_mps ({m.speed_max_mps})")
    us = s.users
    need(s.n_users > 0, "users.static_count + users.mobile_count must be at least 1")
    need(us.hotspot_count > 0 or us.hotspot_share == 0 or us.static_count == 0,
         f"users.hotspot_share ({us.hotspot_share}) needs users.hotspot_count >= 1")
    need(2 * us.hotspot_margin_m <= min(s.area.size_x_m, s.area.size_y_m),
         f"users.hotspot_margin_m ({us.hotspot_margin_m}) leaves no room for hotspot centres in the area")
    k = s.kinematics
    need(k.physics_rate_hz * s.episode.dt_s >= 1,
         f"kinematics.physics_rate_hz ({k.physics_rate_hz}) must give at least one tick per episode.dt_s "
         f"({s.episode.dt_s})")
