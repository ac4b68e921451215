"""COMMAND_LONG and COMMAND_INT: one handler per MAV_CMD, found in a table; every command gets its COMMAND_ACK.

A handler takes the vehicle, the seven parameters (COMMAND_INT's x, y, z as params 5-7), the message, the codec
and the vehicle time, and returns ``(result, why, extra replies)``; ``why`` goes out as a STATUSTEXT warning.
A command not in the table is acknowledged UNSUPPORTED. Parameters read as numbers must be finite: NaN or
infinity is refused, never flown.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .frames import GLOBAL_FRAMES
from .modes import CopterMode

if TYPE_CHECKING:
    from .copter import SimCopter

__all__ = ["handle_command"]

M = mavlink
_FORCE_DISARM_MAGIC = 21196  # ArduPilot: param2 of ARM_DISARM that disarms even in flight
Result = tuple[int, str, list[Any]]


def _ok(done: tuple[bool, str]) -> Result:
    ok, why = done
    return (M.MAV_RESULT_ACCEPTED if ok else M.MAV_RESULT_FAILED), why, []


def _arm(c: SimCopter, p: list[float], msg: Any, mav: M.MAVLink, now_s: float) -> Result:
    return _ok(c.arm(p[0] >= 0.5, force=abs(p[1] - _FORCE_DISARM_MAGIC) < 0.5))


def _set_mode(c: SimCopter, p: list[float], msg: Any, mav: M.MAVLink, now_s: float) -> Result:
    return _ok(c.set_mode(int(p[1])))


def _takeoff(c: SimCopter, p: list[float], msg: Any, mav: M.MAVLink, now_s: float) -> Result:
    return _ok(c.takeoff(float(p[6])))


def _land(c: SimCopter, p: list[float], msg: Any, mav: M.MAVLink, now_s: float) -> Result:
    return _ok(c.set_mode(CopterMode.LAND))


def _rtl(c: SimCopter, p: list[float], msg: Any, mav: M.MAVLink, now_s: float) -> Result:
    return _ok(c.set_mode(CopterMode.RTL))


def _message_interval(c: SimCopter, p: list[float], msg: Any, mav: M.MAVLink, now_s: float) -> Result:
    result, why = c.out.set_interval(int(p[0]), float(p[1]))
    return result, why, []


def _request_message(c: SimCopter, p: list[float], msg: Any, mav: M.MAVLink, now_s: float) -> Result:
    reply = c.one_message(int(p[0]), mav, now_s)
    if reply is None:
        return M.MAV_RESULT_UNSUPPORTED, f"Message {int(p[0])} not available", []
    return M.MAV_RESULT_ACCEPTED, "", [reply]


def _one(msg_id: int) -> Callable[..., Result]:
    def reply(c: SimCopter, p: list[float], msg: Any, mav: M.MAVLink, now_s: float) -> Result:
        return M.MAV_RESULT_ACCEPTED, "", [c.one_message(msg_id, mav, now_s)]
    return reply


def _reposition(c: SimCopter, p: list[float], msg: Any, mav: M.MAVLink, now_s: float) -> Result:
    """A guided goto; the altitude is read in COMMAND_INT's frame (COMMAND_LONG has none: AMSL, GLOBAL's)."""
    if msg.get_type() == "COMMAND_INT":
        frame, lat, lon = int(msg.frame), p[4] / 1e7, p[5] / 1e7
    else:
        frame, lat, lon = M.MAV_FRAME_GLOBAL, p[4], p[5]
    if frame not in GLOBAL_FRAMES:
        return M.MAV_RESULT_DENIED, f"Reposition: frame {frame} not a global frame", []
    if c.mode != CopterMode.GUIDED:
        c.set_mode(CopterMode.GUIDED)
    x, y = c.from_global(lat, lon) if (lat or lon) else (c.pos_m[0], c.pos_m[1])
    h = c.frame.height_m(frame, p[6]) if math.isfinite(p[6]) else c.pos_m[2]
    return _ok(c.set_position_target(np.array([x, y, h]), now_s))


@dataclass(frozen=True)
class Command:
    run: Callable[..., Result]
    finite: tuple[int, ...] = ()  # parameters (0-based) that must be finite numbers


COMMANDS: dict[int, Command] = {
    M.MAV_CMD_COMPONENT_ARM_DISARM: Command(_arm, (0, 1)),
    M.MAV_CMD_DO_SET_MODE: Command(_set_mode, (1,)),
    M.MAV_CMD_NAV_TAKEOFF: Command(_takeoff, (6,)),
    M.MAV_CMD_NAV_LAND: Command(_land),
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH: Command(_rtl),
    M.MAV_CMD_SET_MESSAGE_INTERVAL: Command(_message_interval, (0, 1)),
    M.MAV_CMD_REQUEST_MESSAGE: Command(_request_message, (0,)),
    M.MAV_CMD_GET_HOME_POSITION: Command(_one(M.MAVLINK_MSG_ID_HOME_POSITION)),
    M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: Command(_one(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)),
    M.MAV_CMD_DO_REPOSITION: Command(_reposition),
}


def handle_command(c: SimCopter, msg: Any, mav: M.MAVLink, now_s: float) -> list[Any]:
    """The COMMAND_ACK (and any message the command asked for) for one COMMAND_LONG or COMMAND_INT."""
    cmd = int(msg.command)
    p = [msg.param1, msg.param2, msg.param3, msg.param4]
    p += [msg.param5, msg.param6, msg.param7] if msg.get_type() == "COMMAND_LONG" else [msg.x, msg.y, msg.z]
    entry = COMMANDS.get(cmd)
    if entry is None:
        result, why, extra = M.MAV_RESULT_UNSUPPORTED, "", []
    elif any(not math.isfinite(p[i]) for i in entry.finite):
        result, why, extra = M.MAV_RESULT_DENIED, f"Command {cmd}: parameter not a finite number", []
    else:
        result, why, extra = entry.run(c, p, msg, mav, now_s)
    if why:
        c.say(why, M.MAV_SEVERITY_WARNING)
    ack = mav.command_ack_encode(cmd, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())
    return [ack, *extra]
