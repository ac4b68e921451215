"""ArduCopter parameters that make a SITL vehicle fly the scenario's kinematics as closely as ArduPilot allows.

The training environment moves a UAV up to ``kinematics.max_horizontal_speed_mps`` (20 m/s) and
``max_vertical_speed_mps`` (15 m/s); ArduCopter's GUIDED mode flies position targets at WPNAV_SPEED, WPNAV_SPEED_UP
and WPNAV_SPEED_DN with the acceleration WPNAV_ACCEL. Each value is the scenario's, clamped to the range ArduPilot
4.6 documents for the parameter (its parameter reference): the clamped ones are where a real Copter is slower than
the model, and the file says so beside the value.
"""

from __future__ import annotations

from sim_bridge.world import Scenario

__all__ = ["sitl_parameters", "write_sitl_parameters"]

# ArduCopter 4.6 parameter ranges (ArduPilot's Copter parameter reference), in the parameter's own unit (cm/s, cm/s/s).
_RANGES = {"WPNAV_SPEED": (20, 2000), "WPNAV_SPEED_UP": (10, 1000), "WPNAV_SPEED_DN": (10, 500),
           "WPNAV_ACCEL": (50, 500), "WPNAV_ACCEL_Z": (50, 500)}


def sitl_parameters(s: Scenario) -> list[tuple[str, float, str]]:
    """``(name, value, why)`` for each parameter."""
    k = s.kinematics
    wanted = {
        "WPNAV_SPEED": (100 * k.max_horizontal_speed_mps, "kinematics.max_horizontal_speed_mps"),
        "WPNAV_SPEED_UP": (100 * k.max_vertical_speed_mps, "kinematics.max_vertical_speed_mps"),
        "WPNAV_SPEED_DN": (100 * k.max_vertical_speed_mps, "kinematics.max_vertical_speed_mps"),
        "WPNAV_ACCEL": (100 * k.max_acceleration_mps2, "kinematics.max_acceleration_mps2"),
        "WPNAV_ACCEL_Z": (100 * k.max_acceleration_mps2, "kinematics.max_acceleration_mps2"),
    }
    out = []
    for name, (value, key) in wanted.items():
        lo, hi = _RANGES[name]
        clamped = min(max(value, lo), hi)
        why = f"{key} = {value / 100:g}" + ("" if clamped == value else f", clamped to ArduPilot's {lo}..{hi}")
        out.append((name, float(clamped), why))
    return out


def write_sitl_parameters(s: Scenario, path) -> None:
    lines = ["# ArduCopter parameters from the scenario (sim_bridge.payload.sitl): fly the environment's kinematics"]
    for name, value, why in sitl_parameters(s):
        lines += [f"# {why}", f"{name} {value:g}"]
    with open(path, "w") as fh:
        fh.write("\n".join(lines) + "\n")
