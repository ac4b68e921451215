"""MAVLink conventions that the vehicles' side (``sim_bridge``) and the agents' side (``uav_ctrl``) share, one copy.

A leaf: it imports neither package, so ``uav_ctrl`` still never imports ``sim_bridge``.

- :mod:`.link`: one MAVLink 2 client connection over asyncio (pymavlink's codec, verify-then-advance signing);
  the agent flies its vehicle through it, the payload world (``uav-payload``) reads each autopilot through it.
- :mod:`.energy`: propulsion energy integrated from voltage x current samples on the vehicle clock.
- :mod:`.geodesy`: the flat-earth conversion between latitude/longitude and metres north/east of an origin.
- :mod:`.outputs`: the command-line tools' output files and folders, checked writable before anything starts.
"""
