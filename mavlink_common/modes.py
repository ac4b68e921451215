"""ArduPilot Copter's flight modes: the ``custom_mode`` numbers of its HEARTBEAT and DO_SET_MODE, by name.

One table for the simulated vehicles, the payload world and the agent (ArduPilot's ``Copter::Mode::Number``).
"""

from __future__ import annotations

__all__ = ["COPTER_MODES", "mode_name"]

COPTER_MODES = {"STABILIZE": 0, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6, "LAND": 9,
                "POSHOLD": 16, "BRAKE": 17, "SMART_RTL": 21}
_NAMES = {number: name for name, number in COPTER_MODES.items()}


def mode_name(custom_mode: int | None) -> str:
    """The mode's name; ``?`` before any heartbeat, ``MODEn`` for a number this table does not know."""
    return "?" if custom_mode is None else _NAMES.get(custom_mode, f"MODE{custom_mode}")
