"""Messages into a simulated vehicle, dispatched by type: modes, position targets, guided gotos given as mission
items, parameters, the mission and file (:mod:`.ftp`) protocols. Each handler returns the replies for the
sender.

Frames are read as ArduPilot reads them. SET_POSITION_TARGET_LOCAL_NED takes LOCAL_NED (from the local origin),
LOCAL_OFFSET_NED (from the vehicle) and the body frames BODY_NED and BODY_OFFSET_NED (from the vehicle, x forward
and y right at its current heading, the yaw ATTITUDE reports; velocities are rotated the same way).
MISSION_ITEM and MISSION_ITEM_INT with ``current = 2`` in GUIDED are a guided goto (how DroneKit's
``simple_goto`` and ground stations without DO_REPOSITION fly a vehicle), ``current = 3`` changes only the
altitude; both are answered with MISSION_ACK. This vehicle keeps no mission: a download is empty and an upload is
refused.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .commands import handle_command
from .frames import body_to_ned
from .modes import CopterMode

if TYPE_CHECKING:
    from .copter import SimCopter

__all__ = ["handle", "HANDLERS"]

M = mavlink
# type_mask bits: set bits name the fields to ignore (POSITION_TARGET_TYPEMASK).
_IGNORE_POSITION = 0b111
_IGNORE_VELOCITY = 0b111 << 3
_BODY_FRAMES = {M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED}
_OFFSET_FRAMES = {M.MAV_FRAME_LOCAL_OFFSET_NED, *_BODY_FRAMES}  # ArduPilot adds the position to BODY_NED too
_LOCAL_FRAMES = {M.MAV_FRAME_LOCAL_NED, *_OFFSET_FRAMES}
_GUIDED_GOTO, _ALTITUDE_CHANGE = 2, 3  # MISSION_ITEM.current flags


def _warn(c: SimCopter, done: tuple[bool, str]) -> bool:
    ok, why = done
    if not ok:
        c.say(why, M.MAV_SEVERITY_WARNING)
    return ok


def _set_mode(c: SimCopter, msg: Any, mav: M.MAVLink, now_s: float) -> list[Any]:
    ok = _warn(c, c.set_mode(int(msg.custom_mode)))
    result = M.MAV_RESULT_ACCEPTED if ok else M.MAV_RESULT_FAILED
    # ArduPilot acknowledges SET_MODE with the message id in the command field.
    return [mav.command_ack_encode(M.MAVLINK_MSG_ID_SET_MODE, result, 0, 0, msg.get_srcSystem(),
                                   msg.get_srcComponent())]


def _local_target(c: SimCopter, msg: Any, mav: M.MAVLink, now_s: float) -> list[Any]:
    frame, mask = msg.coordinate_frame, int(msg.type_mask)
    if frame not in _LOCAL_FRAMES:
        c.say(f"Frame {frame} not supported", M.MAV_SEVERITY_WARNING)
        return []
    body = frame in _BODY_FRAMES
    if mask & _IGNORE_POSITION == _IGNORE_POSITION:
        if mask & _IGNORE_VELOCITY != _IGNORE_VELOCITY:  # velocity-only: fly it
            north, east = body_to_ned(msg.vx, msg.vy, c.yaw_rad) if body else (msg.vx, msg.vy)
            _warn(c, c.set_velocity_target(np.array([north, east, -msg.vz], dtype=float), now_s))
        return []
    north, east = body_to_ned(msg.x, msg.y, c.yaw_rad) if body else (msg.x, msg.y)
    target = np.array([north, east, -msg.z], dtype=float)
    if frame in _OFFSET_FRAMES:
        target += c.pos_m
    _warn(c, c.set_position_target(target, now_s))
    return []


def _global_target(c: SimCopter, msg: Any, mav: M.MAVLink, now_s: float) -> list[Any]:
    if int(msg.type_mask) & _IGNORE_POSITION == _IGNORE_POSITION:
        return []
    h = c.frame.height_m(msg.coordinate_frame, float(msg.alt))
    if h is None:
        c.say(f"Frame {msg.coordinate_frame} not supported", M.MAV_SEVERITY_WARNING)
        return []
    x, y = c.from_global(msg.lat_int / 1e7, msg.lon_int / 1e7)
    _warn(c, c.set_position_target(np.array([x, y, h]), now_s))
    return []


def _mission_item(c: SimCopter, msg: Any, mav: M.MAVLink, now_s: float) -> list[Any]:
    """A guided goto (current = 2) or altitude change (current = 3) in GUIDED, acknowledged with MISSION_ACK."""
    result = _guided_item(c, msg, now_s)
    return [mav.mission_ack_encode(msg.get_srcSystem(), msg.get_srcComponent(), result,
                                   getattr(msg, "mission_type", 0))]


def _guided_item(c: SimCopter, msg: Any, now_s: float) -> int:
    if msg.current not in (_GUIDED_GOTO, _ALTITUDE_CHANGE):
        c.say("Mission upload refused: this vehicle flies GUIDED only", M.MAV_SEVERITY_WARNING)
        return M.MAV_MISSION_UNSUPPORTED
    if c.mode != CopterMode.GUIDED:
        c.say("Guided goto refused: switch to GUIDED first", M.MAV_SEVERITY_WARNING)
        return M.MAV_MISSION_ERROR
    if msg.command != M.MAV_CMD_NAV_WAYPOINT:
        c.say(f"Guided goto: command {msg.command} is not NAV_WAYPOINT", M.MAV_SEVERITY_WARNING)
        return M.MAV_MISSION_UNSUPPORTED
    h = c.frame.height_m(msg.frame, float(msg.z))
    if h is None:
        c.say(f"Guided goto: frame {msg.frame} not supported", M.MAV_SEVERITY_WARNING)
        return M.MAV_MISSION_UNSUPPORTED_FRAME
    if msg.current == _ALTITUDE_CHANGE:
        x, y = (c.target_m if c.target_m is not None else c.pos_m)[:2]
    else:
        scale = 1e-7 if msg.get_type() == "MISSION_ITEM_INT" else 1.0
        lat, lon = msg.x * scale, msg.y * scale
        x, y = c.from_global(lat, lon) if (lat or lon) else (c.pos_m[0], c.pos_m[1])
    ok = _warn(c, c.set_position_target(np.array([x, y, h], dtype=float), now_s))
    return M.MAV_MISSION_ACCEPTED if ok else M.MAV_MISSION_ERROR


def _mission_count(c: SimCopter, msg: Any, mav: M.MAVLink, now_s: float) -> list[Any]:
    c.say("Mission upload refused: this vehicle flies GUIDED only", M.MAV_SEVERITY_WARNING)
    return [mav.mission_ack_encode(msg.get_srcSystem(), msg.get_srcComponent(), M.MAV_MISSION_UNSUPPORTED,
                                   getattr(msg, "mission_type", 0))]


def _mission_request_list(c: SimCopter, msg: Any, mav: M.MAVLink, now_s: float) -> list[Any]:
    return [mav.mission_count_encode(msg.get_srcSystem(), msg.get_srcComponent(), 0, getattr(msg, "mission_type", 0))]


def _param_request_list(c: SimCopter, msg: Any, mav: M.MAVLink, now_s: float) -> list[Any]:
    return c.params.request_list(mav)


def _param_request_read(c: SimCopter, msg: Any, mav: M.MAVLink, now_s: float) -> list[Any]:
    return c.params.request_read(msg, mav)


def _param_set(c: SimCopter, msg: Any, mav: M.MAVLink, now_s: float) -> list[Any]:
    replies, why = c.params.handle_set(msg, mav)
    if why:
        c.say(why, M.MAV_SEVERITY_WARNING)
    return replies


def _ftp(c: SimCopter, msg: Any, mav: M.MAVLink, now_s: float) -> list[Any]:
    return c.ftp.handle(msg, mav)


def _commands(c: SimCopter, msg: Any, mav: M.MAVLink, now_s: float) -> list[Any]:
    return handle_command(c, msg, mav, now_s)


def _ignored(c: SimCopter, msg: Any, mav: M.MAVLink, now_s: float) -> list[Any]:
    return []


HANDLERS: dict[str, Callable[[SimCopter, Any, M.MAVLink, float], list[Any]]] = {
    "COMMAND_LONG": _commands,
    "COMMAND_INT": _commands,
    "SET_MODE": _set_mode,
    "SET_POSITION_TARGET_LOCAL_NED": _local_target,
    "SET_POSITION_TARGET_GLOBAL_INT": _global_target,
    "MISSION_ITEM": _mission_item,
    "MISSION_ITEM_INT": _mission_item,
    "MISSION_COUNT": _mission_count,
    "MISSION_REQUEST_LIST": _mission_request_list,
    "PARAM_REQUEST_LIST": _param_request_list,
    "PARAM_REQUEST_READ": _param_request_read,
    "PARAM_SET": _param_set,
    "FILE_TRANSFER_PROTOCOL": _ftp,
    # The old stream protocol: accepted and ignored, as rates follow SET_MESSAGE_INTERVAL.
    "REQUEST_DATA_STREAM": _ignored,
}


def handle(c: SimCopter, msg: Any, mav: M.MAVLink, now_s: float) -> list[Any]:
    """Replies to one message from a client (already checked to be for this system); unknown types get none."""
    handler = HANDLERS.get(msg.get_type())
    return [] if handler is None else handler(c, msg, mav, now_s)
