"""The autopilot's GCS link: MAVLink 2 over UDP to any ground station.

Binds 18570+N and sends to 14550+N (QGC, MAVProxy) and 14540+N (MAVSDK) as PX4 SITL does, plus
every address that has spoken to it. Serves: HEARTBEAT (component 1), SYS_STATUS, ATTITUDE,
LOCAL_POSITION_NED, GLOBAL_POSITION_INT, EXTENDED_SYS_STATE, HOME_POSITION, STATUSTEXT;
COMMAND_LONG / COMMAND_INT answered by COMMAND_ACK (arm/disarm, take off, land, set mode,
mission start, change speed, request message, set message interval, the dialect's incline
land); the mission protocol (upload and download, MISSION_ITEM_INT); the parameter protocol
(controller gains are parameters; CTRL_VARIANT chooses the controller while disarmed).

Telemetry streams are paced in simulation time; HEARTBEAT in wall time (1 Hz) so that a paused
lockstep stack still shows as alive.
"""
from __future__ import annotations

import math
import os
import struct
import time
from typing import Callable

import numpy as np

from landing_contract.controllers import check_param
from landing_contract.hil import COMP_AUTOPILOT, SYSTEM, flip, flip_q
from landing_contract.mavlink import incline_landing as d
from landing_contract.mavudp import SIGNING_KEY_ENV, MavUdp, load_key, local
from landing_contract.ports import Ports

from .gcs_validate import Edge, state_ok
from .modes import Item, Modes, mode_from_custom

HOME_LAT, HOME_LON, HOME_ALT = 47.397742, 8.545594, 488.0    # PX4 SITL's default home
EARTH_R = 6378137.0

# message -> default interval [s] of simulation time
STREAMS = {
    "ATTITUDE": 0.02, "LOCAL_POSITION_NED": 0.02, "GLOBAL_POSITION_INT": 0.1,
    "EXTENDED_SYS_STATE": 0.2, "SYS_STATUS": 1.0, "HOME_POSITION": 2.0,
}
MSG_IDS = {name: getattr(d, f"MAVLINK_MSG_ID_{name}") for name in STREAMS}
MSG_IDS["HEARTBEAT"] = d.MAVLINK_MSG_ID_HEARTBEAT
NAMES = {v: k for k, v in MSG_IDS.items()}


def to_geodetic(p_world: np.ndarray) -> tuple[int, int, int]:
    """Flat-earth local -> lat/lon [1e-7 deg], alt [mm] AMSL."""
    n, e, dn = flip(p_world)
    lat = HOME_LAT + math.degrees(n / EARTH_R)
    lon = HOME_LON + math.degrees(e / (EARTH_R * math.cos(math.radians(HOME_LAT))))
    return int(round(lat * 1e7)), int(round(lon * 1e7)), int(round((HOME_ALT - dn) * 1000))


class GcsLink:
    def __init__(self, ports: Ports, modes: Modes, params: "ParamTable"):
        self.link = MavUdp.bind(ports.autopilot_gcs, SYSTEM, COMP_AUTOPILOT, what="GCS link")
        key_file = os.environ.get(SIGNING_KEY_ENV)
        if key_file:                          # MAVLink 2 signing: only signed frames accepted
            self.link.sign(load_key(key_file))
        self._bad_sigs, self._bad_sigs_said = 0, 0.0
        self.peers = {local(ports.gcs), local(ports.offboard)}
        self.modes, self.params = modes, params
        self.intervals = dict(STREAMS)
        self._next = {k: 0.0 for k in STREAMS}
        self._last_hb = 0.0
        self._upload: dict | None = None
        self.state: dict = {}                 # latest p, v, q, w, t from the loop
        self.on_frame: Callable[[bytes], None] | None = None
        self.edge = Edge(self)

    # -- sending ------------------------------------------------------------------------------
    def send(self, msgs: list) -> None:
        if not msgs:
            return
        data = self.link.pack(msgs)
        for peer in self.peers:
            self.link.send_raw(data, peer)

    def statustext(self, text: str, severity: int = d.MAV_SEVERITY_INFO) -> None:
        self.send([d.MAVLink_statustext_message(severity, text[:50].encode(), 0, 0)])

    def heartbeat(self) -> d.MAVLink_heartbeat_message:
        s = self.modes.s
        base = d.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | d.MAV_MODE_FLAG_HIL_ENABLED
        if s.armed:
            base |= d.MAV_MODE_FLAG_SAFETY_ARMED
        state = d.MAV_STATE_ACTIVE if s.armed else d.MAV_STATE_STANDBY
        return d.MAVLink_heartbeat_message(d.MAV_TYPE_QUADROTOR, d.MAV_AUTOPILOT_GENERIC, base,
                                           self.modes.custom_mode(), state, 3)

    def build(self, name: str):
        st, s = self.state, self.modes.s
        if not st and name not in ("HEARTBEAT", "SYS_STATUS", "EXTENDED_SYS_STATE"):
            return None
        if st and not state_ok(st):
            st = {}                        # never reported: a non-finite estimate
            if name not in ("HEARTBEAT", "SYS_STATUS", "EXTENDED_SYS_STATE"):
                return None
        ms = int(st.get("t", 0.0) * 1000) & 0xFFFFFFFF
        if name == "HEARTBEAT":
            return self.heartbeat()
        if name == "ATTITUDE":
            r, p, y = euler_frd(st["q"])
            w = flip(st["w"])
            return d.MAVLink_attitude_message(ms, r, p, y, w[0], w[1], w[2])
        if name == "LOCAL_POSITION_NED":
            pn, vn = flip(st["p"]), flip(st["v"])
            return d.MAVLink_local_position_ned_message(ms, *pn, *vn)
        if name == "GLOBAL_POSITION_INT":
            lat, lon, alt = to_geodetic(st["p"])
            vn = flip(st["v"])
            rel = int(round(st["p"][2] * 1000 - self.modes.home[2] * 1000))
            hdg = int(round(math.degrees(euler_frd(st["q"])[2]) % 360 * 100))
            return d.MAVLink_global_position_int_message(ms, lat, lon, alt, rel, *(int(round(x * 100)) for x in vn), hdg)
        if name == "EXTENDED_SYS_STATE":
            return d.MAVLink_extended_sys_state_message(d.MAV_VTOL_STATE_MC, s.landed_state)
        if name == "SYS_STATUS":
            sensors = (d.MAV_SYS_STATUS_SENSOR_3D_GYRO | d.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                       | d.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | d.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                       | d.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | d.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS)
            return d.MAVLink_sys_status_message(sensors, sensors, sensors, int(st.get("load", 0) * 10),
                                                16800, -1, -1, 0, 0, 0, 0, 0, 0)
        if name == "HOME_POSITION":
            lat, lon, alt = to_geodetic(self.modes.home)
            hn = flip(self.modes.home)
            return d.MAVLink_home_position_message(lat, lon, alt, *hn, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0)
        return None

    def stream(self, t: float) -> None:
        """Send every stream whose interval (simulation time) has elapsed."""
        out = []
        for name, iv in self.intervals.items():
            if iv > 0 and t >= self._next[name]:
                self._next[name] = t + iv
                m = self.build(name)
                if m is not None:
                    out.append(m)
        for kind, value in self.modes.s.events:
            if kind == "reached":
                out.append(d.MAVLink_mission_item_reached_message(value))
            elif kind == "current":
                out.append(d.MAVLink_mission_current_message(value))
            elif kind == "touchdown":
                out.append(d.MAVLink_statustext_message(d.MAV_SEVERITY_INFO,
                                                        f"touchdown at t={value:.3f}s".encode(), 0, 0))
        self.modes.s.events.clear()
        self.send(out)

    def tick_wall(self) -> None:
        now = time.monotonic()
        if now - self._last_hb >= 1.0:
            self._last_hb = now
            self.send([self.heartbeat()])

    # -- receiving ----------------------------------------------------------------------------
    def poll(self) -> None:
        for m, addr, raw in self.link.recv():
            self.peers.add(addr)
            if self.on_frame is not None:
                self.on_frame(raw)
            handler = getattr(self, "_on_" + m.get_type().lower(), None)
            if handler is not None and self.edge.admit(m, addr):      # autopilot/gcs_validate.py
                try:
                    handler(m, addr)
                except (ValueError, OverflowError, TypeError, KeyError, IndexError) as e:
                    self.edge.refuse(m, addr, f"{m.get_type()} failed: {e}")
        bad = self.link.dropped["signature"]
        if bad != self._bad_sigs and time.monotonic() - self._bad_sigs_said >= 1.0:
            self._bad_sigs_said = time.monotonic()     # said to the signed peers, once a second
            self.statustext(f"rejected {bad - self._bad_sigs} badly signed frames", d.MAV_SEVERITY_WARNING)
            self._bad_sigs = bad

    def _reply(self, msgs: list, addr) -> None:
        self.link.send(msgs, addr)

    def _ack(self, cmd: int, ok: bool, addr, why: str = "") -> None:
        result = d.MAV_RESULT_ACCEPTED if ok else (d.MAV_RESULT_DENIED if why else d.MAV_RESULT_UNSUPPORTED)
        msgs = [d.MAVLink_command_ack_message(cmd, result, 0, 0, 0, 0)]
        if why:
            msgs.append(d.MAVLink_statustext_message(d.MAV_SEVERITY_WARNING, why[:50].encode(), 0, 0))
        self._reply(msgs, addr)

    def _on_command_long(self, m, addr) -> None:
        self._command(m.command, [m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7], addr)

    def _on_command_int(self, m, addr) -> None:
        self._command(m.command, [m.param1, m.param2, m.param3, m.param4, m.x * 1e-4, m.y * 1e-4, m.z], addr)

    def _command(self, cmd: int, p: list, addr) -> None:
        modes, here = self.modes, np.asarray(self.state.get("p", np.zeros(3)))
        ok, why = False, ""
        if cmd == d.MAV_CMD_COMPONENT_ARM_DISARM:
            ok, why = modes.arm(p[0] > 0.5, here)
            if ok and p[0] > 0.5 and self.on_arm is not None:
                self.on_arm()
            elif ok and p[0] <= 0.5 and self.on_disarm is not None:
                self.on_disarm()
        elif cmd == d.MAV_CMD_NAV_TAKEOFF:
            alt = p[6] - HOME_ALT if p[6] > 100 else p[6]     # AMSL (QGC) or relative
            ok, why = modes.takeoff(here, alt if alt == alt and alt > 0 else 2.5)
        elif cmd == d.MAV_CMD_NAV_LAND:
            ok, why = modes.land(here)
        elif cmd == d.MAV_CMD_NAV_INCLINE_LAND:
            ok, why = modes.incline_land(here, Item(cmd, tuple(p[:4]), p[4], p[5], p[6]))
        elif cmd == d.MAV_CMD_MISSION_START:
            ok, why = modes.start_mission(int(p[0]))
        elif cmd == d.MAV_CMD_DO_CHANGE_SPEED:
            if int(p[0]) == 3 and p[1] > 0:
                modes.descent_speed = float(p[1])
                ok = True
        elif cmd == d.MAV_CMD_DO_SET_MODE:
            name = mode_from_custom(int(p[1]))
            ok, why = modes.set_mode(name, here) if name else (False, "unknown mode")
        elif cmd == d.MAV_CMD_REQUEST_MESSAGE:
            msg = self.build(NAMES.get(int(p[0]), ""))
            if msg is not None:
                self._ack(cmd, True, addr)
                self._reply([msg], addr)
                return
            why = f"message {int(p[0])} is not available"
        elif cmd == d.MAV_CMD_SET_MESSAGE_INTERVAL:
            name = NAMES.get(int(p[0]))
            if name in self.intervals:
                iv = p[1]
                self.intervals[name] = STREAMS[name] if iv == 0 else (0.0 if iv < 0 else iv * 1e-6)
                ok = True
            else:
                why = f"message {int(p[0])} cannot be streamed"
        self._ack(cmd, ok, addr, why)

    on_arm: Callable[[], None] | None = None
    on_disarm: Callable[[], None] | None = None

    # mission protocol (upload: MISSION_COUNT -> REQUEST_INT* -> ITEM_INT* -> ACK)
    def _on_mission_count(self, m, addr) -> None:
        if m.mission_type != d.MAV_MISSION_TYPE_MISSION:
            self._reply([d.MAVLink_mission_ack_message(m.get_srcSystem(), m.get_srcComponent(),
                                                       d.MAV_MISSION_UNSUPPORTED, m.mission_type)], addr)
            return
        self._upload = {"n": m.count, "items": [], "peer": (m.get_srcSystem(), m.get_srcComponent())}
        if m.count == 0:
            self.modes.s.mission = []
            self._reply([d.MAVLink_mission_ack_message(*self._upload["peer"], d.MAV_MISSION_ACCEPTED, 0)], addr)
            self._upload = None
            return
        self._reply([d.MAVLink_mission_request_int_message(*self._upload["peer"], 0, 0)], addr)

    def _on_mission_item_int(self, m, addr) -> None:
        up = self._upload
        if up is None or m.seq != len(up["items"]):
            return
        if m.frame not in (d.MAV_FRAME_LOCAL_NED, d.MAV_FRAME_MISSION):
            self._reply([d.MAVLink_mission_ack_message(*up["peer"], d.MAV_MISSION_UNSUPPORTED_FRAME, 0)], addr)
            self._upload = None
            return
        up["items"].append(Item(m.command, (m.param1, m.param2, m.param3, m.param4),
                                m.x * 1e-4, m.y * 1e-4, m.z))
        if len(up["items"]) < up["n"]:
            self._reply([d.MAVLink_mission_request_int_message(*up["peer"], len(up["items"]), 0)], addr)
        else:
            self.modes.s.mission = up["items"]
            self._reply([d.MAVLink_mission_ack_message(*up["peer"], d.MAV_MISSION_ACCEPTED, 0)], addr)
            self._upload = None

    def _on_mission_request_list(self, m, addr) -> None:
        self._reply([d.MAVLink_mission_count_message(m.get_srcSystem(), m.get_srcComponent(),
                                                     len(self.modes.s.mission), 0)], addr)

    def _on_mission_request_int(self, m, addr) -> None:
        items = self.modes.s.mission
        if 0 <= m.seq < len(items):
            it = items[m.seq]
            self._reply([d.MAVLink_mission_item_int_message(
                m.get_srcSystem(), m.get_srcComponent(), m.seq, d.MAV_FRAME_LOCAL_NED, it.command,
                int(m.seq == self.modes.s.current), 1, *it.params, int(round(it.x * 1e4)),
                int(round(it.y * 1e4)), it.z, 0)], addr)

    def _on_mission_clear_all(self, m, addr) -> None:
        self.modes.s.mission = []
        self._reply([d.MAVLink_mission_ack_message(m.get_srcSystem(), m.get_srcComponent(),
                                                   d.MAV_MISSION_ACCEPTED, 0)], addr)

    # parameter protocol
    def _param_value(self, i: int):
        name, value = self.params.item(i)
        return d.MAVLink_param_value_message(name.encode(), float(value), d.MAV_PARAM_TYPE_REAL32,
                                             len(self.params), i)

    def _on_param_request_list(self, m, addr) -> None:
        for i in range(len(self.params)):
            self._reply([self._param_value(i)], addr)

    def _on_param_request_read(self, m, addr) -> None:
        pid = m.param_id.rstrip("\x00") if isinstance(m.param_id, str) else m.param_id.decode().rstrip("\x00")
        i = m.param_index if m.param_index >= 0 else self.params.index(pid)
        if i is not None and 0 <= i < len(self.params):
            self._reply([self._param_value(i)], addr)

    def _on_param_set(self, m, addr) -> None:
        pid = m.param_id.rstrip("\x00") if isinstance(m.param_id, str) else m.param_id.decode().rstrip("\x00")
        ok, why = self.params.set(pid, m.param_value, armed=self.modes.s.armed)
        i = self.params.index(pid)
        if i is not None:
            self._reply([self._param_value(i)], addr)
        if not ok:
            self._reply([d.MAVLink_statustext_message(d.MAV_SEVERITY_WARNING, why[:50].encode(), 0, 0)], addr)

    def close(self) -> None:
        self.link.close()


def _float32(x: float) -> float:
    """x as MAVLink's REAL32 carries it."""
    try:
        return struct.unpack("<f", struct.pack("<f", x))[0]
    except OverflowError:
        return math.copysign(math.inf, x)


class ParamTable:
    """The autopilot's parameters: CTRL_VARIANT plus the active controller's gains."""

    def __init__(self, variants: list[str], get_controller, switch_variant):
        self.variants = variants
        self._get, self._switch = get_controller, switch_variant

    def names(self) -> list[str]:
        return ["CTRL_VARIANT", *sorted(self._get().params)]

    def __len__(self) -> int:
        return len(self.names())

    def item(self, i: int) -> tuple[str, float]:
        name = self.names()[i]
        if name == "CTRL_VARIANT":
            return name, float(self.variants.index(self._get().name))
        return name, self._get().params[name]

    def index(self, name: str) -> int | None:
        names = self.names()
        return names.index(name) if name in names else None

    def set(self, name: str, value: float, armed: bool) -> tuple[bool, str]:
        if not math.isfinite(value):
            return False, f"{name} must be finite"
        if name == "CTRL_VARIANT":
            i = int(round(value))
            if armed:
                return False, "disarm before changing CTRL_VARIANT"
            if not 0 <= i < len(self.variants):
                return False, f"CTRL_VARIANT must be 0..{len(self.variants) - 1}"
            self._switch(self.variants[i])
            return True, ""
        ctl = self._get()
        if name in ctl.params and _float32(ctl.params[name]) == value:
            # MAVLink carries REAL32: a value read back (or a default written out in a scenario)
            # and set again is the float32 image of the one in force; keep that one, so a flight
            # with a default set explicitly is bit-identical to one without
            return True, ""
        why = check_param(ctl.name, name, value) if name in ctl.params else ""
        if why:
            return False, why
        try:
            ctl.set_param(name, value)
            return True, ""
        except KeyError:
            return False, f"no parameter {name}"


def euler_frd(q_flu_world) -> tuple[float, float, float]:
    """Roll, pitch, yaw (NED/FRD convention, as ATTITUDE wants) from a z-up/FLU quaternion."""
    w, x, y, z = flip_q(q_flu_world)
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw
