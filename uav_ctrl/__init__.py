"""uav_ctrl: the onboard-style agent daemon (``uav-agent``) and the fleet launcher (``uav-fleet``).

It talks to vehicles only through MAVLink and never imports ``sim_bridge``, so the same agent can fly a real
autopilot; it infers with numpy and imports torch nowhere. (The daemon arrives with the MAVLink vehicle issue.)
"""

__version__ = "0.1.0"
