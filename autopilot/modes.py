"""Arming, flight modes and the mission executor: they turn commands into the controller's
`Reference`, one cycle at a time, in simulation time (so lockstep flights are deterministic).

Modes are PX4's (autopilot/px4.py encodes them): POSCTL (hold), AUTO.TAKEOFF, AUTO.LOITER
(hold, or a DO_REPOSITION's target), AUTO.MISSION, AUTO.LAND, AUTO.RTL (climb, return above home
or the nearest rally point, land). Mission items (converted to local NED by autopilot/mission.py):
NAV_TAKEOFF, NAV_WAYPOINT, DO_CHANGE_SPEED (descent speed), NAV_LAND, NAV_RETURN_TO_LAUNCH, and
the dialect's NAV_INCLINE_LAND.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from landing_contract.hil import flip
from landing_contract.mavlink import incline_landing as d

from . import offboard, px4
from .control.base import Reference

TAKEOFF_ALT = 2.5           # [m] above home: PX4's MIS_TAKEOFF_ALT default
RTL_ALT = 5.0               # [m] above home: the return's minimum altitude (PX4's RTL_RETURN_ALT is 60)

CRUISE_SPEED = 2.0          # [m/s] waypoint speed
CLIMB_SPEED = 1.5           # [m/s]
GOTO_ACCEL = 2.0            # [m/s^2] acceleration and braking of take-off and waypoint legs
GOTO_OMEGA = 10.0           # [rad/s] their smoothing (jerk <= ~GOTO_ACCEL GOTO_OMEGA = 20 m/s^3)
APPROACH_JERK = 20.0        # [m/s^3] the final approach's acceleration ramps in and out at this
DEFAULT_DESCENT = 0.7       # [m/s] NAV_LAND speed unless DO_CHANGE_SPEED says otherwise
APPROACH_ACCEL = 5.0        # [m/s^2] acceleration along the final approach
APPROACH_HOLD_S = 2.0       # [s] at constant speed before the impact
APPROACH_TRIM_GAIN = 3.0    # [1/s] integral gain of the approach-speed trim
# Leash of the approach reference [m]: at most APPROACH_LEAD_M + APPROACH_LEAD_S * speed ahead of
# the vehicle along the line. Without it a vehicle that could not follow (its descent limited by
# the thrust floor, the rotor inflow and a large CoM offset) was left behind by 5-16 m, the trim
# wound up to +50 % and the inner loop's z row asked for thousands of m/s² (seen: `proposed`,
# 40°, 5-6 m/s, seed 2). Tracking controllers lag by ~0.5-1.0 m at 5 m/s (baseline, same case),
# inside half the leash (where the trim may grow).
APPROACH_LEAD_M = 0.5
APPROACH_LEAD_S = 0.3
ACCEPT_RADIUS = 0.15        # [m]
SETTLE_SPEED = 0.25         # [m/s] a waypoint counts as reached below this speed


def _approach(direction: np.ndarray, speed: float, p: np.ndarray) -> dict:
    """The final approach's state: its unit line and speed, the ramp's speed and acceleration,
    the reference point on the line (floats, as the cycle works on it), the speed trim."""
    return {"dir": direction, "speed": speed, "v": 0.0, "a": 0.0, "p": tuple(p.tolist()),
            "trim": 0.0}


@dataclass
class Item:
    command: int
    params: tuple             # param1..4
    x: float                  # local NED [m]
    y: float
    z: float
    frame: int = d.MAV_FRAME_LOCAL_NED    # the frame it came in, and its x, y, z as they came
    wire: tuple | None = None             # (so a download gives back what was uploaded)

    @property
    def p_world(self) -> np.ndarray:
        return np.array(flip((self.x, self.y, self.z)))


@dataclass
class FlightState:
    armed: bool = False
    mode: str = "POSCTL"                    # one of px4.FLOWN
    landed_state: int = d.MAV_LANDED_STATE_ON_GROUND
    mission: list = field(default_factory=list)
    current: int = 0
    events: list = field(default_factory=list)    # (kind, value) for the GCS link to announce


class Modes:
    def __init__(self) -> None:
        self.s = FlightState()
        self.ref = Reference(p=np.zeros(3))
        self.descent_speed = DEFAULT_DESCENT
        self._phase = ""
        self._target: np.ndarray | None = None
        self._leg: list | None = None                      # [target, trapezoid point, speed]
        self._t_last = 0.0
        self._touchdown = False
        self._approach: dict | None = None
        self._hold_s = 0.0
        self._hold_until = 0.0
        self.home = np.zeros(3)
        self.rally: list[np.ndarray] = []                  # rally points (world), for AUTO.RTL
        self.landing = ""                                  # "" | "land" (NAV_LAND, RTL) | "incline"
        self.setpoint: offboard.Setpoint | None = None     # the newest OFFBOARD setpoint

    # -- commands (from the GCS link) ---------------------------------------------------------
    def arm(self, on: bool, p: np.ndarray) -> tuple[bool, str]:
        if on == self.s.armed:
            return True, ""
        if on:
            self.s.armed = True
            self.ref = Reference(p=p.copy())
            self._touchdown = False
            self._phase = ""
            self.home = p.copy()
            return True, ""
        self.s.armed = False
        self.s.mode = "POSCTL"
        self._phase = ""
        return True, ""

    def takeoff(self, p: np.ndarray, altitude: float) -> tuple[bool, str]:
        if not self.s.armed:
            return False, "arm before taking off"
        self._target = np.array([p[0], p[1], self.home[2] + altitude])
        self._phase = "takeoff"
        self.s.mode = "AUTO.TAKEOFF"
        self.landing = ""
        return True, ""

    def reposition(self, target: np.ndarray) -> tuple[bool, str]:
        """DO_REPOSITION: fly to `target` (world) and hold there (AUTO.LOITER)."""
        if not self.s.armed or self.s.landed_state == d.MAV_LANDED_STATE_ON_GROUND:
            return False, "take off before repositioning"
        self._target = np.asarray(target, dtype=float).copy()
        self._phase = "reposition"
        self.s.mode = "AUTO.LOITER"
        return True, ""

    def offboard_setpoint(self, sp: "offboard.Setpoint") -> None:
        """A SET_POSITION_TARGET_LOCAL_NED: a stream repeating its setpoint keeps the leg it flies."""
        if offboard.same(self.setpoint, sp):
            self.setpoint.t = sp.t
        else:
            self.setpoint = sp

    def start_offboard(self, t: float) -> tuple[bool, str]:
        sp = self.setpoint
        if sp is None or t - sp.t > offboard.LOSS_S:
            return False, "offboard: no setpoint stream"
        self._phase = "offboard"
        self.s.mode = "OFFBOARD"
        self.landing = ""
        return True, ""

    def rtl(self, p: np.ndarray) -> tuple[bool, str]:
        """AUTO.RTL: climb to RTL_ALT above home (or stay higher), fly above home or the nearest
        rally point, land there."""
        if not self.s.armed:
            return False, "not armed"
        if self.s.landed_state == d.MAV_LANDED_STATE_ON_GROUND:
            return False, "landed: nothing to return from"
        goal = min([self.home, *self.rally], key=lambda q: float(np.linalg.norm((q - p)[:2])))
        z = max(float(p[2]), float(self.home[2]) + RTL_ALT)
        self._rtl = [np.array([p[0], p[1], z]), np.array([goal[0], goal[1], z])]
        self._phase = "rtl_climb"
        self.s.mode = "AUTO.RTL"
        return True, ""

    def land(self, p: np.ndarray) -> tuple[bool, str]:
        if not self.s.armed:
            return False, "not armed"
        if self.s.landed_state == d.MAV_LANDED_STATE_ON_GROUND and self._phase in ("", "touchdown"):
            return False, "already landed"
        self._start_landing(p, np.array([0.0, 0.0, -1.0]), self.descent_speed, gate=None)
        self.s.mode = "AUTO.LAND"
        return True, ""

    def incline_land(self, p: np.ndarray, item: Item) -> tuple[bool, str]:
        if not self.s.armed:
            return False, "not armed"
        self._start_incline_land(item)
        self.s.mode = "AUTO.LAND"
        return True, ""

    def set_mode(self, name: str, p: np.ndarray) -> tuple[bool, str]:
        if name == "AUTO.MISSION":
            return self.start_mission(0)
        if name in ("POSCTL", "AUTO.LOITER"):
            self._hold(p)
            self.s.mode = name
            return True, ""
        if name == "AUTO.LAND":
            return self.land(p)
        if name == "AUTO.TAKEOFF":
            return self.takeoff(p, TAKEOFF_ALT)
        if name == "AUTO.RTL":
            return self.rtl(p)
        if name == "OFFBOARD":
            return self.start_offboard(self._t_last)
        return False, f"mode {name} is not flown here"

    def start_mission(self, first: int) -> tuple[bool, str]:
        if not self.s.mission:
            return False, "no mission uploaded"
        self.s.mode = "AUTO.MISSION"
        self.s.current = first
        self._phase = ""
        return True, ""

    # -- helpers ------------------------------------------------------------------------------
    def _hold(self, p: np.ndarray) -> None:
        self.ref = Reference(p=p.copy())
        self._phase = "hold"

    def _start_landing(self, p, direction: np.ndarray, speed: float, gate) -> None:
        self._approach = _approach(direction / np.linalg.norm(direction), speed, p)
        self._phase = "descend"
        self.s.landed_state = d.MAV_LANDED_STATE_LANDING
        self.landing = "land"

    def _start_incline_land(self, item: Item) -> None:
        speed = float(item.params[0])
        direction = np.array(flip(item.params[1:4]))
        direction /= np.linalg.norm(direction)
        # the gate: far enough up the line to reach the speed and then hold it for
        # APPROACH_HOLD_S, so the speed loop has settled at impact
        standoff = max(1.5, speed * speed / (2 * APPROACH_ACCEL) + APPROACH_HOLD_S * speed)
        touchdown = item.p_world
        self._target = touchdown - direction * standoff
        self._approach = _approach(direction, speed, self._target)
        self._phase = "to_gate"
        self.landing = "incline"

    def _goto(self, p: np.ndarray, target: np.ndarray, v: np.ndarray, speed: float, dt: float) -> bool:
        """Move the reference towards target; True when the vehicle is there.

        A leg is a trapezoidal profile (speed up to `speed`, GOTO_ACCEL up and down) smoothed by
        a critically damped second-order filter (GOTO_OMEGA): the reference's velocity and
        acceleration are continuous, its jerk bounded (~GOTO_ACCEL GOTO_OMEGA), and it does not
        overshoot (the filter's impulse response is positive). a_ref is the filter's
        acceleration. The reference used to jump to `speed` and stop dead at the target: a 5 cm
        hop to the approach gate was a +2 m/s velocity step for 25 ms and a step back, the inner
        loop's z row (~80 1/s on ė_z) slammed u1 from the ceiling to the floor, and with a
        CoM-offset draw the light rotors sat at idle and the attitude went into a saturated
        limit cycle (README flight, `proposed`, seed 1: impact at 3.4 m/s for 1 m/s)."""
        r = self.ref
        leg = self._leg
        if leg is None or leg[0] is not target:            # a new leg starts from the reference
            leg = self._leg = [target, r.p.tolist(), 0.0]
        # per axis in floats: the same operations numpy did on the 3-vectors (same bits,
        # without its per-call cost)
        _, (q0, q1, q2), u = leg                           # the trapezoid's point and speed
        t0, t1, t2 = target.tolist()
        d0, d1, d2 = t0 - q0, t1 - q1, t2 - q2
        dist = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        u = min(speed, u + GOTO_ACCEL * dt, math.sqrt(2.0 * GOTO_ACCEL * dist))
        if dist > u * dt and dist > 1e-9:
            k = u * dt / dist
            q0, q1, q2 = q0 + d0 * k, q1 + d1 * k, q2 + d2 * k
        else:
            q0, q1, q2, u = t0, t1, t2, 0.0
        leg[1], leg[2] = (q0, q1, q2), u
        ww, w2 = GOTO_OMEGA * GOTO_OMEGA, 2.0 * GOTO_OMEGA
        (p0, p1, p2), (v0, v1, v2) = r.p.tolist(), r.v.tolist()
        a0, a1, a2 = ww * (q0 - p0) - w2 * v0, ww * (q1 - p1) - w2 * v1, ww * (q2 - p2) - w2 * v2
        v0, v1, v2 = v0 + a0 * dt, v1 + a1 * dt, v2 + a2 * dt
        p0, p1, p2 = p0 + v0 * dt, p1 + v1 * dt, p2 + v2 * dt
        e0, e1, e2 = t0 - p0, t1 - p1, t2 - p2
        if (u == 0.0 and math.sqrt(e0 * e0 + e1 * e1 + e2 * e2) < 1e-3
                and math.sqrt(v0 * v0 + v1 * v1 + v2 * v2) < 1e-2):
            r.p, r.v, r.a = target.copy(), np.zeros(3), np.zeros(3)
            still = True
        else:
            r.p, r.v, r.a = np.array((p0, p1, p2)), np.array((v0, v1, v2)), np.array((a0, a1, a2))
            still = v0 == 0.0 and v1 == 0.0 and v2 == 0.0
        x0, x1, x2 = p.tolist()
        x0, x1, x2 = t0 - x0, t1 - x1, t2 - x2
        s0, s1, s2 = v.tolist()
        return (math.sqrt(x0 * x0 + x1 * x1 + x2 * x2) < ACCEPT_RADIUS
                and math.sqrt(s0 * s0 + s1 * s1 + s2 * s2) < SETTLE_SPEED and still)

    # -- one cycle ----------------------------------------------------------------------------
    def update(self, t: float, p: np.ndarray, v: np.ndarray, switches: int) -> Reference:
        dt = min(max(t - self._t_last, 0.0), 0.01)
        self._t_last = t
        s = self.s
        if not s.armed:
            self.ref = Reference(p=p.copy())
            return self.ref
        if s.mode == "AUTO.MISSION" and self._phase in ("", "done_item"):
            self._next_item(p)
        ph = self._phase
        if ph == "takeoff":
            s.landed_state = d.MAV_LANDED_STATE_TAKEOFF
            speed = CLIMB_SPEED
            if self._goto(p, self._target, v, speed, dt):
                s.landed_state = d.MAV_LANDED_STATE_IN_AIR
                self._item_done("takeoff")
        elif ph == "waypoint":
            s.landed_state = d.MAV_LANDED_STATE_IN_AIR
            if self._goto(p, self._target, v, CRUISE_SPEED, dt):
                self._phase, self._hold_until = "hold_wp", t + self._hold_s
        elif ph == "hold_wp":                  # NAV_WAYPOINT param1: hold time [s]
            self._goto(p, self._target, v, CRUISE_SPEED, dt)
            if t >= self._hold_until:
                self._item_done("waypoint")
        elif ph == "reposition":
            self._goto(p, self._target, v, CRUISE_SPEED, dt)
        elif ph == "offboard":
            self._offboard(t, p, v, dt)
        elif ph == "rtl_climb":
            if self._goto(p, self._rtl[0], v, CLIMB_SPEED, dt):
                self._phase = "rtl_return"
        elif ph == "rtl_return":
            if self._goto(p, self._rtl[1], v, CRUISE_SPEED, dt):
                self._start_landing(self.ref.p, np.array([0.0, 0.0, -1.0]), self.descent_speed, None)
        elif ph == "to_gate":
            if self._goto(p, self._target, v, CRUISE_SPEED, dt):
                self._phase = "descend"
                s.landed_state = d.MAV_LANDED_STATE_LANDING
        elif ph == "descend":
            a = self._approach
            # jerk-limited ramp to the approach speed: a <= APPROACH_ACCEL, |ȧ| <= APPROACH_JERK,
            # a brought back to zero as v reaches the speed (time-optimal: a = √(2 J (v* - v)),
            # here its discrete form: n steps of J dt down from a = n J dt gain a (a + J dt)/2J)
            gap = a["speed"] - a["v"]
            jd = APPROACH_JERK * dt
            a_goal = min(APPROACH_ACCEL,
                         0.5 * (math.sqrt(jd * jd + 8.0 * APPROACH_JERK * max(gap, 0.0)) - jd))
            acc = a["a"] + max(-jd, min(jd, a_goal - a["a"]))
            a["v"] = min(a["speed"], a["v"] + acc * dt)
            a["a"] = acc if a["v"] < a["speed"] else 0.0
            (n0, n1, n2), (r0, r1, r2) = a["dir"].tolist(), a["p"]
            x0, x1, x2 = p.tolist()
            lead = (r0 - x0) * n0 + (r1 - x1) * n1 + (r2 - x2) * n2
            leash = APPROACH_LEAD_M + APPROACH_LEAD_S * a["speed"]
            x0, x1, x2 = v.tolist()
            v_along = x0 * n0 + x1 * n1 + x2 * n2           # the vehicle's speed along the line
            err = a["speed"] - v_along
            if a["v"] >= a["speed"] and (lead < 0.5 * leash or err < 0.0):
                # speed trim: an integral on the measured speed along the line, so the impact
                # speed is the requested one whatever the controller's tracking lag (descent
                # inflow raises rotor thrust, ground effect cushions the last decimetres).
                # Anti-windup: it does not grow while the vehicle is more than half a leash
                # behind (at the limit of what it can do, not lagging); it may always shrink
                # (a vehicle catching up on its ramp lag is faster than the reference)
                a["trim"] = min(max(a["trim"] + APPROACH_TRIM_GAIN * err * dt, -0.5 * a["speed"]),
                                0.5 * a["speed"])
            v_cmd = a["v"] + a["trim"]
            leashed = lead >= leash
            if leashed:
                # on the leash the reference moves no faster than the vehicle does along the
                # line, and says so in its velocity (a controller's reference shaper that
                # integrates v_ref would otherwise run away from the held position)
                v_cmd = min(v_cmd, max(0.0, v_along))
            r0, r1, r2 = r0 + n0 * v_cmd * dt, r1 + n1 * v_cmd * dt, r2 + n2 * v_cmd * dt
            a["p"] = (r0, r1, r2)
            self.ref.p = np.array(a["p"])
            self.ref.v = np.array((n0 * v_cmd, n1 * v_cmd, n2 * v_cmd))
            acc = a["a"]
            self.ref.a = np.array((n0 * acc, n1 * acc, n2 * acc)) if not leashed else np.zeros(3)
            self.ref.landing = True
            if switches:
                self._phase = "touchdown"
                self._touchdown = True
                s.events.append(("touchdown", t))
                self.ref.p, self.ref.v, self.ref.a = p.copy(), np.zeros(3), np.zeros(3)
                if s.mode == "AUTO.MISSION":
                    self._item_done("land")
        elif ph == "touchdown":
            self.ref.landing = True
            if switches:
                s.landed_state = d.MAV_LANDED_STATE_ON_GROUND
        return self.ref

    def _offboard(self, t: float, p: np.ndarray, v: np.ndarray, dt: float) -> None:
        s, sp = self.s, self.setpoint
        if sp is None or t - sp.t > offboard.LOSS_S:        # PX4's failsafe: hold where it is
            self._hold(p)
            s.mode = "AUTO.LOITER"
            s.events.append(("offboard_lost", t))
            return
        if sp.p is not None:
            self._goto(p, sp.p, v, CRUISE_SPEED, dt)
        else:
            r = self.ref
            r.v, r.a = sp.v.copy(), np.zeros(3)
            r.p = r.p + sp.v * dt
        if s.landed_state != d.MAV_LANDED_STATE_IN_AIR and p[2] > self.home[2] + 0.3:
            s.landed_state = d.MAV_LANDED_STATE_IN_AIR

    def _item_done(self, what: str) -> None:
        s = self.s
        if s.mode == "AUTO.MISSION":
            s.events.append(("reached", s.current))
            s.current += 1
            if s.current >= len(s.mission):
                s.events.append(("mission_done", s.current))
                self._phase = "touchdown" if what == "land" else "hold"
                if what != "land":
                    s.mode = "AUTO.LOITER"
            else:
                self._phase = "done_item"
        else:
            self._phase = "hold"
            s.mode = "AUTO.LOITER"

    def _next_item(self, p: np.ndarray) -> None:
        s = self.s
        while s.current < len(s.mission):
            it: Item = s.mission[s.current]
            s.events.append(("current", s.current))
            if it.command == d.MAV_CMD_NAV_TAKEOFF:
                base = self.ref.p
                self._target = np.array([base[0], base[1], self.home[2] - it.z])
                self._phase = "takeoff"
                return
            if it.command == d.MAV_CMD_NAV_WAYPOINT:
                target = it.p_world
                here = ~np.isfinite(target)               # a global item at 0/0: where it is
                target[here] = self.ref.p[here]
                self._target = target
                self._hold_s = max(float(it.params[0]), 0.0)
                self._phase = "waypoint"
                return
            if it.command == d.MAV_CMD_DO_CHANGE_SPEED:
                if int(it.params[0]) == 3:          # speed type 3: descent speed
                    self.descent_speed = float(it.params[1])
                s.events.append(("reached", s.current))
                s.current += 1
                continue
            if it.command == d.MAV_CMD_NAV_LAND:
                self._start_landing(self.ref.p, np.array([0.0, 0.0, -1.0]), self.descent_speed, None)
                return
            if it.command == d.MAV_CMD_NAV_INCLINE_LAND:
                self._start_incline_land(it)
                return
            if it.command == d.MAV_CMD_NAV_RETURN_TO_LAUNCH:
                self.rtl(p)
                return
            s.events.append(("reached", s.current))     # unsupported items are skipped
            s.current += 1
        self._phase = "hold"

    def custom_mode(self) -> int:
        return px4.encode(self.s.mode)


def mode_from_custom(custom_mode: int) -> str | None:
    return px4.decode_custom(custom_mode)


def yaw_of(R: np.ndarray) -> float:
    return math.atan2(R[1, 0], R[0, 0])
