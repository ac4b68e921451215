"""The built-in MAVLink vehicles: simulated quadrotors that behave like ArduPilot Copter in GUIDED mode."""

from .copter import CopterMode, SimCopter
from .fleet import FleetError, SimFleet, plan_ports
from .link import GcsLink, VehicleLink

__all__ = ["CopterMode", "FleetError", "GcsLink", "SimCopter", "SimFleet", "VehicleLink", "plan_ports"]
