"""ArduPilot Copter's flight modes as the simulated vehicles number and name them."""

__all__ = ["CopterMode"]


class CopterMode:
    """ArduPilot Copter's custom_mode numbers for the modes this vehicle flies."""

    STABILIZE, AUTO, GUIDED, LOITER, RTL, LAND, BRAKE = 0, 3, 4, 5, 6, 9, 17
    NAMES = {0: "STABILIZE", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL", 9: "LAND", 17: "BRAKE"}
    SUPPORTED = {STABILIZE, GUIDED, LOITER, RTL, LAND, BRAKE}
    # Modes whose HEARTBEAT carries MAV_MODE_FLAG_GUIDED_ENABLED (the vehicle navigates by itself).
    GUIDED_FLAG = {GUIDED, LOITER, RTL, LAND, BRAKE}
