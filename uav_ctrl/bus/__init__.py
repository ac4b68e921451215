"""The neighbour bus of the agent daemons: once per decision step each agent tells the others where it is and
how many users it serves, and keeps a table of the neighbours it hears (the cooperative term of the reward, eq. 11).

    bus = open_bus("udp", own_sysid=3, key=read_bus_key("fleet.key"), fleet="f1")   # or "mqtt://user@host:1883"
    async with bus:
        bus.publish_nowait(NeighbourMessage(sysid=3, seq=0, boot=new_boot(), t_s=12.0, pos_m=(0, 0, 60), served=4,
                                            step=2, fleet="f1", sent_s=time.time()))
        near = bus.table.neighbours(own_pos_m=(0, 0, 60), range_m=500.0)
"""

from .base import NeighbourBus
from .keyfile import read_bus_key
from .message import (
    BUS_VERSION,
    DEFAULT_FLEET,
    MAX_MESSAGE_BYTES,
    MIN_KEY_BYTES,
    BusMessageError,
    NeighbourMessage,
    check_fleet,
    decode,
    encode,
    new_boot,
)
from .mqtt import MqttBus
from .table import Neighbour, NeighbourTable, WorldLimits
from .udp import UdpMulticastBus
from .url import open_bus

__all__ = [
    "BUS_VERSION",
    "DEFAULT_FLEET",
    "MAX_MESSAGE_BYTES",
    "MIN_KEY_BYTES",
    "BusMessageError",
    "MqttBus",
    "Neighbour",
    "NeighbourBus",
    "NeighbourMessage",
    "NeighbourTable",
    "UdpMulticastBus",
    "WorldLimits",
    "check_fleet",
    "decode",
    "encode",
    "new_boot",
    "open_bus",
    "read_bus_key",
]
