"""The fleet's port layout, as ArduPilot SITL numbers its instances: one place for uav-sim and uav-fleet.

Vehicle ``i`` (0-based) listens on ``DEFAULT_BASE_PORT + i * PORT_STRIDE`` (SITL's ``--out`` of instance ``-I i``);
``uav-sim --base-port`` / ``--port-stride`` and ``uav-fleet up --base-port`` move the block.
"""

DEFAULT_BASE_PORT = 14560  # UDP port of the first vehicle: SITL instance 0's
PORT_STRIDE = 10  # ports between two vehicles: SITL's between two instances
