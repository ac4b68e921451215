"""The built-in MAVLink vehicles: simulated quadrotors that behave like ArduPilot Copter in GUIDED mode."""

from .copter import CopterMode, SimCopter
from .fleet import FleetError, SimFleet, plan_ports
from .link import VehicleLink

__all__ = ["CopterMode", "FleetError", "SimCopter", "SimFleet", "VehicleLink", "plan_ports"]
