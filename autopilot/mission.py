"""The mission protocol on the GCS link: mission and rally points stored, geofences refused.

Upload: MISSION_COUNT -> MISSION_REQUEST_INT* -> MISSION_ITEM_INT* -> MISSION_ACK; download:
MISSION_REQUEST_LIST -> MISSION_COUNT -> MISSION_REQUEST_INT* -> MISSION_ITEM_INT* -> MISSION_ACK.
Items come in local NED (MAV_FRAME_LOCAL_NED, x/y in 1e-4 m) or a global frame
(GLOBAL[_INT], GLOBAL_RELATIVE_ALT[_INT]: lat/lon in 1e-7 deg, altitude AMSL or above the home
position the link reports) and are flown in local NED (flat earth about the geodetic origin,
landing_contract/geo.py); a download gives each item back in the frame it came in. Fences are refused
(MAV_MISSION_UNSUPPORTED): nothing here would enforce one.
"""
from __future__ import annotations

import math

import numpy as np

from landing_contract.geo import HOME_ALT, to_local
from landing_contract.hil import flip
from landing_contract.mavlink import incline_landing as d

from .modes import Item

LOCAL = (d.MAV_FRAME_LOCAL_NED, d.MAV_FRAME_MISSION)
GLOBAL_AMSL = (d.MAV_FRAME_GLOBAL, d.MAV_FRAME_GLOBAL_INT)
GLOBAL_REL = (d.MAV_FRAME_GLOBAL_RELATIVE_ALT, d.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
MISSION, FENCE, RALLY = d.MAV_MISSION_TYPE_MISSION, d.MAV_MISSION_TYPE_FENCE, d.MAV_MISSION_TYPE_RALLY
#: commands with no position: x, y, z are plain parameters whatever the frame says
NO_POSITION = {d.MAV_CMD_DO_CHANGE_SPEED, d.MAV_CMD_NAV_RETURN_TO_LAUNCH, d.MAV_CMD_DO_SET_HOME}


MAX_IMPACT_SPEED = 20.0      # [m/s] the fastest incline landing accepted


def incline_item_error(it: Item) -> str:
    """Why a NAV_INCLINE_LAND cannot be flown ('' if it can): finite, a speed in (0, 20] m/s,
    a direction that is one (its length 1 +- 0.1, normalised when flown)."""
    speed, *direction = it.params
    if not all(math.isfinite(float(c)) for c in (*it.params, it.x, it.y, it.z)):
        return "incline land: non-finite parameter"
    if not 0.0 < speed <= MAX_IMPACT_SPEED:
        return f"incline land: speed must be in (0, {MAX_IMPACT_SPEED:g}] m/s"
    if abs(math.sqrt(sum(c * c for c in direction)) - 1.0) > 0.1:
        return "incline land: direction is not a unit vector"
    return ""


def item_error(it: Item) -> int:
    """MAV_MISSION_ACCEPTED, or the MAV_MISSION_RESULT that refuses the item."""
    if it.command == d.MAV_CMD_NAV_INCLINE_LAND and incline_item_error(it):
        if not all(math.isfinite(float(c)) for c in it.params) or not 0 < it.params[0] <= MAX_IMPACT_SPEED:
            return d.MAV_MISSION_INVALID_PARAM1
        return d.MAV_MISSION_INVALID_PARAM2 if math.isfinite(it.z) else d.MAV_MISSION_INVALID_PARAM7
    if it.command == d.MAV_CMD_DO_CHANGE_SPEED and not (math.isfinite(it.params[1]) and it.params[1] > 0):
        return d.MAV_MISSION_INVALID_PARAM2
    if it.command not in NO_POSITION and not math.isfinite(it.z):
        return d.MAV_MISSION_INVALID_PARAM7
    if it.command == d.MAV_CMD_NAV_WAYPOINT and not math.isfinite(it.params[0]):
        return d.MAV_MISSION_INVALID_PARAM1
    return d.MAV_MISSION_ACCEPTED


def item_from_wire(m, home_world: np.ndarray) -> Item | None:
    """A MISSION_ITEM_INT as a local-NED item, or None if its frame is not one flown here.
    NAV_TAKEOFF's z is kept relative to home (as modes.py flies it); lat/lon 0/0 is "where the
    vehicle is" (NaN x, y), as PX4 reads it."""
    params = (m.param1, m.param2, m.param3, m.param4)
    if m.frame in LOCAL or m.command in NO_POSITION:
        x, y, z = m.x * 1e-4, m.y * 1e-4, m.z
        return Item(m.command, params, x, y, z, frame=m.frame, wire=(m.x, m.y, m.z))
    if m.frame not in GLOBAL_AMSL + GLOBAL_REL:
        return None
    home_amsl = HOME_ALT + float(home_world[2])
    alt = m.z + home_amsl if m.frame in GLOBAL_REL else m.z
    if m.x == 0 and m.y == 0:
        x = y = math.nan
    else:
        x, y, _ = to_local(m.x * 1e-7, m.y * 1e-7, 0.0)
    z = HOME_ALT - alt                                  # local NED, about the geodetic origin
    if m.command == d.MAV_CMD_NAV_TAKEOFF:
        z = -(alt - home_amsl)                          # NED, relative to home
    return Item(m.command, params, x, y, z, frame=m.frame, wire=(m.x, m.y, m.z))


def item_to_wire(it: Item, seq: int, current: bool, target: tuple[int, int], mission_type: int):
    if it.wire is not None:
        frame, (x, y, z) = it.frame, it.wire
    else:
        frame, x, y, z = d.MAV_FRAME_LOCAL_NED, int(round(it.x * 1e4)), int(round(it.y * 1e4)), it.z
    return d.MAVLink_mission_item_int_message(*target, seq, frame, it.command, int(current), 1,
                                              *it.params, x, y, z, mission_type)


class MissionServer:
    """The three mission types' lists and one upload at a time."""

    def __init__(self, modes_of, reply):
        self._modes = modes_of            # -> the current Modes (replaced at a reset)
        self._reply = reply               # (msgs, addr)
        self.rally: list[Item] = []
        self._upload: dict | None = None

    def items(self, mission_type: int) -> list[Item]:
        return self._modes().s.mission if mission_type == MISSION else self.rally

    def _ack(self, m, result: int, mission_type: int, addr) -> None:
        self._reply([d.MAVLink_mission_ack_message(m.get_srcSystem(), m.get_srcComponent(), result,
                                                   mission_type)], addr)

    def on_count(self, m, addr) -> None:
        if m.mission_type not in (MISSION, RALLY):
            self._ack(m, d.MAV_MISSION_UNSUPPORTED, m.mission_type, addr)
            return
        if self._modes().s.armed and m.mission_type == MISSION and self._modes().s.mode == "AUTO.MISSION":
            self._ack(m, d.MAV_MISSION_DENIED, m.mission_type, addr)    # not under the vehicle's feet
            return
        peer = (m.get_srcSystem(), m.get_srcComponent())
        self._upload = {"n": m.count, "items": [], "peer": peer, "type": m.mission_type}
        if m.count == 0:
            self._store([], m.mission_type)
            self._ack(m, d.MAV_MISSION_ACCEPTED, m.mission_type, addr)
            self._upload = None
            return
        self._reply([d.MAVLink_mission_request_int_message(*peer, 0, m.mission_type)], addr)

    def on_item_int(self, m, addr) -> None:
        up = self._upload
        if up is None or m.mission_type != up["type"] or m.seq != len(up["items"]):
            return
        it = item_from_wire(m, self._modes().home)
        if it is None:
            self._ack(m, d.MAV_MISSION_UNSUPPORTED_FRAME, up["type"], addr)
            self._upload = None
            return
        bad = item_error(it)
        if bad != d.MAV_MISSION_ACCEPTED:
            self._ack(m, bad, up["type"], addr)
            self._upload = None
            return
        up["items"].append(it)
        if len(up["items"]) < up["n"]:
            self._reply([d.MAVLink_mission_request_int_message(*up["peer"], len(up["items"]), up["type"])], addr)
        else:
            self._store(up["items"], up["type"])
            self._ack(m, d.MAV_MISSION_ACCEPTED, up["type"], addr)
            self._upload = None

    def _store(self, items: list[Item], mission_type: int) -> None:
        modes = self._modes()
        if mission_type == MISSION:
            modes.s.mission = items
            modes.s.current = 0
        else:
            self.rally = items
            modes.rally = [np.array(flip((it.x, it.y, it.z))) for it in items
                           if math.isfinite(it.x) and math.isfinite(it.y)]

    def on_request_list(self, m, addr) -> None:
        if m.mission_type not in (MISSION, RALLY):
            self._reply([d.MAVLink_mission_count_message(m.get_srcSystem(), m.get_srcComponent(), 0,
                                                         m.mission_type)], addr)
            return
        self._reply([d.MAVLink_mission_count_message(m.get_srcSystem(), m.get_srcComponent(),
                                                     len(self.items(m.mission_type)), m.mission_type)], addr)

    def on_request_int(self, m, addr) -> None:
        items = self.items(m.mission_type)
        if 0 <= m.seq < len(items):
            cur = m.mission_type == MISSION and m.seq == self._modes().s.current
            self._reply([item_to_wire(items[m.seq], m.seq, cur, (m.get_srcSystem(), m.get_srcComponent()),
                                      m.mission_type)], addr)
        else:
            self._ack(m, d.MAV_MISSION_INVALID_SEQUENCE, m.mission_type, addr)

    def on_clear_all(self, m, addr) -> None:
        if m.mission_type == FENCE:
            self._ack(m, d.MAV_MISSION_UNSUPPORTED, m.mission_type, addr)
            return
        kinds = (MISSION, RALLY) if m.mission_type == d.MAV_MISSION_TYPE_ALL else (m.mission_type,)
        for k in kinds:
            self._store([], k)
        self._ack(m, d.MAV_MISSION_ACCEPTED, m.mission_type, addr)

    def on_set_current(self, m, addr) -> None:
        modes = self._modes()
        if 0 <= m.seq < len(modes.s.mission):
            modes.s.current = m.seq
            modes.s.events.append(("current", m.seq))
