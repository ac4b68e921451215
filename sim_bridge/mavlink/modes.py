"""ArduPilot Copter's flight modes as the simulated vehicles fly them (the numbers: :mod:`mavlink_common.modes`)."""

from mavlink_common.modes import COPTER_MODES

__all__ = ["CopterMode"]

_FLOWN = ("STABILIZE", "AUTO", "GUIDED", "LOITER", "RTL", "LAND", "BRAKE")


class CopterMode:
    """ArduPilot Copter's custom_mode numbers for the modes this vehicle flies."""

    STABILIZE, AUTO, GUIDED, LOITER, RTL, LAND, BRAKE = (COPTER_MODES[name] for name in _FLOWN)
    NAMES = {COPTER_MODES[name]: name for name in _FLOWN}
    SUPPORTED = {STABILIZE, GUIDED, LOITER, RTL, LAND, BRAKE}
    # Modes whose HEARTBEAT carries MAV_MODE_FLAG_GUIDED_ENABLED (the vehicle navigates by itself).
    GUIDED_FLAG = {GUIDED, LOITER, RTL, LAND, BRAKE}
