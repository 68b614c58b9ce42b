"""The GCS link's edge: every received message checked before its handler sees it.

A command with a non-finite or out-of-range parameter is answered COMMAND_ACK DENIED with a
STATUSTEXT saying which; a PARAM_SET of such a value keeps the parameter (its PARAM_VALUE is
echoed); a bad mission item ends the upload with MISSION_ACK INVALID_PARAM<n>; anything else
is dropped and counted. NaN is accepted only where MAVLink gives it a meaning ("unchanged" /
"current" in a NAV command's yaw and position fields) and the handler reads it as such.
"""
from __future__ import annotations

import math

from landing_contract.mavlink import incline_landing as d

POS_MAX = 1.0e4          # [m] a local position or altitude any command may name
SPEED_MAX = 20.0         # [m/s] an impact or descent speed
ANY_MAX = 1.0e9          # any other float field: beyond this it is no value anyone meant

# commands whose params 4-7 (yaw, x/lat, y/lon, z/alt) may be NaN ("keep the current one")
_NAV_NAN_OK = {d.MAV_CMD_NAV_TAKEOFF, d.MAV_CMD_NAV_LAND, d.MAV_CMD_NAV_WAYPOINT,
               d.MAV_CMD_NAV_LOITER_UNLIM, d.MAV_CMD_NAV_LOITER_TIME, d.MAV_CMD_NAV_LOITER_TURNS,
               d.MAV_CMD_NAV_LOITER_TO_ALT, d.MAV_CMD_NAV_RETURN_TO_LAUNCH, d.MAV_CMD_DO_REPOSITION}


def _finite(x: float, limit: float = ANY_MAX) -> bool:
    return math.isfinite(x) and abs(x) <= limit


# the params (0-based) each of these commands reads: the others are unused, and MAVSDK sends
# them as NaN (its "unused"), so a NaN there is not a value
_READS = {d.MAV_CMD_COMPONENT_ARM_DISARM: (0,), d.MAV_CMD_DO_SET_MODE: (0, 1, 2),
          d.MAV_CMD_MISSION_START: (0, 1), d.MAV_CMD_REQUEST_MESSAGE: (0,),
          d.MAV_CMD_SET_MESSAGE_INTERVAL: (0, 1), d.MAV_CMD_GET_MESSAGE_INTERVAL: (0,),
          d.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: (0,), d.MAV_CMD_REQUEST_PROTOCOL_VERSION: (0,),
          d.MAV_CMD_GET_HOME_POSITION: (), d.MAV_CMD_NAV_TAKEOFF: (6,), d.MAV_CMD_NAV_LAND: (),
          d.MAV_CMD_NAV_RETURN_TO_LAUNCH: ()}


def command_params(cmd: int, p: list[float]) -> str:
    """'' if a COMMAND_LONG/INT's params (p[4:7] already in metres) can be handed on."""
    reads = _READS.get(cmd)
    for i, x in enumerate(p):
        if x != x:
            if (cmd in _NAV_NAN_OK and i >= 3) or (reads is not None and i not in reads):
                continue
            return f"command {cmd}: param{i + 1} is NaN"
        if not _finite(x):
            return f"command {cmd}: param{i + 1} = {x:g} out of range"
    if cmd == d.MAV_CMD_NAV_INCLINE_LAND:
        if not 0.0 < p[0] <= SPEED_MAX:
            return f"incline land: speed must be in (0, {SPEED_MAX:g}] m/s"
        if math.hypot(*p[1:4]) < 0.1:
            return "incline land: the approach direction is not a direction"
        if max(abs(x) for x in p[4:7]) > POS_MAX:
            return "incline land: touchdown point out of range"
    elif cmd == d.MAV_CMD_NAV_TAKEOFF and p[6] == p[6] and abs(p[6]) > POS_MAX:
        return "takeoff: altitude out of range"
    elif cmd == d.MAV_CMD_DO_CHANGE_SPEED and not 0.0 <= p[1] <= SPEED_MAX:
        return f"change speed: speed must be in [0, {SPEED_MAX:g}] m/s"
    return ""


def mission_item(m) -> tuple[int, str]:
    """(MAV_MISSION_RESULT, why) of a MISSION_ITEM_INT; (ACCEPTED, '') if it can be stored."""
    params = (m.param1, m.param2, m.param3, m.param4)
    bad = (d.MAV_MISSION_INVALID_PARAM1, d.MAV_MISSION_INVALID_PARAM2,
           d.MAV_MISSION_INVALID_PARAM3, d.MAV_MISSION_INVALID_PARAM4)
    for i, x in enumerate(params):
        if x != x and i == 3 and m.command in _NAV_NAN_OK:
            continue                                   # yaw: unused here
        if not _finite(x):
            return bad[i], f"mission item {m.seq}: param{i + 1} = {x:g}"
    if not _finite(m.z, POS_MAX):
        return d.MAV_MISSION_INVALID_PARAM7, f"mission item {m.seq}: z = {m.z:g}"
    if m.frame in (d.MAV_FRAME_LOCAL_NED, d.MAV_FRAME_MISSION):
        for x, code, name in ((m.x, d.MAV_MISSION_INVALID_PARAM5_X, "x"),
                              (m.y, d.MAV_MISSION_INVALID_PARAM6_Y, "y")):
            if abs(x) * 1e-4 > POS_MAX:
                return code, f"mission item {m.seq}: {name} out of range"
    if m.command == d.MAV_CMD_NAV_INCLINE_LAND:
        why = command_params(m.command, [*params, m.x * 1e-4, m.y * 1e-4, m.z])
        if why:
            return d.MAV_MISSION_INVALID_PARAM1, f"mission item {m.seq}: {why}"
    if m.command == d.MAV_CMD_DO_CHANGE_SPEED and not 0.0 <= m.param2 <= SPEED_MAX:
        return d.MAV_MISSION_INVALID_PARAM2, f"mission item {m.seq}: speed out of range"
    return d.MAV_MISSION_ACCEPTED, ""


def other(m) -> str:
    """'' if no float field of a message is infinite or beyond ANY_MAX (NaN is left to the
    handler: in setpoint messages it means "ignore this field")."""
    for name in m.get_fieldnames():
        v = getattr(m, name)
        for x in (v if isinstance(v, list) else [v]):
            if isinstance(x, float) and x == x and not _finite(x):
                return f"{m.get_type()}: {name} = {x:g} out of range"
    return ""


# |x| bounds of what the telemetry messages can carry: GLOBAL_POSITION_INT's velocities are
# int16 cm/s, its altitudes int32 mm
STATE_MAX = {"p": 1.0e6, "v": 300.0, "q": 1.5, "w": 1.0e3}


def state_ok(state: dict) -> bool:
    """The loop's latest estimate can be reported (every number finite and within what the
    telemetry messages carry)."""
    return all(math.isfinite(float(x)) and abs(float(x)) <= lim
               for k, lim in STATE_MAX.items() if k in state for x in state[k])


class Edge:
    """Checks a message for the GCS link and answers a refusal the way the message's protocol
    expects. `rejected` counts every refused or failed message."""

    def __init__(self, link) -> None:
        self.link = link                  # the GcsLink (its _ack, _reply, params)
        self.rejected = 0

    def admit(self, m, addr) -> bool:
        kind = m.get_type()
        if kind == "COMMAND_LONG":
            why = command_params(m.command, [m.param1, m.param2, m.param3, m.param4, m.param5,
                                             m.param6, m.param7])
        elif kind == "COMMAND_INT":
            why = command_params(m.command, [m.param1, m.param2, m.param3, m.param4,
                                             m.x * 1e-4, m.y * 1e-4, m.z])
        elif kind == "PARAM_SET":
            why = "" if _finite(m.param_value) else f"PARAM_SET: value {m.param_value:g} refused"
        elif kind == "MISSION_ITEM_INT":
            code, why = mission_item(m)
            if why:
                self.rejected += 1
                self.link._upload = None
                self.link._reply([d.MAVLink_mission_ack_message(
                    m.get_srcSystem(), m.get_srcComponent(), code, m.mission_type),
                    _text(why)], addr)
                return False
            return True
        else:
            why = other(m)
        if not why:
            return True
        self.refuse(m, addr, why)
        return False

    def refuse(self, m, addr, why: str) -> None:
        self.rejected += 1
        kind = m.get_type()
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            self.link._reply([d.MAVLink_command_ack_message(m.command, d.MAV_RESULT_DENIED, 0, 0, 0, 0),
                              _text(why)], addr)
            return
        msgs = [_text(why)]
        if kind == "PARAM_SET":
            pid = m.param_id if isinstance(m.param_id, str) else m.param_id.decode(errors="replace")
            i = self.link.params.index(pid.rstrip("\x00"))
            if i is not None:
                msgs.insert(0, self.link._param_value(i))
        self.link._reply(msgs, addr)


def _text(why: str):
    return d.MAVLink_statustext_message(d.MAV_SEVERITY_WARNING, why[:50].encode(), 0, 0)
