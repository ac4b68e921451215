"""sim_bridge: the world of docs/model.md (users, mobility, radio, energy, vehicle dynamics) and the built-in vehicles.

It imports nothing else of this project; ``policies`` builds its environment on it, ``uav_ctrl`` never touches it.
"""

__version__ = "0.1.0"
