"""The autopilot's GCS link: MAVLink 2 over UDP to any ground station, presented as PX4.

Binds 18570+N and sends to 14550+N (QGC, MAVProxy) and 14540+N (MAVSDK) as PX4 SITL does, plus
every address that has spoken to it. HEARTBEAT says MAV_AUTOPILOT_PX4 with PX4's custom modes
(autopilot/px4.py); the streams QGC shows are built in autopilot/telemetry.py; the mission
protocol (mission, rally; fences refused) is autopilot/mission.py; arming checks and
auto-disarm are autopilot/safety.py. COMMAND_LONG / COMMAND_INT are answered by COMMAND_ACK:
arm/disarm, take off, land, return, reposition, set mode (PX4's main/sub mode), set home, get
home, mission start, change speed, request message / autopilot capabilities / protocol version,
set / get message interval, the dialect's incline land. SET_POSITION_TARGET_LOCAL_NED feeds
OFFBOARD (autopilot/offboard.py), SET_MODE and TIMESYNC are answered. The parameter protocol:
controller gains are parameters; CTRL_VARIANT chooses the controller while disarmed.

Telemetry streams are paced in simulation time; HEARTBEAT in wall time (1 Hz) so that a paused
lockstep stack still shows as alive.
"""
from __future__ import annotations

import math
import struct
import time
from typing import Callable

import numpy as np

from landing_contract.controllers import check_param
from landing_contract.geo import HOME_ALT, to_local
from landing_contract.hil import COMP_AUTOPILOT, SYSTEM, flip
from landing_contract.mavlink import incline_landing as d
from landing_contract.mavudp import MavUdp, key_from_env, local
from landing_contract.ports import Ports

from . import offboard, px4, safety
from .gcs_validate import Edge, state_ok
from .mission import GLOBAL_AMSL, GLOBAL_REL, MissionServer, incline_item_error
from .modes import TAKEOFF_ALT, Item, Modes
from .telemetry import MSG_IDS, NAMES, STREAMS, Telemetry, euler_frd  # noqa: F401 (euler_frd: API)

#: COMMAND_LONG's frame for the commands with a position in params 5-7: lat, lon [deg], AMSL [m]
LONG_FRAME = d.MAV_FRAME_GLOBAL
MAX_TAKEOFF_ALT = 100.0       # [m] above home
#: command -> the params (0-based) it reads as whole numbers: NaN or out of int32 is refused
WHOLE_PARAMS = {d.MAV_CMD_MISSION_START: (0,), d.MAV_CMD_DO_CHANGE_SPEED: (0,),
                d.MAV_CMD_DO_SET_MODE: (0, 1, 2), d.MAV_CMD_REQUEST_MESSAGE: (0,),
                d.MAV_CMD_SET_MESSAGE_INTERVAL: (0, 1), d.MAV_CMD_GET_MESSAGE_INTERVAL: (0,)}

#: the commands answered with a message: REQUEST_MESSAGE names it in param1, the others imply it
_REQUESTS = {d.MAV_CMD_REQUEST_MESSAGE: None,
             d.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: d.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
             d.MAV_CMD_REQUEST_PROTOCOL_VERSION: d.MAVLINK_MSG_ID_PROTOCOL_VERSION}


def _whole(x: float) -> bool:
    return math.isfinite(x) and abs(x) < 2 ** 31


class GcsLink:
    def __init__(self, ports: Ports, modes: Modes, params: "ParamTable"):
        self.link = MavUdp.bind(ports.autopilot_gcs, SYSTEM, COMP_AUTOPILOT, what="GCS link")
        key = key_from_env()
        if key is not None:                   # MAVLink 2 signing: only signed frames accepted
            self.link.sign(key)
        self._bad_sigs, self._bad_sigs_said = 0, 0.0
        self.peers = {local(ports.gcs), local(ports.offboard)}
        self.modes, self.params = modes, params
        self.intervals = dict(STREAMS)
        self._next = {k: 0.0 for k in STREAMS}
        self._due = 0.0
        self._last_hb = 0.0
        self.state: dict = {}                 # latest p, v, q, w, t, thrust, u, armed from the loop
        self.on_frame: Callable[[bytes], None] | None = None     # frames received
        self.on_sent: Callable[[bytes], None] | None = None      # frames sent
        self.telemetry = Telemetry(self)
        self.missions = MissionServer(lambda: self.modes, self._reply)
        self.disarm_watch = safety.AutoDisarm()
        self.edge = Edge(self)

    # -- sending ------------------------------------------------------------------------------
    def send(self, msgs: list) -> None:
        if not msgs:
            return
        data = self.link.pack(msgs)
        for peer in self.peers:
            self.link.send_raw(data, peer)
        if self.on_sent is not None:
            self.on_sent(data)

    def statustext(self, text: str, severity: int = d.MAV_SEVERITY_INFO) -> None:
        self.send([d.MAVLink_statustext_message(severity, text[:50].encode(), 0, 0)])

    def heartbeat(self) -> d.MAVLink_heartbeat_message:
        s = self.modes.s
        base = d.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | d.MAV_MODE_FLAG_HIL_ENABLED
        if s.armed:
            base |= d.MAV_MODE_FLAG_SAFETY_ARMED
        state = d.MAV_STATE_ACTIVE if s.armed else d.MAV_STATE_STANDBY
        return d.MAVLink_heartbeat_message(d.MAV_TYPE_QUADROTOR, d.MAV_AUTOPILOT_PX4, base,
                                           self.modes.custom_mode(), state, 3)

    def build(self, name: str):
        if self.state and not state_ok(self.state):
            # a non-finite estimate is never reported: only what needs no estimate is sent
            if name not in ("HEARTBEAT", "SYS_STATUS", "EXTENDED_SYS_STATE", "AUTOPILOT_VERSION",
                            "PROTOCOL_VERSION"):
                return None
            kept, self.state = self.state, {}
            try:
                return self.telemetry.build(name)
            finally:
                self.state = kept
        return self.telemetry.build(name)

    def stream(self, t: float) -> None:
        """Once a cycle: auto-disarm, the battery, and every stream whose interval (simulation
        time) has elapsed."""
        why = self.disarm_watch.update(t, self.state, self.modes)
        if why:
            self.modes.arm(False, np.asarray(self.state["p"]))
            self.statustext(why, d.MAV_SEVERITY_CRITICAL)
        self.telemetry.step(t)
        out = []
        if t >= self._due:
            for name, iv in self.intervals.items():
                if iv > 0 and t >= self._next[name]:
                    self._next[name] = t + iv
                    m = self.build(name)
                    if m is not None:
                        out.append(m)
            live = [self._next[k] for k, iv in self.intervals.items() if iv > 0]
            self._due = min(live) if live else math.inf
        for kind, value in self.modes.s.events:
            if kind == "reached":
                out.append(d.MAVLink_mission_item_reached_message(value))
            elif kind == "current":
                out.append(self.build("MISSION_CURRENT"))
            elif kind == "offboard_lost":
                out.append(d.MAVLink_statustext_message(d.MAV_SEVERITY_WARNING,
                                                        b"offboard setpoints lost: holding", 0, 0))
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
        data = self.link.send(msgs, addr)
        if self.on_sent is not None:
            self.on_sent(data)

    def _ack(self, cmd: int, ok: bool, addr, why: str = "", result: int | None = None) -> None:
        if result is None:
            result = d.MAV_RESULT_ACCEPTED if ok else (d.MAV_RESULT_DENIED if why else d.MAV_RESULT_UNSUPPORTED)
        msgs = [d.MAVLink_command_ack_message(cmd, result, 0, 0, 0, 0)]
        if why:
            msgs.append(d.MAVLink_statustext_message(d.MAV_SEVERITY_WARNING, why[:50].encode(), 0, 0))
        self._reply(msgs, addr)

    def _on_command_long(self, m, addr) -> None:
        self._command(m.command, [m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7],
                      addr, LONG_FRAME)

    def _on_command_int(self, m, addr) -> None:
        if m.frame in GLOBAL_AMSL + GLOBAL_REL:
            xy = [m.x * 1e-7, m.y * 1e-7]                 # degE7 -> deg
        else:
            xy = [m.x * 1e-4, m.y * 1e-4]                 # local: 1e-4 m
        self._command(m.command, [m.param1, m.param2, m.param3, m.param4, *xy, m.z], addr, m.frame)

    def _on_set_mode(self, m, addr) -> None:
        """SET_MODE (11, deprecated, still sent by older tools): the packed custom_mode."""
        name = px4.decode_custom(m.custom_mode) if m.base_mode & d.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED else None
        here = np.asarray(self.state.get("p", np.zeros(3)))
        ok, why = self._set_mode(name, here)
        self._ack(d.MAV_CMD_DO_SET_MODE, ok, addr, why)

    def _on_set_position_target_local_ned(self, m, addr) -> None:
        """OFFBOARD's setpoint stream (autopilot/offboard.py); one not flown is counted, as PX4
        drops it without an answer."""
        sp, _why = offboard.setpoint_from(m, float(self.state.get("t", self.modes._t_last)))
        if sp is None:
            self.setpoints_refused += 1
            return
        self.modes.offboard_setpoint(sp)

    setpoints_refused = 0

    def _on_timesync(self, m, addr) -> None:
        """TIMESYNC request (tc1 = 0): answered with our time [ns] and the sender's ts1."""
        if m.tc1 == 0:
            self._reply([d.MAVLink_timesync_message(int(self.state.get("t", 0.0) * 1e9), m.ts1)], addr)

    def _set_mode(self, name: str | None, here) -> tuple[bool, str]:
        if name is None:
            return False, "unknown mode"
        if name not in px4.FLOWN:
            return False, f"mode {name} is not flown here"
        return self.modes.set_mode(name, here)

    def _world(self, p: list, frame: int, alt_rel_home: bool = False) -> np.ndarray | None:
        """Params 5-7 of a positional command -> world point; NaN fields are "where it is"."""
        here = np.asarray(self.state.get("p", np.zeros(3)), dtype=float)
        lat, lon, alt = p[4], p[5], p[6]
        if frame in GLOBAL_AMSL + GLOBAL_REL:
            if not (math.isfinite(lat) and math.isfinite(lon)) or (lat == 0 and lon == 0):
                n, e = flip(here)[:2]
            else:
                n, e, _ = to_local(lat, lon, 0.0)
            if not math.isfinite(alt):
                dn = flip(here)[2]
            else:
                amsl = alt + HOME_ALT + float(self.modes.home[2]) if frame in GLOBAL_REL else alt
                dn = HOME_ALT - amsl
            return np.array(flip((n, e, dn)))
        if frame in (d.MAV_FRAME_LOCAL_NED,):
            return np.array(flip((lat, lon, alt)))
        return None

    def _command(self, cmd: int, p: list, addr, frame: int = LONG_FRAME) -> None:
        modes, here = self.modes, np.asarray(self.state.get("p", np.zeros(3)))
        ok, why = False, ""
        if not all(_whole(p[i]) for i in WHOLE_PARAMS.get(cmd, ())):
            self._ack(cmd, False, addr, f"command {cmd}: invalid parameter")
            return
        if cmd == d.MAV_CMD_COMPONENT_ARM_DISARM:
            arm = p[0] > 0.5
            if arm and not modes.s.armed:
                if not self.state and self.defer_prearm:
                    # a paused world before its first sample (lockstep, or just reset): armed
                    # now, checked on that sample before the controller runs
                    ok, why = True, ""
                    self.prearm_pending = True
                else:
                    ok, why = safety.prearm(self.state)
                if ok:
                    ok, why = modes.arm(True, here)
            else:
                ok, why = modes.arm(arm, here)
            if ok and arm and self.on_arm is not None:
                self.on_arm()
            elif ok and p[0] <= 0.5 and self.on_disarm is not None:
                self.on_disarm()
        elif cmd == d.MAV_CMD_NAV_TAKEOFF:
            home_amsl = HOME_ALT + float(modes.home[2])
            # COMMAND_INT says its frame; COMMAND_LONG's param7 is AMSL (QGC, MAVSDK), or relative
            # to home when it cannot be (below 100 m: no place on the map is that low here)
            alt = p[6] if frame in GLOBAL_REL else (p[6] - home_amsl if p[6] > 100 else p[6])
            if math.isnan(alt) or (math.isfinite(alt) and alt <= 0):
                alt = TAKEOFF_ALT                              # NaN: the default, as PX4 reads it
            if not math.isfinite(alt) or alt > MAX_TAKEOFF_ALT:
                why = f"take-off altitude above {MAX_TAKEOFF_ALT:.0f} m"
            else:
                ok, why = modes.takeoff(here, alt)
        elif cmd == d.MAV_CMD_NAV_LAND:
            ok, why = modes.land(here)
        elif cmd == d.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            ok, why = modes.rtl(here)
        elif cmd == d.MAV_CMD_DO_REPOSITION:
            target = self._world(p, frame)
            ok, why = modes.reposition(target) if target is not None else (False, "unsupported frame")
        elif cmd == d.MAV_CMD_DO_SET_HOME:
            target = here if p[0] > 0.5 else self._world(p, frame)
            if target is None:
                why = "unsupported frame"
            else:
                modes.home = np.asarray(target, dtype=float).copy()
                ok = True
        elif cmd == d.MAV_CMD_GET_HOME_POSITION:
            self._ack(cmd, True, addr)
            self._reply([self.build("HOME_POSITION")], addr)
            return
        elif cmd == d.MAV_CMD_NAV_INCLINE_LAND:
            it = Item(cmd, tuple(p[:4]), p[4], p[5], p[6])
            why = incline_item_error(it)
            if not why:
                ok, why = modes.incline_land(here, it)
        elif cmd == d.MAV_CMD_MISSION_START:
            ok, why = modes.start_mission(int(p[0]))
        elif cmd == d.MAV_CMD_DO_CHANGE_SPEED:
            if int(p[0]) == 3 and p[1] > 0:
                modes.descent_speed = float(p[1])
                ok = True
        elif cmd == d.MAV_CMD_DO_SET_MODE:
            name = px4.decode(p[1], p[2]) if int(p[0]) & d.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED else None
            ok, why = self._set_mode(name, here)
        elif cmd in _REQUESTS:
            mid = int(p[0]) if cmd == d.MAV_CMD_REQUEST_MESSAGE else _REQUESTS[cmd]
            msg = self.build(NAMES.get(mid, ""))
            if msg is not None:
                self._ack(cmd, True, addr)
                self._reply([msg], addr)
                return
            why = f"message {mid} is not available"
        elif cmd == d.MAV_CMD_SET_MESSAGE_INTERVAL:
            name = NAMES.get(int(p[0]))
            if name in self.intervals:
                iv = p[1]
                self.intervals[name] = STREAMS[name] if iv == 0 else (0.0 if iv < 0 else iv * 1e-6)
                self._next[name] = 0.0
                self._due = 0.0
                ok = True
            else:
                why = f"message {int(p[0])} cannot be streamed"
        elif cmd == d.MAV_CMD_GET_MESSAGE_INTERVAL:
            name = NAMES.get(int(p[0]))
            if name in self.intervals:
                iv = self.intervals[name]
                self._ack(cmd, True, addr)
                self._reply([d.MAVLink_message_interval_message(int(p[0]), int(iv * 1e6) if iv > 0 else -1)], addr)
                return
            why = f"message {int(p[0])} is not streamed"
        self._ack(cmd, ok, addr, why)
        if ok and cmd in (d.MAV_CMD_COMPONENT_ARM_DISARM, d.MAV_CMD_DO_SET_MODE, d.MAV_CMD_NAV_TAKEOFF,
                          d.MAV_CMD_NAV_LAND, d.MAV_CMD_NAV_RETURN_TO_LAUNCH, d.MAV_CMD_MISSION_START):
            self.send([self.heartbeat()])       # the new state at once, not at the next 1 Hz beat

    on_arm: Callable[[], None] | None = None
    on_disarm: Callable[[], None] | None = None
    defer_prearm = False          # the loop sets it in lockstep and after a reset
    prearm_pending = False

    def check_deferred_prearm(self, state: dict) -> None:
        """The first sample after an arming accepted before it: disarm if it fails the checks."""
        self.prearm_pending = False
        ok, why = safety.prearm(state)
        if not ok and self.modes.s.armed:
            self.modes.arm(False, np.asarray(state["p"]))
            self.statustext(why, d.MAV_SEVERITY_CRITICAL)

    # mission protocol: autopilot/mission.py
    def _on_mission_count(self, m, addr) -> None:
        self.missions.on_count(m, addr)

    def _on_mission_item_int(self, m, addr) -> None:
        self.missions.on_item_int(m, addr)

    def _on_mission_request_list(self, m, addr) -> None:
        self.missions.on_request_list(m, addr)

    def _on_mission_request_int(self, m, addr) -> None:
        self.missions.on_request_int(m, addr)

    def _on_mission_request(self, m, addr) -> None:        # the float protocol: answered in INT
        self.missions.on_request_int(m, addr)

    def _on_mission_clear_all(self, m, addr) -> None:
        self.missions.on_clear_all(m, addr)

    def _on_mission_set_current(self, m, addr) -> None:
        self.missions.on_set_current(m, addr)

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
