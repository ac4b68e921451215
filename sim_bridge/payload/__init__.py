"""The world as a payload for any autopilot (``uav-payload``): users, radio and metrics around real autopilots.

:mod:`.autopilot` is one vehicle as its radio payload sees it, :mod:`.world` the fleet's world stepped on the
autopilots' clocks, :mod:`.sitl` the ArduCopter parameters that make SITL fly the scenario's kinematics, and
:mod:`.cli` the command.
"""

from .autopilot import PAYLOAD_COMPONENT, Autopilot
from .world import PayloadError, PayloadWorld

__all__ = ["Autopilot", "PAYLOAD_COMPONENT", "PayloadError", "PayloadWorld"]
