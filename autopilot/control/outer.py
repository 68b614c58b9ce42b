"""Outer loop (§2.3.1, Eq. 7-9): translational errors -> signed thrust u1_out and attitude refs.

(p_ref, v_ref, a_ref) = shaped mode reference (airborne, REF_TD_*; see below)
a_raw = K_nn (K_p,out e_p + K_d,out e_v)                             (Eq. 8)
a_filt = LPF2(a_raw)  (2nd-order pre-warped Tustin; bypassed in contact, LPF_CONTACT)
t = a_filt + a_ref + ĝ e3 bounded by a_max^- <= t_z <= a_max^+ and the tilt cone φ_max
u1_out R_b^e e3 / m̂ = t,  u1_out = sgn(t_z) m̂ ‖t‖                   (Eq. 9)
η_ref, η̇_ref, η̈_ref from Han's TD on (φ_raw, θ_raw, ψ_ref), locked to (η_est, 0) in contact.

K_nn is the caller's: `proposed` passes Z_B airborne and Eq. 12's K_nn_eff in contact
(KNN_OUT_FLIGHT, see there). Readings (the paper leaves these open; each is a parameter):

* Gravity is added once: the "+g_est" of the signal chain a_filt -> a_des is Eq. 9's ĝ e3.
* Table 1's asymmetric limits bound the thrust line, t_z = a_des,z + ĝ ∈ [a_max^-, a_max^+]
  (CONE_ON_THRUST = 1), i.e. u1 ∈ m̂ [-17.7, 18] m/s²: the "asymmetric physical thrust limits"
  of §2.3.1 are those of the rotors (Eq. 2's reverse branch, 4 f_min = -13.2 N, is the smaller).
  Read on a_des instead (CONE_ON_THRUST = 0), a_max^- = -17.7 m/s² allows only -7.9 N of
  reverse thrust: Algorithm 1's full vacuum (line 42: a_max^- C_max, ≈ -24 m/s² through line 46)
  was cut to 60 % of the rotors' reverse, and the vehicle slid on steep inclines (seen at
  45°) where the full reverse holds it. The cone |t_xy| <= t_z tan φ_max and ‖t‖ <= a_max^+ (vertical
  priority: the tilt gives way first) keep tilting within what the rotors give. Eq. 9 keeps
  b3 = sgn(t_z) t/‖t‖ in the upper hemisphere, so reverse thrust (t_z < 0) pushes the upright
  body down; lateral demand is then dropped (t_xy = 0). In contact a_xy = 0 anyway (Eq. 7).
* Eq. 15's "bounded by physical limits" uses the same range (`thrust_bounds`), so that the
  inner loop's m̂ u_nn3 cannot take u1 beyond it.
* Free-flight thrust floor (ours, T_MIN_FLIGHT): airborne, t_z >= T_MIN_FLIGHT ĝ (and u1 in Eq.
  15 likewise). Table 1's a_max^- needs reverse thrust, which is for the contact phase (§2.3.1:
  the sign of u1 "dictates reverse-thrust activation during contact"); airborne, a collective
  near zero leaves no differential thrust for the attitude (the rotors slew from near rest,
  A24) and makes Eq. 9's tilt for any horizontal demand large (tan φ = |t_xy| / t_z). 0.4 ĝ
  leaves room for the approach's 5 m/s² of downward acceleration (t_z = 0.49 ĝ): at 0.5 ĝ the
  vehicle could not follow it, fell behind, and with the mode's approach-speed trim hit at
  0.6-1.5x the requested speed; at 0.3 ĝ the pitch loop limit-cycled at ±40° in a descent (seen).
* a_ref: the paper's Eq. 8 has no feed-forward, the stack's references carry one; with the shaper
  on, the shaper's acceleration (which contains the mode's) enters ahead of the LPF, with it off
  the mode's a_ref is added after the LPF. Kinematic truncation zeroes it in contact.
* The LPF cut-off is not given: LPF_OUT_HZ = 8 Hz, ζ = 0.7071 (11° of phase at the outer
  loop's ~4 rad/s crossover with K_nn = Z_B). With 20 Hz the a_raw content at the inner loop's
  frequencies (estimator noise through K_d, the CoM-offset origin's velocity wobble) passed into
  Eq. 9's attitude reference and the vehicle limit-cycled at 11-17 Hz in the real stack. In
  contact the LPF is bypassed (LPF_CONTACT = 0): Algorithm 1's override is a switched command
  ("to ensure undamped responsiveness", §2.3.2), and an 8 Hz Butterworth delays it by its
  ~28 ms group delay, a large part of a touchdown.
* The attitude TD's (r, h) are not given: r = 50 rad/s², a fifth of the vehicle's roll
  authority (l (f_max - f_min)/I_xx ≈ 250 rad/s²), and h = 5 ms (linear zone: critically damped
  at 200 rad/s, 2° of phase at the outer crossover). The reference must leave the inner loop's
  robust gain (K_z (‖Ẑ‖_F + Z_B) ≈ 80 1/s on r̄_c, Eq. 11-13) room for the disturbances: with
  r = 200 (the first choice, about the authority) the step of the approach's acceleration
  (5 m/s² along a 40° line) swung θ_ref by 20° in 80 ms, the torque demand (-8 N m) was 4x what
  the rotors give, the slew-limited rotors (A24) made the saturated loop limit-cycle and
  `proposed` crashed in the air in 2 of 3 normal approaches at 40°, 2 m/s (seeds 1-3), and at
  20° hit at 1.4-2.4 m/s; with r = 50 all six land within 0.1 m/s of the requested speed, and
  the vertical 5 x 5 grid's cells stay within a few J (its totals within 0.03 %). η̈_ref is
  the TD's own fhan output ((x2_k - x2_{k-1})/dt, exact for Han's update).
* Contact phase (Eq. 7 and the kinematic truncation of §2.3.2): e_p = [0, 0, e_pz], e_v =
  [0, 0, e_vz] with p_ref = p, v_ref,xy = 0, a_ref = 0 (the truncation is of the horizontal
  references); e_pz is Algorithm 1 line 46's override and e_vz = v_ref,z - v_z with the
  landing's own descent reference, unless the latch suspends it (Mode 2, e_vz = 0). The mode
  zeroes its reference velocity in the very cycle the switches close, so the descent reference
  held is the one of the last airborne cycle. With the mode's v_ref,z = 0 instead, Mode 1 brakes
  every touchdown: the inner loop's robust gain on ė_z (~75 1/s) asked for full thrust at impact
  and lifted the vehicle off again (seen on a test incline). The MRAC sees the truncated
  kinematic errors (e_p = 0, ė_p = [0, 0, e_vz]), not the line-46 override, which is an
  outer-loop thrust command ("Ensure: Outer-loop override e_p^e"); this is what makes r̄_c ≈ 0
  in multi-leg contact (§2.3.3).
* One-sided e_vz in contact (ours, EVZ_ONE_SIDED = 1): e_vz = min(0, v_ref,z - v_z). The held
  descent reference is the mode's trimmed one, often slower than the vehicle (60°, 2 m/s: a
  reference near -1 m/s against -1.8 m/s), and the inner loop's z row (~80 m/s² per m/s) then
  asked for full forward thrust in Mode 1, against Algorithm 1's vacuum: after the one-leg
  touchdown the vehicle, tilted onto the slope, flew off downhill under positive thrust
  (separation, seen). Adherence "takes unconditional precedence" (§2.3.2), so in contact
  e_vz may push the vehicle down (a bounce) but never lifts it.
* "Locked at touchdown": every cycle of the contact phase sets the TD to (η_est, 0), so that
  η_ref = η_est and η̇_ref = η̈_ref = 0 until the landing ends.
* Reference shaping (ours, REF_TD_*): airborne, the mode's (p_ref, v_ref, a_ref) pass through a
  shaper before Eq. 7. The stack's modes move the reference in ramps that start and stop with
  velocity steps (take-off 1.5 m/s, waypoints 2 m/s) and feed forward only the approach's
  acceleration; the paper's reference flights are smooth. While the mode's reference moves, the
  shaper rate-limits its velocity, x2' = a_ref + sat_R((v_ref - x2)/H), x1' = x2, with no
  position catch-up: the distance lost while speeding up, v²/(2R), is exactly what the
  equally limited stop needs, so the shaped reference reaches the ramp's end without
  overshoot. While the mode
  holds (v_ref = a_ref = 0), Han's TD -- the paper's own reference tool (§2.3.1) -- brings x1
  onto its position, x2' = fhan(x1 - p_ref, x2, R, H). The shaper starts at rest (the vehicle is
  armed on the ground). The feed-forward is the mode's a_ref (REF_TD_FF = 0), added after the
  LPF. Feeding the shaper's own acceleration forward instead (REF_TD_FF = 1, ahead of the LPF)
  tracks the legs without lag, but its steps at a ramp's start and end crashed the vehicle with
  a 0.1 m CoM offset: at the top of the climb the collective fell to the floor, the light rotor
  ran near idle and could not give the pitch torque of the step (harness). The
  first version ran fhan on the error to the moving reference: catching a ramp that starts
  from rest, its velocity peaked at ~1.7x the ramp's, a 2 m/s waypoint leg overshot its end by
  0.7 m and rang for 3 s at the outer loop's ζ ≈ 0.23 (Table 1's K_p,xy, K_d,xy with K_nn = Z_B),
  with ±29° of pitch; before any shaping, with Eq. 12's expansion in the outer loop, a 1.5 m/s
  step of e_v at the top of the take-off climb asked for -10 m/s², u1 fell to idle and the
  vehicle rolled over (first real flights). In contact the shaper is held on the mode's
  reference.

`OuterLoopReference` is the readable cycle; `OuterLoop` computes the same in the kernel
`_outer_cycle` (the 1 kHz path, on flat arrays).
"""
from __future__ import annotations

import math
import struct

import numpy as np

from landing_contract.airframe import GRAVITY, Airframe

from .filters import TrackingDifferentiator, TustinLowPass2, fhan
from .jit import VEC, helper, kernel, types

__all__ = ["DEFAULTS", "euler_zyx", "wrap_pi", "thrust_cone", "thrust_limits",
           "attitude_from_thrust", "OuterLoopReference", "OuterLoop"]

#: MAVLink parameters of the outer loop (Table 1 unless marked "ours").
DEFAULTS: dict[str, float] = {
    "KP_OUT_XY": 0.8,          # K_p,out x, y (Table 1)
    "KP_OUT_Z": 1.15,          # K_p,out z
    "KD_OUT_XY": 0.102,        # K_d,out x, y
    "KD_OUT_Z": 0.146,         # K_d,out z
    "LPF_OUT_HZ": 8.0,         # ours: a_raw low-pass cut-off [Hz] (see the docstring)
    "LPF_OUT_ZETA": 0.7071,    # ours: its damping ratio (Butterworth)
    "A_MAX_UP": 18.0,          # a_max^+ [m/s²] (Table 1)
    "A_MAX_DN": -17.7,         # a_max^- [m/s²] (Table 1)
    "PHI_MAX": math.pi / 3.0,  # φ_max: tilt cone [rad] (Table 1)
    "TD_ATT_R": 50.0,          # ours: attitude TD acceleration bound [rad/s²] (see the docstring)
    "TD_ATT_H": 0.005,         # ours: attitude TD filter factor [s]
    "G_EST": GRAVITY,          # ĝ_est [m/s²]
    "ALPHA_PD": 1.7875,        # α_pd: contact gain expansion (Alg. 1 line 4, Remark 1)
    "REF_TD_ON": 1.0,          # ours: reference shaping on (1) / off (0), see the docstring
    "REF_TD_R": 3.0,           # ours: its acceleration bound R beyond the mode's a_ref [m/s²]
    "REF_TD_H": 0.05,          # ours: its time constant / fhan filter factor H [s]
    "REF_TD_FF": 0.0,          # ours: its acceleration fed forward ahead of the LPF (1), or only
                               # the mode's a_ref after it (0)
    "T_MIN_FLIGHT": 0.4,       # ours: airborne thrust floor, fraction of ĝ (see the docstring)
    "CONE_ON_THRUST": 1.0,     # reading of a_max^±: 1 on the thrust line a_des + ĝ, 0 on a_des
    "LPF_CONTACT": 0.0,        # ours: 1 filter a_raw in the contact phase too, 0 bypass there
    "EVZ_ONE_SIDED": 1.0,      # ours: 1 in contact e_vz <= 0 (adherence never lifts), 0 two-sided
}

_TWO_PI = 2.0 * math.pi


def wrap_pi(a: float) -> float:
    """Angle wrapped to [-π, π)."""
    return (a + math.pi) % _TWO_PI - math.pi


def euler_zyx(R) -> tuple[float, float, float]:
    """Z-Y-X Euler angles (φ, θ, ψ) of R_b^e (Eq. A1); R as nested sequences or an array."""
    r0, r1, r2 = R[0], R[1], R[2]
    s = -r2[0]
    s = 1.0 if s > 1.0 else (-1.0 if s < -1.0 else s)
    return math.atan2(r2[1], r2[2]), math.asin(s), math.atan2(r1[0], r0[0])


def thrust_cone(ax: float, ay: float, az: float, g: float, a_up: float, a_dn: float,
                phi_max: float) -> tuple[float, float, float]:
    """Bound a_des (§2.3.1, Table 1's thrust cone (a_max^±, φ_max)) -> the thrust line
    t = a_des + g e3 [m/s²]: a_max^- <= a_z <= a_max^+; |t_xy| <= t_z tan φ_max for t_z > 0 and
    t_xy = 0 for reverse thrust (t_z <= 0); ‖t‖ <= a_max^+ + g with vertical priority."""
    az = a_up if az > a_up else (a_dn if az < a_dn else az)
    tz = az + g
    txy = math.hypot(ax, ay)
    if tz <= 0.0:
        return 0.0, 0.0, tz
    return _thrust_cone(ax, ay, tz, txy, a_up, g, math.tan(phi_max))


def _thrust_cone(ax: float, ay: float, tz: float, txy: float, a_up: float, g: float,
                 tan_phi_max: float) -> tuple[float, float, float]:
    """The tilt cone of `thrust_cone` for t_z > 0 (tan φ_max given, as cached by `OuterLoop`)."""
    lim = tz * tan_phi_max
    t_max = a_up + g
    lim_mag = math.sqrt(max(t_max * t_max - tz * tz, 0.0))
    if lim_mag < lim:
        lim = lim_mag
    if txy > lim:
        k = lim / txy
        ax *= k
        ay *= k
    return ax, ay, tz


def thrust_limits(mass: float, g: float, a_up: float, a_dn: float) -> tuple[float, float]:
    """(u1_min, u1_max) = m̂ (a_max^- + ĝ, a_max^+ + ĝ) [N], the collective range of Eq. 9 and 15."""
    return mass * (a_dn + g), mass * (a_up + g)


def attitude_from_thrust(tx: float, ty: float, tz: float, yaw: float, mass: float
                         ) -> tuple[float, float, float]:
    """Eq. 9: (u1_out, φ_ref, θ_ref) from the thrust line t = a_des + ĝ e3 and ψ_ref.

    u1_out = sgn(t_z) m̂ ‖t‖ (negative = reverse thrust); b3 = R_b^e e3 = sgn(t_z) t/‖t‖, and
    with A1's third column, φ = asin(sψ b_x - cψ b_y), θ = atan2(cψ b_x + sψ b_y, b_z).
    """
    n = math.sqrt(tx * tx + ty * ty + tz * tz)
    if n < 1e-9:
        return 0.0, 0.0, 0.0
    sg = 1.0 if tz >= 0.0 else -1.0
    k = sg / n
    bx, by, bz = tx * k, ty * k, tz * k
    c, s = math.cos(yaw), math.sin(yaw)
    sphi = s * bx - c * by
    sphi = 1.0 if sphi > 1.0 else (-1.0 if sphi < -1.0 else sphi)
    return sg * mass * n, math.asin(sphi), math.atan2(c * bx + s * by, bz)


class OuterLoopReference:
    """Eq. 7-9 with the LPF and the attitude TD; one `update` per cycle (the readable version
    of `OuterLoop`'s kernel `_outer_cycle`, which computes the same).

    After `update`, `e_p`, `e_v` (lists) are the kinematic errors the MRAC uses and `p_ref`,
    `v_ref`, `a_ref` the references in force (truncated in contact); `a_raw`, `a_des` (lists)
    and `u1_out` are kept for telemetry.
    """

    def __init__(self, af: Airframe, params: dict, dt: float = 1e-3):
        self.af = af
        self.dt = float(dt)
        self.lpf = None
        self.td = None
        self.configure(params)
        self.reset()

    def configure(self, params: dict) -> None:
        p = {**DEFAULTS, **{k: float(v) for k, v in params.items() if k in DEFAULTS}}
        self.p = p
        self.kp = (p["KP_OUT_XY"], p["KP_OUT_XY"], p["KP_OUT_Z"])
        self.kd = (p["KD_OUT_XY"], p["KD_OUT_XY"], p["KD_OUT_Z"])
        # what `update` reads every cycle, read once here (configure runs on every PARAM_SET)
        self._bounds = (self._thrust_bounds(False), self._thrust_bounds(True))
        self._tan_phi_max = math.tan(p["PHI_MAX"])
        self._inv_dt = 1.0 / self.dt
        lpf, td = self.lpf, self.td
        if lpf is None or (lpf.fc, lpf.zeta, lpf.dt) != (p["LPF_OUT_HZ"], p["LPF_OUT_ZETA"], self.dt):
            self.lpf = TustinLowPass2(p["LPF_OUT_HZ"], self.dt, p["LPF_OUT_ZETA"], n=3)
            if lpf is not None:
                self.lpf.reset(self.a_filt)
        if td is None or (td.r, td.h, td.dt) != (p["TD_ATT_R"], p["TD_ATT_H"], self.dt):
            self.td = TrackingDifferentiator(p["TD_ATT_R"], p["TD_ATT_H"], self.dt, n=3)
            if td is not None:
                self.td.lock(td.x1, td.x2)

    def reset(self) -> None:
        self.lpf.reset(0.0)
        self.td.reset(0.0)
        self._ref_x1: list | None = None          # reference shaper state (None: not started)
        self._ref_x2 = [0.0, 0.0, 0.0]
        self._vz_air = 0.0                         # last airborne v_ref,z (contact e_vz)
        self._x2 = [0.0, 0.0, 0.0]
        self._td_fresh = True
        self.e_p = [0.0, 0.0, 0.0]
        self.e_v = [0.0, 0.0, 0.0]
        self.p_ref = [0.0, 0.0, 0.0]
        self.v_ref = [0.0, 0.0, 0.0]
        self.a_ref = [0.0, 0.0, 0.0]
        self.a_raw = [0.0, 0.0, 0.0]
        self.a_filt = [0.0, 0.0, 0.0]
        self.a_des = [0.0, 0.0, 0.0]
        self.u1_out = 0.0

    def thrust_bounds(self, contact: bool) -> tuple[float, float]:
        """(t_lo, t_hi): the range of the specific thrust t_z = u1/m̂ [m/s²] in force (Table 1's
        a_max^± on the thrust line or on a_des, CONE_ON_THRUST; airborne at least T_MIN_FLIGHT ĝ)."""
        return self._bounds[1 if contact else 0]

    def _thrust_bounds(self, contact: bool) -> tuple[float, float]:
        P = self.p
        g = P["G_EST"]
        if P["CONE_ON_THRUST"] >= 0.5:
            t_lo, t_hi = P["A_MAX_DN"], P["A_MAX_UP"]
        else:
            t_lo, t_hi = P["A_MAX_DN"] + g, P["A_MAX_UP"] + g
        if not contact:
            t_lo = max(t_lo, P["T_MIN_FLIGHT"] * g)
        return t_lo, t_hi

    def _shape(self, p_ref, v_ref, a_ref):
        """Reference shaping (see the module docstring) -> (p_ref, v_ref, a_ref) in force."""
        P = self.p
        if P["REF_TD_ON"] < 0.5:
            return p_ref, v_ref, a_ref
        if self._ref_x1 is None:                # armed at rest: the shaper starts at rest
            self._ref_x1 = [float(c) for c in p_ref]
            self._ref_x2 = [0.0, 0.0, 0.0]
        r, h, dt = P["REF_TD_R"], P["REF_TD_H"], self.dt
        x1, x2 = self._ref_x1, self._ref_x2
        v0, v1, v2 = float(v_ref[0]), float(v_ref[1]), float(v_ref[2])
        a0, a1, a2 = float(a_ref[0]), float(a_ref[1]), float(a_ref[2])
        y0, y1, y2 = x2
        if v0 != 0.0 or v1 != 0.0 or v2 != 0.0 or a0 != 0.0 or a1 != 0.0 or a2 != 0.0:
            # the mode's ramp: rate-limit its velocity, no position catch-up; the result is
            # also the feed-forward (see the docstring)
            nr = -r
            d = (v0 - y0) / h
            a0 += r if d > r else (nr if d < nr else d)
            d = (v1 - y1) / h
            a1 += r if d > r else (nr if d < nr else d)
            d = (v2 - y2) / h
            a2 += r if d > r else (nr if d < nr else d)
            acc = [a0, a1, a2]
        else:                   # the mode holds: Han's TD onto its position
            a0 = fhan(x1[0] - float(p_ref[0]), y0, r, h)
            a1 = fhan(x1[1] - float(p_ref[1]), y1, r, h)
            a2 = fhan(x1[2] - float(p_ref[2]), y2, r, h)
            acc = [0.0, 0.0, 0.0]
        x1[0] += dt * y0
        x1[1] += dt * y1
        x1[2] += dt * y2
        x2[0] = y0 + dt * a0
        x2[1] = y1 + dt * a1
        x2[2] = y2 + dt * a2
        return x1[:], x2[:], acc

    def update(self, p, v, p_ref, v_ref, a_ref, yaw_ref: float, eta, mass: float,
               k_nn_eff: float, contact: bool = False, e_pz_override: float | None = None,
               hold_vz: bool = False, lock_td: bool = False, pd_scale: float = 1.0):
        """One cycle. p, v: estimate (world); p_ref, v_ref, a_ref, yaw_ref: the mode's reference;
        eta: (φ, θ, ψ) estimate; mass: m̂; k_nn_eff: the inner loop's gain (Eq. 8); contact: the
        latched contact phase (Eq. 7); e_pz_override: Alg. 1 line 46; hold_vz: e_vz = 0 (Mode 2);
        lock_td: lock the TD to (η_est, 0); pd_scale: α_pd in contact (Alg. 1 line 4), else 1.

        Returns (u1_out, η_ref, η̇_ref, η̈_ref), the last three as 3-tuples.
        """
        P = self.p
        if contact:                                         # Eq. 7, contact; §2.3.2 truncation
            self._ref_x1 = [float(c) for c in p_ref]        # shaper held on the mode
            self._ref_x2 = [float(c) for c in v_ref]
            self.p_ref = [p[0], p[1], p[2]]
            vz_ref = self._vz_air                           # the landing's descent reference
            self.v_ref = [0.0, 0.0, vz_ref]
            self.a_ref = [0.0, 0.0, 0.0]
            evz = 0.0 if hold_vz else vz_ref - v[2]
            if evz > 0.0 and P["EVZ_ONE_SIDED"] >= 0.5:
                evz = 0.0
            epz = 0.0 if e_pz_override is None else e_pz_override
            ep0 = ep1 = ev0 = ev1 = 0.0
            self.e_p = [0.0, 0.0, 0.0]
            self.e_v = [0.0, 0.0, evz]
            af0 = af1 = af2 = 0.0
        else:                                               # Eq. 7, airborne
            shaped = P["REF_TD_ON"] >= 0.5 and P["REF_TD_FF"] >= 0.5
            a_mode = a_ref
            p_ref, v_ref, a_ref = self._shape(p_ref, v_ref, a_ref)
            if P["REF_TD_ON"] >= 0.5 and not shaped:
                a_ref = a_mode
            self.p_ref, self.v_ref, self.a_ref = p_ref, v_ref, a_ref
            self._vz_air = float(v_ref[2])
            ep0, ep1, epz = p_ref[0] - p[0], p_ref[1] - p[1], p_ref[2] - p[2]
            ev0, ev1, evz = v_ref[0] - v[0], v_ref[1] - v[1], v_ref[2] - v[2]
            self.e_p = [ep0, ep1, epz]
            self.e_v = [ev0, ev1, evz]
            af0, af1, af2 = a_ref
            if shaped:          # the shaper's acceleration goes in ahead of the LPF (see above)
                pre = (af0, af1, af2)
                af0 = af1 = af2 = 0.0
        kp, kd = self.kp, self.kd
        k = k_nn_eff * pd_scale
        a_raw = [k * (kp[0] * ep0 + kd[0] * ev0),          # Eq. 8
                 k * (kp[1] * ep1 + kd[1] * ev1),
                 k * (kp[2] * epz + kd[2] * evz)]
        self.a_raw = a_raw
        if contact and P["LPF_CONTACT"] < 0.5:              # Alg. 1's override unfiltered
            a_f = a_raw
            self.lpf.reset(a_raw)                           # (a step first would be overwritten)
        elif not contact and shaped:
            a_f = self.lpf.step3(a_raw[0] + pre[0], a_raw[1] + pre[1], a_raw[2] + pre[2])
        else:
            a_f = self.lpf.step3(*a_raw)                    # 2nd-order pre-warped Tustin
        self.a_filt = a_f
        g = P["G_EST"]
        t_lo, t_hi = self._bounds[1 if contact else 0]
        # thrust_cone, with tan φ_max cached
        a_up, az = t_hi - g, a_f[2] + af2
        if az > a_up:
            az = a_up
        else:
            a_dn = t_lo - g
            if az < a_dn:
                az = a_dn
        tz = az + g
        tx, ty = a_f[0] + af0, a_f[1] + af1
        if tz <= 0.0:
            tx = ty = 0.0
        else:
            tx, ty, tz = _thrust_cone(tx, ty, tz, math.hypot(tx, ty), a_up, g, self._tan_phi_max)
        self.a_des = [tx, ty, tz - g]
        u1, phi_raw, theta_raw = attitude_from_thrust(tx, ty, tz, yaw_ref, mass)   # Eq. 9
        self.u1_out = u1

        if lock_td:                                         # §2.3.1: x1 = η_est, x2 = 0
            e0, e1, e2 = eta
            self.td.lock((e0, e1, e2), 0.0)
            self._x2 = [0.0, 0.0, 0.0]
            self._eta_ref = (e0, e1, e2)
            return u1, self._eta_ref, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        if self._td_fresh:                                  # start at rest on the estimate
            self.td.lock(tuple(eta), 0.0)
            self._eta_ref = tuple(eta)
            self._td_fresh = False
        psi_t = self._eta_ref[2] + wrap_pi(yaw_ref - self._eta_ref[2])   # unwrap onto the TD
        x1, x2 = self.td.step3(phi_raw, theta_raw, psi_t)
        inv = self._inv_dt
        x2p = self._x2
        dd = ((x2[0] - x2p[0]) * inv, (x2[1] - x2p[1]) * inv, (x2[2] - x2p[2]) * inv)
        self._x2 = x2
        self._eta_ref = (x1[0], x1[1], x1[2])
        return u1, self._eta_ref, (x2[0], x2[1], x2[2]), dd


# -- the compiled cycle ----------------------------------------------------------------------
# `inp` (written by the caller each cycle): p_ref, v_ref, a_ref (3 each), ψ_ref, m̂, K_nn,
# contact, e_pz override and whether there is one, hold_vz, lock_td, α_pd
(_I_PREF, _I_VREF, _I_AREF, _I_YAW, _I_MASS, _I_KNN, _I_CONTACT, _I_EPZ, _I_HAS_EPZ, _I_HOLD,
 _I_LOCK, _I_SCALE, N_IN) = (0, 3, 6, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18)
# `est`, the state estimate (`estimation.StateFilter.est`): p and v (world), η
(_E_P, _E_V, _E_ETA, N_EST) = (0, 3, 19, 25)
# `out`: e_p, e_v, p_ref, v_ref, a_ref, η_ref, η̇_ref, η̈_ref (3 each: the order of the MRAC's
# inputs, `mrac.X_*`), u1_out, a_raw, a_filt, a_des
IN = struct.Struct(f"<{N_IN}d")         # packs `inp` (faster than numpy's slice assignment)
(_O_EP, _O_EV, _O_PREF, _O_VREF, _O_AREF, _O_ETAR, _O_ETAD, _O_ETADD, _O_U1, _O_ARAW, _O_AFILT,
 _O_ADES, N_OUT) = (0, 3, 6, 9, 12, 15, 18, 21, 24, 25, 28, 31, 34)
# `st`: shaper x1, x2, started; the last airborne v_ref,z; the TD's previous x2, fresh; the LPF's
# s1, s2; the TD's x1, x2; η_ref
(_S_RX1, _S_RX2, _S_RSTART, _S_VZAIR, _S_X2P, _S_FRESH, _S_LS1, _S_LS2, _S_TX1, _S_TX2, _S_ETAR,
 _N_ST) = (0, 3, 6, 7, 8, 11, 12, 15, 18, 21, 24, 27)
# `prm`: K_p, K_d (3 each), REF_TD_ON, REF_TD_FF, REF_TD_R, REF_TD_H, EVZ_ONE_SIDED, LPF_CONTACT,
# ĝ, the thrust bounds (airborne lo, hi, contact lo, hi), tan φ_max, dt, 1/dt, the LPF's
# b0 b1 b2 a1 a2, the attitude TD's r, h
(_P_KP, _P_KD, _P_REF_ON, _P_REF_FF, _P_REF_R, _P_REF_H, _P_EVZ1, _P_LPFC, _P_G, _P_BND, _P_TAN,
 _P_DT, _P_INV_DT, _P_LPF, _P_TDR, _P_TDH, _N_PRM) = (0, 3, 6, 7, 8, 9, 10, 11, 12, 13, 17, 18,
                                                    19, 20, 25, 26, 27)


@helper
def _fhan(x1: float, x2: float, r: float, h: float) -> float:
    """`filters.fhan`, the same operations (kernels call helpers of their own file only)."""
    d = r * h
    d0 = h * d
    y = x1 + h * x2
    if y > d0 or y < -d0:
        a0 = math.sqrt(d * d + 8.0 * r * abs(y))
        a = x2 + 0.5 * (a0 - d) * (1.0 if y > 0.0 else -1.0)
    else:
        a = x2 + y / h
    if a > d:
        return -r
    if a < -d:
        return r
    return -r * a / d


@helper
def _wrap_pi(a: float) -> float:
    """`wrap_pi`."""
    return (a + math.pi) % _TWO_PI - math.pi


@kernel(types.void(VEC, VEC, VEC, VEC, VEC))
def _outer_cycle(inp, est, prm, st, out):
    """One cycle of `OuterLoopReference.update` (Eq. 7-9, the shaper, the LPF, the TD) on
    flat arrays: inputs `inp` and `est`, parameters `prm`, state `st`, results `out` (slots
    above)."""
    contact = inp[_I_CONTACT] >= 0.5
    shaped = False
    pre0 = pre1 = pre2 = 0.0
    if contact:                                         # Eq. 7, contact; §2.3.2 truncation
        for i in range(3):
            st[_S_RX1 + i] = inp[_I_PREF + i]           # shaper held on the mode
            st[_S_RX2 + i] = inp[_I_VREF + i]
            out[_O_PREF + i] = est[_E_P + i]
            out[_O_AREF + i] = 0.0
        st[_S_RSTART] = 1.0
        vz_ref = st[_S_VZAIR]                           # the landing's descent reference
        out[_O_VREF], out[_O_VREF + 1], out[_O_VREF + 2] = 0.0, 0.0, vz_ref
        evz = 0.0 if inp[_I_HOLD] >= 0.5 else vz_ref - est[_E_V + 2]
        if evz > 0.0 and prm[_P_EVZ1] >= 0.5:
            evz = 0.0
        epz = inp[_I_EPZ] if inp[_I_HAS_EPZ] >= 0.5 else 0.0
        ep0 = ep1 = ev0 = ev1 = 0.0
        out[_O_EP], out[_O_EP + 1], out[_O_EP + 2] = 0.0, 0.0, 0.0
        out[_O_EV], out[_O_EV + 1], out[_O_EV + 2] = 0.0, 0.0, evz
        af0 = af1 = af2 = 0.0
    else:                                               # Eq. 7, airborne
        ref_on = prm[_P_REF_ON] >= 0.5
        shaped = ref_on and prm[_P_REF_FF] >= 0.5
        if ref_on:                                      # `OuterLoopReference._shape`
            if st[_S_RSTART] < 0.5:                     # armed at rest: start at rest
                for i in range(3):
                    st[_S_RX1 + i] = inp[_I_PREF + i]
                    st[_S_RX2 + i] = 0.0
                st[_S_RSTART] = 1.0
            r, h, dt = prm[_P_REF_R], prm[_P_REF_H], prm[_P_DT]
            moving = False
            for i in range(3):
                if inp[_I_VREF + i] != 0.0 or inp[_I_AREF + i] != 0.0:
                    moving = True
            nr = -r
            for i in range(3):
                y = st[_S_RX2 + i]
                if moving:                              # the mode's ramp: rate-limit its velocity
                    dd = (inp[_I_VREF + i] - y) / h
                    a = inp[_I_AREF + i] + (r if dd > r else (nr if dd < nr else dd))
                    acc = a
                else:                                   # the mode holds: Han's TD onto it
                    a = _fhan(st[_S_RX1 + i] - inp[_I_PREF + i], y, r, h)
                    acc = 0.0
                x1 = st[_S_RX1 + i] + dt * y
                st[_S_RX1 + i] = x1
                st[_S_RX2 + i] = y + dt * a
                out[_O_PREF + i] = x1
                out[_O_VREF + i] = y + dt * a
                out[_O_AREF + i] = inp[_I_AREF + i] if not shaped else acc
        else:
            for i in range(3):
                out[_O_PREF + i] = inp[_I_PREF + i]
                out[_O_VREF + i] = inp[_I_VREF + i]
                out[_O_AREF + i] = inp[_I_AREF + i]
        st[_S_VZAIR] = out[_O_VREF + 2]
        ep0 = out[_O_PREF] - est[_E_P]
        ep1 = out[_O_PREF + 1] - est[_E_P + 1]
        epz = out[_O_PREF + 2] - est[_E_P + 2]
        ev0 = out[_O_VREF] - est[_E_V]
        ev1 = out[_O_VREF + 1] - est[_E_V + 1]
        evz = out[_O_VREF + 2] - est[_E_V + 2]
        out[_O_EP], out[_O_EP + 1], out[_O_EP + 2] = ep0, ep1, epz
        out[_O_EV], out[_O_EV + 1], out[_O_EV + 2] = ev0, ev1, evz
        af0, af1, af2 = out[_O_AREF], out[_O_AREF + 1], out[_O_AREF + 2]
        if shaped:                                      # the shaper's acceleration ahead of the LPF
            pre0, pre1, pre2 = af0, af1, af2
            af0 = af1 = af2 = 0.0
    k = inp[_I_KNN] * inp[_I_SCALE]
    r0 = k * (prm[_P_KP] * ep0 + prm[_P_KD] * ev0)      # Eq. 8
    r1 = k * (prm[_P_KP + 1] * ep1 + prm[_P_KD + 1] * ev1)
    r2 = k * (prm[_P_KP + 2] * epz + prm[_P_KD + 2] * evz)
    out[_O_ARAW], out[_O_ARAW + 1], out[_O_ARAW + 2] = r0, r1, r2
    b0, b1, b2, a1, a2 = prm[_P_LPF], prm[_P_LPF + 1], prm[_P_LPF + 2], prm[_P_LPF + 3], prm[_P_LPF + 4]
    if contact and prm[_P_LPFC] < 0.5:                  # Alg. 1's override unfiltered
        f0, f1, f2 = r0, r1, r2
        for i in range(3):                              # `TustinLowPass2.reset(a_raw)`
            u = out[_O_ARAW + i]
            st[_S_LS2 + i] = (b2 - a2) * u
            st[_S_LS1 + i] = (b1 - a1 + b2 - a2) * u
    else:                                               # 2nd-order pre-warped Tustin (DF2T)
        u0, u1_, u2 = r0 + pre0, r1 + pre1, r2 + pre2
        if not shaped or contact:
            u0, u1_, u2 = r0, r1, r2
        s10, s11, s12 = st[_S_LS1], st[_S_LS1 + 1], st[_S_LS1 + 2]
        s20, s21, s22 = st[_S_LS2], st[_S_LS2 + 1], st[_S_LS2 + 2]
        f0, f1, f2 = b0 * u0 + s10, b0 * u1_ + s11, b0 * u2 + s12
        st[_S_LS1], st[_S_LS1 + 1], st[_S_LS1 + 2] = (b1 * u0 - a1 * f0 + s20, b1 * u1_ - a1 * f1 + s21,
                                                      b1 * u2 - a1 * f2 + s22)
        st[_S_LS2], st[_S_LS2 + 1], st[_S_LS2 + 2] = b2 * u0 - a2 * f0, b2 * u1_ - a2 * f1, b2 * u2 - a2 * f2
    out[_O_AFILT], out[_O_AFILT + 1], out[_O_AFILT + 2] = f0, f1, f2
    g = prm[_P_G]
    bi = _P_BND + (2 if contact else 0)
    t_lo, t_hi = prm[bi], prm[bi + 1]
    a_up, az = t_hi - g, f2 + af2                       # thrust_cone
    if az > a_up:
        az = a_up
    else:
        a_dn = t_lo - g
        if az < a_dn:
            az = a_dn
    tz = az + g
    tx, ty = f0 + af0, f1 + af1
    if tz <= 0.0:
        tx = ty = 0.0
    else:                                               # `_thrust_cone`
        txy = math.hypot(tx, ty)
        lim = tz * prm[_P_TAN]
        t_max = a_up + g
        lim_mag = math.sqrt(max(t_max * t_max - tz * tz, 0.0))
        if lim_mag < lim:
            lim = lim_mag
        if txy > lim:
            kk = lim / txy
            tx *= kk
            ty *= kk
    out[_O_ADES], out[_O_ADES + 1], out[_O_ADES + 2] = tx, ty, tz - g
    # Eq. 9, `attitude_from_thrust`
    n = math.sqrt(tx * tx + ty * ty + tz * tz)
    yaw = inp[_I_YAW]
    if n < 1e-9:
        u1, phi_raw, theta_raw = 0.0, 0.0, 0.0
    else:
        sg = 1.0 if tz >= 0.0 else -1.0
        kn = sg / n
        bx, by, bz = tx * kn, ty * kn, tz * kn
        c, s = math.cos(yaw), math.sin(yaw)
        sphi = s * bx - c * by
        sphi = 1.0 if sphi > 1.0 else (-1.0 if sphi < -1.0 else sphi)
        u1, phi_raw, theta_raw = sg * inp[_I_MASS] * n, math.asin(sphi), math.atan2(c * bx + s * by, bz)
    out[_O_U1] = u1

    if inp[_I_LOCK] >= 0.5 or st[_S_FRESH] >= 0.5:      # §2.3.1 lock / start on the estimate
        for i in range(3):
            e = est[_E_ETA + i]
            st[_S_TX1 + i] = e
            st[_S_TX2 + i] = 0.0
            st[_S_ETAR + i] = e
        if inp[_I_LOCK] >= 0.5:
            for i in range(3):
                st[_S_X2P + i] = 0.0
                out[_O_ETAR + i] = est[_E_ETA + i]
                out[_O_ETAD + i] = 0.0
                out[_O_ETADD + i] = 0.0
            return
        st[_S_FRESH] = 0.0
    psi_t = st[_S_ETAR + 2] + _wrap_pi(yaw - st[_S_ETAR + 2])   # unwrap onto the TD
    r, h, dt, inv = prm[_P_TDR], prm[_P_TDH], prm[_P_DT], prm[_P_INV_DT]
    for i in range(3):                                  # Han's TD, `TrackingDifferentiator.step3`
        v = phi_raw if i == 0 else (theta_raw if i == 1 else psi_t)
        a, b = st[_S_TX1 + i], st[_S_TX2 + i]
        f = _fhan(a - v, b, r, h)
        x1, x2 = a + dt * b, b + dt * f
        st[_S_TX1 + i], st[_S_TX2 + i] = x1, x2
        out[_O_ETADD + i] = (x2 - st[_S_X2P + i]) * inv
        st[_S_X2P + i] = x2
        st[_S_ETAR + i] = x1
        out[_O_ETAR + i] = x1
        out[_O_ETAD + i] = x2


class OuterLoop(OuterLoopReference):
    """`OuterLoopReference` on the compiled cycle `_outer_cycle`: the same parameters, outputs
    and attributes. `cycle()` is the 1 kHz path: the caller writes `inp` and reads `out`."""

    def __init__(self, af: Airframe, params: dict, dt: float = 1e-3):
        self.inp = np.zeros(N_IN)
        self._est = np.zeros(N_EST)                     # `update`'s p, v, η
        self.out = np.zeros(N_OUT)
        self._prm = np.zeros(_N_PRM)
        self._st = np.zeros(_N_ST)
        super().__init__(af, params, dt)

    def configure(self, params: dict) -> None:
        old = (self.lpf, self.td)
        super().configure(params)
        p, prm, st = self.p, self._prm, self._st
        prm[_P_KP:_P_KP + 3] = self.kp
        prm[_P_KD:_P_KD + 3] = self.kd
        prm[[_P_REF_ON, _P_REF_FF, _P_REF_R, _P_REF_H, _P_EVZ1, _P_LPFC, _P_G]] = (
            p["REF_TD_ON"], p["REF_TD_FF"], p["REF_TD_R"], p["REF_TD_H"], p["EVZ_ONE_SIDED"],
            p["LPF_CONTACT"], p["G_EST"])
        prm[_P_BND:_P_BND + 4] = (*self._bounds[0], *self._bounds[1])
        prm[[_P_TAN, _P_DT, _P_INV_DT]] = (self._tan_phi_max, self.dt, self._inv_dt)
        (b0, b1, b2), (_, a1, a2) = self.lpf.coefficients
        prm[_P_LPF:_P_LPF + 5] = (b0, b1, b2, a1, a2)
        prm[[_P_TDR, _P_TDH]] = (self.td.r, self.td.h)
        if old[0] is not None and self.lpf is not old[0]:     # a new LPF restarts at a_filt
            for i in range(3):
                u = self.out[_O_AFILT + i]
                st[_S_LS2 + i] = (b2 - a2) * u
                st[_S_LS1 + i] = (b1 - a1 + b2 - a2) * u

    def reset(self) -> None:
        super().reset()
        self._st[:] = 0.0
        self._st[_S_FRESH] = 1.0
        self.out[:] = 0.0

    def cycle(self, est: np.ndarray) -> None:
        """One cycle from `inp` and the state estimate `est` into `out` (slots `_I_*`, `_E_*`,
        `_O_*`)."""
        _outer_cycle(self.inp, est, self._prm, self._st, self.out)

    def update(self, p, v, p_ref, v_ref, a_ref, yaw_ref: float, eta, mass: float,
               k_nn_eff: float, contact: bool = False, e_pz_override: float | None = None,
               hold_vz: bool = False, lock_td: bool = False, pd_scale: float = 1.0):
        """`OuterLoopReference.update` through the kernel (same arguments, results, attributes)."""
        inp, est = self.inp, self._est
        est[_E_P:_E_P + 3], est[_E_V:_E_V + 3], est[_E_ETA:_E_ETA + 3] = p, v, eta
        IN.pack_into(inp, 0, *p_ref, *v_ref, *a_ref, yaw_ref, mass, k_nn_eff, contact,
                     0.0 if e_pz_override is None else e_pz_override, e_pz_override is not None,
                     hold_vz, lock_td, pd_scale)
        _outer_cycle(inp, est, self._prm, self._st, self.out)
        o = self.out.tolist()
        self.e_p, self.e_v = o[_O_EP:_O_EP + 3], o[_O_EV:_O_EV + 3]
        self.p_ref, self.v_ref, self.a_ref = o[_O_PREF:_O_PREF + 3], o[_O_VREF:_O_VREF + 3], o[_O_AREF:_O_AREF + 3]
        self.a_raw, self.a_filt, self.a_des = o[_O_ARAW:_O_ARAW + 3], o[_O_AFILT:_O_AFILT + 3], o[_O_ADES:_O_ADES + 3]
        self.u1_out = o[_O_U1]
        return (o[_O_U1], tuple(o[_O_ETAR:_O_ETAR + 3]), tuple(o[_O_ETAD:_O_ETAD + 3]),
                tuple(o[_O_ETADD:_O_ETADD + 3]))
