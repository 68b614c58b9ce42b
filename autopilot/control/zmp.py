"""ZMP-guided ground anchoring (§2.2, §2.3.2, Algorithm 1, App. D.2).

Pure functions for the mathematics (each cites its equation or Algorithm 1 line), one small
stateful class per thing with memory: `PhaseLatch` (Subsystem 2, lines 24-29) and
`ZmpAnchoringReference` (the FHAN-filtered ZMP estimate and Algorithm 1 per cycle), the readable
version of what `ZmpAnchoring` computes in its kernel `_zmp_cycle` (the 1 kHz path).

Frames and origin. Body frame FLU, origin at the nominal CoM. The paper's ZMP origin is "the
geometric centre of the landing base" (§2.2.1), i.e. the plane the feet touch, h_com =
`Airframe.contact_plane_depth` (foot centres plus foot radius, 0.25 m nominal) below the CoM along
body -z, with p_com = [0, 0, h_com] in that base frame. The base frame's
axes are the body axes, so the ZMP's (x, y) are the same numbers in both frames; what the origin
changes is the moment arm: Euler's equations (Eq. 5) give the moment about the CoM (body origin)
and the transport to the base-plane point p_zmp = [x, y, 0] uses the arm p_com - p_zmp, whose
z is +h_com. That is Eq. 6 exactly (checked by hand in the tests).

Readings of Algorithm 1 that the text leaves open (each is a parameter or a flag):

* Line 32 as printed, τ = [e_y K_pφ m l, e_x K_pθ m l, 0], restores the ZMP in pitch but pushes
  it further out in roll in a right-handed z-up FLU frame: by Eq. 5-6 a rotor torque τ moves the
  quasi-static ZMP by (Δx, Δy) = (τ_y, -τ_x)/F_z, so the restoring torque is
  τ = m̂ l diag(K_pφ, K_pθ, 0) (e3 × e_zmp) = m̂ l [-K_pφ e_y, K_pθ e_x, 0] (the printed roll sign
  belongs to a y-right frame). A test checks that the torque moves the ZMP inward on both axes.
* Line 31's "N_legs <= 2" includes N_legs = 0 (a bounce after the contact latch). The ZMP has no
  meaning without a contact (F_z -> 0, the estimate is noise over the 1e-5 N floor), so in Mode 1
  the feed-forward torque needs 1 <= N_legs <= 2 (the text: "if only one or two legs are
  grounded"); the vacuum of lines 33-35 still applies at N_legs = 0. Likewise line 27 engages the
  latch only with 1 <= N_legs <= 2, so that the airborne reset of line 24 is not undone in the same
  cycle.
* `a_max^-` is printed as -17.7 m/s²; `a_vac_mag` (lines 35, 39, 42) is a magnitude, so it uses
  |a_max^-|: line 46 then yields a downward specific thrust of a_vac - (1 - K_grav_scale) ĝ.
* c_solid counts consecutive cycles with N_legs >= 3 (line 24 resets the latch after 5 of them).
* The FHAN runs only during the contact phase and starts at each touchdown from the first valid
  estimate, x1 = (x_raw, y_raw), x2 = 0. Valid: F_z >= ZMP_FZ_START (2 N, 5 σ of the
  accelerometer's 0.4 m/s² on m̂; at the switch's 0.75 N the estimate is noise over the F_z
  floor) on ZMP_START_N (2) consecutive cycles: the IMU's low-pass (~1.6 ms) shows the first
  cycle of a contact force only in part, and its estimate is that of the approach (seen at a
  20°, 1 m/s one-leg touchdown: (0, 0) at 12 N, then (-0.32, 0.10) m at 87 N, the foot being
  at (-0.24, 0)). Before the start the ZMP is unknown: Mode 1 with no ZMP torque, and line 27
  (alignment) cannot engage the latch. The filter stops when the vehicle is airborne (N_legs = 0
  and F_z below ZMP_FZ_START: the switches flicker during the impact's force spike, F_z stays
  high there) and the next valid estimate starts it again. So a one- or two-leg touchdown whose
  estimate lies outside the band runs Mode 1 (the paper's "initial unlocked state");
  restarting at (0, 0) made d_norm = 0 on the first contact cycle and engaged Mode 2 at once.
  The raw estimate is clamped to |x|, |y| <= ZMP_CLAMP (1 m ≈ 4 l, beyond which every barrier
  is saturated anyway); not in the paper, a guard like the "early-exit hardware saturation
  guard" of the tanh barrier.
* With Table 1's h = 0.127 the FHAN is linear for any ZMP (see `filters`): a critically damped
  2nd-order filter at 1/h ≈ 7.9 rad/s. The penetration rate (line 14) is the chain rule of A23
  applied to the FHAN's rate output.
* "Inside the band the penetration is zero": A23 gives d = 0 for s_raw <= -ε only, i.e. on and
  inside the inner edge of the band; within -ε < s_raw < ε it is the Huber quadratic, small and
  C¹ (tests state and check exactly this).
"""
from __future__ import annotations

import math
import struct

import numpy as np

from landing_contract.airframe import Airframe
from landing_contract.bus import ZMP_LOADED_FZ

from .filters import TrackingDifferentiator
from .jit import VEC, helper, kernel, types

__all__ = [
    "DEFAULTS", "LATCH_KEYS", "MODE_FREE", "MODE_SEARCH_ALIGN", "MODE_SNAP", "MODE_PERCH",
    "zmp_estimate", "huber_band", "zmp_penetration", "zmp_penetration_rate", "tanh_barrier",
    "rational_gain_expansion", "zmp_error", "zmp_restoring_torque", "kinetic_shock_compressor",
    "vertical_error_projection", "PhaseLatch", "ZmpAnchoringReference", "ZmpAnchoring",
]

#: MAVLink parameters of the ZMP anchoring (Table 1 / spec/PARAMETERS.md unless marked "ours").
DEFAULTS: dict[str, float] = {
    "ZMP_TD_R": 6100.0,        # FHAN r (Table 1)
    "ZMP_TD_H": 0.127,         # FHAN filter factor h [s] (Table 1)
    "ZMP_EPS": 0.02,           # ε: Huber band half width [m] (App. D.2, Table 1)
    "BETA_ZMP": 42.0,          # β_zmp: tanh barrier slope [1/m] (Alg. 1 line 17)
    "ALPHA_ZMP": 0.1,          # α_zmp: rational gain expansion (line 20)
    "G_BASE": 0.0145,          # G_base (line 18)
    "G_BOOST": 0.43,           # G_boost (line 18)
    "K_INV_COMP": 4.0,         # K_inv_comp: saturation ratio scale [1/m] (line 19)
    "K_D_DIV": 0.664,          # K_d_div: ZMP derivative weight [s] (line 21)
    "K_KIN": 0.45,             # K_kin: kinetic energy scale (line 33)
    "C_BASE": 0.23,            # C_base: vacuum clutch base multiplier (line 34)
    "C_MAX": 0.96,             # C_max: vacuum clutch maximum (lines 34, 39, 42)
    "C_SNAP": 0.72,            # C_snap: snap multiplier (line 39)
    "OMEGA_ANTI_SLIP": 174.1,  # Ω_anti_slip: reverse idle of grounded rotors [rad/s] (line 40)
    "K_GRAV_SCALE": 0.75,      # K_grav_scale (line 46)
    "D_ALIGN": 0.005,          # alignment threshold on d_norm [m] (line 27)
    "C_SOLID_N": 5.0,          # c_solid cycles of N_legs >= 3 that reset the latch (line 24)
    "FZ_MIN": 1e-5,            # F_z denominator floor [N] (App. D.1)
    "ZMP_CLAMP": 1.0,          # ours: |raw ZMP| clamp per axis [m] before the FHAN
    "ZMP_FZ_START": ZMP_LOADED_FZ,  # ours: F_z [N] of a valid estimate (5 σ of 0.4 m/s² on m̂)
    "ZMP_START_N": 2.0,        # ours: consecutive valid estimates before the FHAN starts
}
#: the parameters only the phase latch uses (a variant without the latch leaves them out)
LATCH_KEYS = ("D_ALIGN", "C_SNAP", "OMEGA_ANTI_SLIP", "C_SOLID_N")

MODE_FREE = 0          # not in the contact phase
MODE_SEARCH_ALIGN = 1  # Mode 1: Search & Align (lines 32-35)
MODE_SNAP = 2          # Mode 2, latched snap with the reverse-idle hinge (lines 39-40)
MODE_PERCH = 3         # Mode 2, stable full-surface contact (line 42)

_TANH_GUARD = 20.0     # |β(s_raw + ε/2)| beyond which tanh is ±1 to double precision


# --------------------------------------------------------------------------------------------
# Pure mathematics
# --------------------------------------------------------------------------------------------

def zmp_estimate(mass: float, inertia, h_com: float, specific_force, gyro, alpha,
                 thrust_total: float, tau_thrust_x: float, tau_thrust_y: float,
                 fz_min: float = 1e-5) -> tuple[float, float, float]:
    """Raw body-frame ZMP (Eq. 5-6) -> (x_raw, y_raw, F_z) [m, m, N].

    F_grf = m̂ a_imu - [0, 0, ΣF]; τ_grf = Î α + ω × Î ω - τ_thrust (Î diagonal, App. A.2);
    F_z in the denominator floored at `fz_min` (App. D.1). `inertia` = (Ixx, Iyy, Izz).
    """
    ixx, iyy, izz = inertia
    ax, ay, az = specific_force
    wx, wy, wz = gyro
    fx = mass * ax                              # §2.2.1: F_grf = m̂ a_imu - F_rotor
    fy = mass * ay
    fz = mass * az - thrust_total
    tx = ixx * alpha[0] + (izz - iyy) * wy * wz - tau_thrust_x   # Eq. 5: (ω × Îω)_x
    ty = iyy * alpha[1] + (ixx - izz) * wz * wx - tau_thrust_y   # Eq. 5: (ω × Îω)_y
    den = fz if fz > fz_min else fz_min         # App. D.1 floor
    return (-h_com * fx - ty) / den, (-h_com * fy + tx) / den, fz   # Eq. 6


def huber_band(s_raw: float, eps: float) -> tuple[float, float]:
    """C¹ Huber blend (Alg. 1 lines 7-10, App. D.2) -> (s_eff, ds_eff/ds_raw).

    0 for s_raw <= -ε, (s_raw + ε)²/(4ε) inside the band, s_raw for s_raw >= ε.
    """
    if s_raw >= eps:
        return s_raw, 1.0
    if s_raw <= -eps:
        return 0.0, 0.0
    u = s_raw + eps
    return u * u / (4.0 * eps), u / (2.0 * eps)


def zmp_penetration_rate(x: float, y: float, vx: float, vy: float, l: float, eps: float
                         ) -> tuple[float, float, float, float]:
    """Voronoi projection with the C¹ band (A23, Alg. 1 lines 6-14) and its rate.

    (x, y): ZMP [m], (vx, vy): its rate [m/s], l: arm, ε: band. Returns (d_x, d_y, ḋ_x, ḋ_y).
    For s_raw >= ε, p - d is the Euclidean projection of p onto the diamond |x| + |y| <= l; in the
    band it is the projection onto the diamond shrunk by the Huber deficit s_eff - s_raw <= 0.
    """
    sx = 1.0 if x >= 0.0 else -1.0
    sy = 1.0 if y >= 0.0 else -1.0
    xb, yb = sx * x, sy * y                     # line 6: fold into the first quadrant
    s_raw = xb + yb - l
    if s_raw <= -eps:                           # lines 7-8: stable, early exit
        return 0.0, 0.0, 0.0, 0.0
    s_eff, ds = huber_band(s_raw, eps)          # line 10
    vxb, vyb = sx * vx, sy * vy
    s_dot = ds * (vxb + vyb)
    delta = 0.5 * s_eff                         # line 11
    if xb < delta:                              # line 12: vertex (0, l) region
        dx, dy, ddx, ddy = xb, s_eff - xb, vxb, s_dot - vxb
    elif yb < delta:                            # vertex (l, 0) region
        dx, dy, ddx, ddy = s_eff - yb, yb, s_dot - vyb, vyb
    else:                                       # edge region
        dx = dy = delta
        ddx = ddy = 0.5 * s_dot
    return sx * dx, sy * dy, sx * ddx, sy * ddy  # lines 13-14: restore the quadrant


def zmp_penetration(x: float, y: float, l: float, eps: float = 0.02) -> tuple[float, float]:
    """Penetration d_poly of the ZMP beyond the support diamond (A23, Alg. 1 lines 6-13)."""
    dx, dy, _, _ = zmp_penetration_rate(x, y, 0.0, 0.0, l, eps)
    return dx, dy


def tanh_barrier(s_raw: float, beta: float, eps: float) -> tuple[float, float]:
    """T_v = tanh(β_zmp (s_raw + ε/2)) and dT_v/ds_raw (Alg. 1 line 17), with the early-exit
    saturation guard of §2.3.2."""
    z = beta * (s_raw + 0.5 * eps)
    if z > _TANH_GUARD:
        return 1.0, 0.0
    if z < -_TANH_GUARD:
        return -1.0, 0.0
    t = math.tanh(z)
    return t, beta * (1.0 - t * t)


def rational_gain_expansion(g_nom: float, d_norm: float, k_inv_comp: float, alpha_zmp: float
                            ) -> tuple[float, float, float]:
    """G_zmp = G_nom √(1 + (η³/(η² + 3α))²), η = G_nom d_norm K_inv (Alg. 1 lines 19-20).

    Returns (G_zmp, ∂G/∂G_nom, ∂G/∂d_norm) for the Ġ_zmp of line 21.
    """
    eta = g_nom * d_norm * k_inv_comp           # line 19
    e2 = eta * eta
    den = e2 + 3.0 * alpha_zmp
    q = e2 * eta / den
    root = math.sqrt(1.0 + q * q)               # line 20
    dq = (e2 * e2 + 9.0 * alpha_zmp * e2) / (den * den)
    dg_deta = g_nom * q * dq / root
    return g_nom * root, root + dg_deta * d_norm * k_inv_comp, dg_deta * g_nom * k_inv_comp


def zmp_error(x: float, y: float, vx: float, vy: float, l: float, p: dict
              ) -> tuple[float, float, float, float, float, float, float]:
    """Alg. 1 lines 6-21 for the filtered ZMP (x, y) and its rate (vx, vy); `p` the parameters.

    Returns (e_x, e_y, d_x, d_y, d_norm, s_raw, G_zmp).
    """
    eps = p["ZMP_EPS"]
    s_raw = abs(x) + abs(y) - l
    dx, dy, ddx, ddy = zmp_penetration_rate(x, y, vx, vy, l, eps)
    if s_raw <= -eps:                           # line 8
        return 0.0, 0.0, 0.0, 0.0, 0.0, s_raw, 0.0
    d_norm = math.sqrt(dx * dx + dy * dy)       # line 15
    t_v, dt_v = tanh_barrier(s_raw, p["BETA_ZMP"], eps)          # line 17
    g_nom = p["G_BASE"] + p["G_BOOST"] * (1.0 + t_v)              # line 18
    g, dg_dgnom, dg_dd = rational_gain_expansion(g_nom, d_norm, p["K_INV_COMP"], p["ALPHA_ZMP"])
    s_dot = (vx if x >= 0.0 else -vx) + (vy if y >= 0.0 else -vy)
    d_norm_dot = (dx * ddx + dy * ddy) / d_norm if d_norm > 0.0 else 0.0
    g_dot = dg_dgnom * p["G_BOOST"] * dt_v * s_dot + dg_dd * d_norm_dot
    kdd = p["K_D_DIV"]
    ex = -g * dx - (g * ddx + g_dot * dx) * kdd  # line 21
    ey = -g * dy - (g * ddy + g_dot * dy) * kdd
    return ex, ey, dx, dy, d_norm, s_raw, g


def zmp_restoring_torque(e_x: float, e_y: float, kp_phi: float, kp_theta: float, mass: float,
                         l: float) -> tuple[float, float]:
    """Mode 1 cross-coupled feed-forward torque (Alg. 1 line 32), sign read for FLU:
    τ_zmp = m̂ l diag(K_pφ, K_pθ, 0) (e3 × e_zmp) -> (τ_x, τ_y) [N m] (see the module docstring)."""
    k = mass * l
    return -e_y * kp_phi * k, e_x * kp_theta * k


def kinetic_shock_compressor(v2: float, w2: float, k_kin: float, c_base: float, c_max: float
                             ) -> float:
    """C_dyn = min(C_max, C_base · (1 if E_k < 1 else E_k^¼)), E_k = (‖v‖² + ‖ω‖²) K_kin
    (Alg. 1 lines 33-34); v2 = ‖v^e‖², w2 = ‖ω^b‖²."""
    ek = (v2 + w2) * k_kin
    c = c_base if ek < 1.0 else c_base * math.sqrt(math.sqrt(ek))
    return c if c < c_max else c_max


def vertical_error_projection(a_vac_mag: float, g_est: float, k_grav_scale: float, kp_z: float,
                              k_nn_eff: float) -> float:
    """e_pz = -(a_vac + ĝ K_grav_scale) / (K_pz K_nn_eff) (Alg. 1 line 46): through Eq. 8 it
    commands a_raw,z = -(a_vac + ĝ K_grav_scale), i.e. a downward (reverse) thrust."""
    return -(a_vac_mag + g_est * k_grav_scale) / (kp_z * k_nn_eff)


# --------------------------------------------------------------------------------------------
# Subsystem 2: the phase latch (lines 24-29)
# --------------------------------------------------------------------------------------------

class PhaseLatch:
    """L_snap with its solid-contact counter c_solid (Alg. 1 lines 24-29).

    `enabled=False` keeps L_snap false (a variant without the phase latch)."""

    __slots__ = ("n_solid", "d_align", "enabled", "snap", "c_solid")

    def __init__(self, n_solid: int = 5, d_align: float = 0.005, enabled: bool = True):
        self.n_solid, self.d_align, self.enabled = int(n_solid), float(d_align), bool(enabled)
        self.reset()

    def reset(self) -> None:
        self.snap = False
        self.c_solid = 0

    def update(self, n_legs: int, d_norm: float) -> bool:
        self.c_solid = self.c_solid + 1 if n_legs >= 3 else 0
        if self.c_solid >= self.n_solid or n_legs == 0:      # lines 24-25
            self.snap = False
        if self.enabled and 1 <= n_legs <= 2 and d_norm < self.d_align:   # lines 27-28
            self.snap = True
        return self.snap


# --------------------------------------------------------------------------------------------
# The anchoring logic with its memory
# --------------------------------------------------------------------------------------------

class ZmpAnchoringReference:
    """FHAN-filtered ZMP estimate and Algorithm 1, one `step` per cycle of the contact phase
    (the readable version of `ZmpAnchoring`'s kernel `_zmp_cycle`, which computes the same).

    Telemetry attributes (0 outside the contact phase): x_raw, y_raw, f_z, x_zmp, y_zmp, vx_zmp,
    vy_zmp, d_x, d_y, d_norm, s_raw, g_zmp, mode, n_legs, latch (its `snap`, `c_solid`),
    `fixed` (4,): reverse-idle thrust of hinged rotors, NaN for free ones.
    """

    def __init__(self, af: Airframe, params: dict, phase_latch: bool = True, dt: float = 1e-3):
        self.af = af
        self.dt = float(dt)
        self.latch = PhaseLatch(enabled=phase_latch)
        self.fixed = np.full(4, np.nan)
        self.configure(params)
        self.reset()

    def configure(self, params: dict) -> None:
        """Read the parameters (DEFAULTS keys; latch keys optional when the latch is off)."""
        p = {**DEFAULTS, **{k: float(v) for k, v in params.items() if k in DEFAULTS}}
        self.p = p
        self.latch.n_solid = int(round(p["C_SOLID_N"]))
        self.latch.d_align = p["D_ALIGN"]
        # Reverse idle Ω_anti_slip as a signed thrust (Eq. 2, reverse branch)
        self.f_hinge = -self.af.k_b_rev * p["OMEGA_ANTI_SLIP"] ** 2
        old = getattr(self, "td", None)
        if old is None or (old.r, old.h, old.dt) != (p["ZMP_TD_R"], p["ZMP_TD_H"], self.dt):
            self.td = TrackingDifferentiator(p["ZMP_TD_R"], p["ZMP_TD_H"], self.dt, n=2)
            if old is not None:
                self.td.lock(old.x1, old.x2)

    def reset(self) -> None:
        """Out of the contact phase: latch open, FHAN at rest at the polygon centre."""
        self.latch.reset()
        self.td.reset(0.0)
        self.started = False                # no valid estimate yet (module docstring)
        self.n_valid = 0                    # consecutive cycles with F_z >= ZMP_FZ_START
        self.fixed[:] = np.nan
        self._gyro_prev = None
        self.x_raw = self.y_raw = self.f_z = 0.0
        self.x_zmp = self.y_zmp = self.vx_zmp = self.vy_zmp = 0.0
        self.d_x = self.d_y = self.d_norm = self.s_raw = self.g_zmp = 0.0
        self.e_x = self.e_y = 0.0
        self.mode = MODE_FREE
        self.n_legs = 0
        self.a_vac = 0.0

    def step(self, switches, specific_force, gyro, v, omega, mass: float, inertia,
             thrust_total: float, tau_thrust_x: float, tau_thrust_y: float,
             kp_phi: float, kp_theta: float, a_max_dn: float, g_est: float, kp_z: float,
             k_nn_eff: float):
        """One cycle of Algorithm 1 during the contact phase.

        switches: 4 leg flags δ_i; specific_force, gyro: raw IMU (FLU); v: world velocity and
        omega: body rates of the estimator (line 33); mass, inertia (Ixx, Iyy, Izz): m̂, Î;
        thrust_total, tau_thrust_x/y: the rotor command in force (Eq. 5); kp_phi, kp_theta: line
        32's gains; a_max_dn: a_max^- (sign ignored); g_est: ĝ; kp_z, k_nn_eff: line 46's.

        Returns (τ_zmp_x, τ_zmp_y, e_pz, hold_vz, fixed) with `fixed` None unless the hinge of
        line 40 holds some rotors (then `self.fixed`).
        """
        p, l = self.p, self.af.arm
        n_legs = int(switches[0]) + int(switches[1]) + int(switches[2]) + int(switches[3])  # line 1
        self.n_legs = n_legs

        # Eq. 5-6 with the derived angular acceleration, then the FHAN (§2.2.2).
        gp = self._gyro_prev
        gx, gy, gz = gyro
        if gp is None:
            alpha = (0.0, 0.0, 0.0)
        else:
            inv = 1.0 / self.dt
            alpha = ((gx - gp[0]) * inv, (gy - gp[1]) * inv, (gz - gp[2]) * inv)
        self._gyro_prev = (gx, gy, gz)
        xr, yr, fz = zmp_estimate(mass, inertia, self.af.contact_plane_depth, specific_force, (gx, gy, gz),
                                  alpha, thrust_total, tau_thrust_x, tau_thrust_y, p["FZ_MIN"])
        c = p["ZMP_CLAMP"]
        xr = c if xr > c else (-c if xr < -c else xr)
        yr = c if yr > c else (-c if yr < -c else yr)
        self.x_raw, self.y_raw, self.f_z = xr, yr, fz
        fz_start = p["ZMP_FZ_START"]
        if not self.started:
            self.n_valid = self.n_valid + 1 if fz >= fz_start else 0
            if self.n_valid >= p["ZMP_START_N"]:    # the first valid estimate
                self.td.lock((xr, yr), 0.0)
                self.started = True
        elif n_legs == 0 and fz < fz_start:     # airborne: the next touchdown restarts it
            self.started = False
            self.n_valid = 0
        if self.started:
            (x, y), (vx, vy) = self.td.step_lists((xr, yr))
            # Lines 5-21: penetration, barrier, rational expansion, ZMP error.
            ex, ey, dx, dy, d_norm, s_raw, g = zmp_error(x, y, vx, vy, l, p)
        else:                                   # the ZMP is not known yet
            x = y = vx = vy = ex = ey = dx = dy = d_norm = g = 0.0
            s_raw = -l
        self.x_zmp, self.y_zmp, self.vx_zmp, self.vy_zmp = x, y, vx, vy
        self.e_x, self.e_y, self.d_x, self.d_y = ex, ey, dx, dy
        self.d_norm, self.s_raw, self.g_zmp = d_norm, s_raw, g

        # Lines 24-29: Subsystem 2, the phase latch (alignment needs a known ZMP).
        snap = self.latch.update(n_legs, d_norm if self.started else math.inf)

        # Lines 31-44: Subsystem 3, torque arbitration and actuator mix.
        a_dn = abs(a_max_dn)
        fixed = None
        tx = ty = 0.0
        if not snap and n_legs <= 2:            # Mode 1: Search & Align
            if n_legs >= 1:                     # line 32 (needs a contact, see module docstring)
                tx, ty = zmp_restoring_torque(ex, ey, kp_phi, kp_theta, mass, l)
            vx_, vy_, vz_ = v
            wx_, wy_, wz_ = omega
            c_dyn = kinetic_shock_compressor(vx_ * vx_ + vy_ * vy_ + vz_ * vz_,
                                             wx_ * wx_ + wy_ * wy_ + wz_ * wz_,
                                             p["K_KIN"], p["C_BASE"], p["C_MAX"])  # lines 33-34
            a_vac = a_dn * c_dyn                # line 35
            hold_vz = False
            self.mode = MODE_SEARCH_ALIGN
        else:                                   # Mode 2: Impact & Perch, kill-switch (line 37)
            hold_vz = True                      # §2.3.2: vertical velocity tracking suspended
            if snap and n_legs <= 2:            # lines 38-40
                a_vac = a_dn * p["C_MAX"] * p["C_SNAP"]
                fx = self.fixed
                fh = self.f_hinge
                for i in range(4):
                    fx[i] = fh if switches[i] else math.nan
                fixed = fx
                self.mode = MODE_SNAP
            else:                               # line 42
                a_vac = a_dn * p["C_MAX"]
                self.mode = MODE_PERCH
        self.a_vac = a_vac
        e_pz = vertical_error_projection(a_vac, g_est, p["K_GRAV_SCALE"], kp_z, k_nn_eff)  # line 46
        return tx, ty, e_pz, hold_vz, fixed

    def end_contact(self) -> None:
        """Leave the contact phase: next contact restarts the filter and the latch."""
        self.reset()


# --------------------------------------------------------------------------------------------
# The compiled cycle (`ZmpAnchoring`): the functions above, restated for the kernel (a kernel
# calls helpers of its own file only; tests/unit/test_zmp.py checks it against the reference)
# --------------------------------------------------------------------------------------------
# `inp`: switches (4), specific force (3), gyro (3), m̂, Î (3), ΣF, τ_x, τ_y in force, K_pφ,
# K_pθ, a_max^-, ĝ, K_pz, K_nn_eff
(_I_SW, _I_F, _I_G, _I_M, _I_I, _I_FT, _I_TX, _I_TY, _I_KPP, _I_KPT, _I_ADN, _I_GEST, _I_KPZ,
 _I_KNN, N_IN) = (0, 4, 7, 10, 11, 14, 15, 16, 17, 18, 19, 20, 21, 22, 23)
# `est`, the state estimate (`estimation.StateFilter.est`): v (world), ω (line 33)
(_E_V, _E_OMEGA, N_EST) = (3, 22, 25)
IN = struct.Struct(f"<{N_IN}d")         # packs `inp`
# `prm`
(_P_EPS, _P_BETA, _P_ALPHA, _P_GBASE, _P_GBOOST, _P_KINV, _P_KDD, _P_KKIN, _P_CBASE, _P_CMAX,
 _P_CSNAP, _P_KGRAV, _P_FZMIN, _P_CLAMP, _P_HCOM, _P_L, _P_DT, _P_TDR, _P_TDH, _P_HINGE, _P_LATCH,
 _P_NSOLID, _P_DALIGN, _P_FZSTART, _P_STARTN, _N_PRM) = range(26)
# `st`: the previous gyro and whether there is one, the FHAN's x1, x2 (2 each), L_snap, c_solid,
# whether the FHAN has started and the valid estimates counted towards it, then what
# `ZmpAnchoringReference` keeps for telemetry (in `_TEL` order) and `fixed` (4)
(_S_GP, _S_HAVE_GP, _S_X1, _S_X2, _S_SNAP, _S_CSOLID, _S_STARTED, _S_NVALID, _S_TEL) = (
    0, 3, 4, 6, 8, 9, 10, 11, 12)
_TEL = ("x_raw", "y_raw", "f_z", "x_zmp", "y_zmp", "vx_zmp", "vy_zmp", "d_x", "d_y", "d_norm",
        "s_raw", "g_zmp", "e_x", "e_y", "mode", "n_legs", "a_vac")
_S_FIXED = _S_TEL + len(_TEL)
_N_ST = _S_FIXED + 4
# `out`: τ_zmp,x, τ_zmp,y, e_pz, hold_vz, whether rotors are hinged (`fixed` then in st)
N_OUT = 5


@helper
def _fhan2(x1: float, x2: float, r: float, h: float) -> float:
    """`filters.fhan`."""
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
def _k_penetration_rate(x, y, vx, vy, l, eps):
    """`zmp_penetration_rate`."""
    sx = 1.0 if x >= 0.0 else -1.0
    sy = 1.0 if y >= 0.0 else -1.0
    xb, yb = sx * x, sy * y
    s_raw = xb + yb - l
    if s_raw <= -eps:
        return 0.0, 0.0, 0.0, 0.0
    if s_raw >= eps:                                    # `huber_band`
        s_eff, ds = s_raw, 1.0
    else:
        u = s_raw + eps
        s_eff, ds = u * u / (4.0 * eps), u / (2.0 * eps)
    vxb, vyb = sx * vx, sy * vy
    s_dot = ds * (vxb + vyb)
    delta = 0.5 * s_eff
    if xb < delta:
        dx, dy, ddx, ddy = xb, s_eff - xb, vxb, s_dot - vxb
    elif yb < delta:
        dx, dy, ddx, ddy = s_eff - yb, yb, s_dot - vyb, vyb
    else:
        dx = dy = delta
        ddx = ddy = 0.5 * s_dot
    return sx * dx, sy * dy, sx * ddx, sy * ddy


@helper
def _k_zmp_error(x, y, vx, vy, l, prm):
    """`zmp_error` (lines 6-21) with `tanh_barrier` and `rational_gain_expansion`."""
    eps = prm[_P_EPS]
    s_raw = abs(x) + abs(y) - l
    dx, dy, ddx, ddy = _k_penetration_rate(x, y, vx, vy, l, eps)
    if s_raw <= -eps:
        return 0.0, 0.0, 0.0, 0.0, 0.0, s_raw, 0.0
    d_norm = math.sqrt(dx * dx + dy * dy)
    beta = prm[_P_BETA]
    z = beta * (s_raw + 0.5 * eps)
    if z > _TANH_GUARD:
        t_v, dt_v = 1.0, 0.0
    elif z < -_TANH_GUARD:
        t_v, dt_v = -1.0, 0.0
    else:
        t_v = math.tanh(z)
        dt_v = beta * (1.0 - t_v * t_v)
    g_boost = prm[_P_GBOOST]
    g_nom = prm[_P_GBASE] + g_boost * (1.0 + t_v)
    k_inv, alpha = prm[_P_KINV], prm[_P_ALPHA]
    eta = g_nom * d_norm * k_inv
    e2 = eta * eta
    den = e2 + 3.0 * alpha
    q = e2 * eta / den
    root = math.sqrt(1.0 + q * q)
    dq = (e2 * e2 + 9.0 * alpha * e2) / (den * den)
    dg_deta = g_nom * q * dq / root
    g, dg_dgnom, dg_dd = g_nom * root, root + dg_deta * d_norm * k_inv, dg_deta * g_nom * k_inv
    s_dot = (vx if x >= 0.0 else -vx) + (vy if y >= 0.0 else -vy)
    d_norm_dot = (dx * ddx + dy * ddy) / d_norm if d_norm > 0.0 else 0.0
    g_dot = dg_dgnom * g_boost * dt_v * s_dot + dg_dd * d_norm_dot
    kdd = prm[_P_KDD]
    ex = -g * dx - (g * ddx + g_dot * dx) * kdd
    ey = -g * dy - (g * ddy + g_dot * dy) * kdd
    return ex, ey, dx, dy, d_norm, s_raw, g


@kernel(types.void(VEC, VEC, VEC, VEC, VEC))
def _zmp_cycle(inp, est, prm, st, out):
    """One cycle of `ZmpAnchoringReference.step` (Eq. 5-6, the FHAN, Algorithm 1) on flat
    arrays (slots above)."""
    n_legs = 0
    for i in range(4):
        if inp[_I_SW + i] != 0.0:
            n_legs += 1
    gx, gy, gz = inp[_I_G], inp[_I_G + 1], inp[_I_G + 2]
    if st[_S_HAVE_GP] < 0.5:
        al0 = al1 = 0.0
    else:
        inv = 1.0 / prm[_P_DT]
        al0, al1 = (gx - st[_S_GP]) * inv, (gy - st[_S_GP + 1]) * inv
    st[_S_GP], st[_S_GP + 1], st[_S_GP + 2], st[_S_HAVE_GP] = gx, gy, gz, 1.0
    # Eq. 5-6 (`zmp_estimate`)
    mass, ixx, iyy, izz = inp[_I_M], inp[_I_I], inp[_I_I + 1], inp[_I_I + 2]
    h_com = prm[_P_HCOM]
    fx = mass * inp[_I_F]
    fy = mass * inp[_I_F + 1]
    fz = mass * inp[_I_F + 2] - inp[_I_FT]
    tx = ixx * al0 + (izz - iyy) * gy * gz - inp[_I_TX]
    ty = iyy * al1 + (ixx - izz) * gz * gx - inp[_I_TY]
    den = fz if fz > prm[_P_FZMIN] else prm[_P_FZMIN]
    xr, yr = (-h_com * fx - ty) / den, (-h_com * fy + tx) / den
    c = prm[_P_CLAMP]
    xr = c if xr > c else (-c if xr < -c else xr)
    yr = c if yr > c else (-c if yr < -c else yr)
    # the FHAN (`TrackingDifferentiator.step_lists`) from the first valid estimate
    if st[_S_STARTED] < 0.5:
        st[_S_NVALID] = st[_S_NVALID] + 1.0 if fz >= prm[_P_FZSTART] else 0.0
        if st[_S_NVALID] >= prm[_P_STARTN]:
            st[_S_X1], st[_S_X1 + 1], st[_S_X2], st[_S_X2 + 1] = xr, yr, 0.0, 0.0
            st[_S_STARTED] = 1.0
    elif n_legs == 0 and fz < prm[_P_FZSTART]:
        st[_S_STARTED] = 0.0
        st[_S_NVALID] = 0.0
    started = st[_S_STARTED] >= 0.5
    l = prm[_P_L]
    if started:
        r, h, dt = prm[_P_TDR], prm[_P_TDH], prm[_P_DT]
        for i in range(2):
            a1, a2 = st[_S_X1 + i], st[_S_X2 + i]
            fh = _fhan2(a1 - (xr if i == 0 else yr), a2, r, h)
            st[_S_X1 + i], st[_S_X2 + i] = a1 + dt * a2, a2 + dt * fh
        x, y, vx, vy = st[_S_X1], st[_S_X1 + 1], st[_S_X2], st[_S_X2 + 1]
        ex, ey, dx, dy, d_norm, s_raw, g = _k_zmp_error(x, y, vx, vy, l, prm)
    else:
        x = y = vx = vy = ex = ey = dx = dy = d_norm = g = 0.0
        s_raw = -l
    # lines 24-29 (`PhaseLatch.update`)
    c_solid = st[_S_CSOLID] + 1.0 if n_legs >= 3 else 0.0
    snap = st[_S_SNAP] >= 0.5
    if c_solid >= prm[_P_NSOLID] or n_legs == 0:
        snap = False
    if prm[_P_LATCH] >= 0.5 and started and 1 <= n_legs <= 2 and d_norm < prm[_P_DALIGN]:
        snap = True
    st[_S_CSOLID], st[_S_SNAP] = c_solid, 1.0 if snap else 0.0
    # lines 31-46
    a_dn = abs(inp[_I_ADN])
    hinged = False
    tzx = tzy = 0.0
    if not snap and n_legs <= 2:                        # Mode 1: Search & Align
        if n_legs >= 1:                                 # line 32, `zmp_restoring_torque`
            k = mass * l
            tzx, tzy = -ey * inp[_I_KPP] * k, ex * inp[_I_KPT] * k
        u0, u1, u2 = est[_E_V], est[_E_V + 1], est[_E_V + 2]                # v (line 33)
        w0, w1, w2_ = est[_E_OMEGA], est[_E_OMEGA + 1], est[_E_OMEGA + 2]   # ω
        v2 = u0 * u0 + u1 * u1 + u2 * u2
        w2 = w0 * w0 + w1 * w1 + w2_ * w2_
        ek = (v2 + w2) * prm[_P_KKIN]                   # `kinetic_shock_compressor`
        c_dyn = prm[_P_CBASE] if ek < 1.0 else prm[_P_CBASE] * math.sqrt(math.sqrt(ek))
        c_dyn = c_dyn if c_dyn < prm[_P_CMAX] else prm[_P_CMAX]
        a_vac = a_dn * c_dyn
        hold = False
        mode = MODE_SEARCH_ALIGN
    else:                                               # Mode 2: Impact & Perch
        hold = True
        if snap and n_legs <= 2:                        # lines 38-40
            a_vac = a_dn * prm[_P_CMAX] * prm[_P_CSNAP]
            for i in range(4):
                st[_S_FIXED + i] = prm[_P_HINGE] if inp[_I_SW + i] != 0.0 else math.nan
            hinged = True
            mode = MODE_SNAP
        else:                                           # line 42
            a_vac = a_dn * prm[_P_CMAX]
            mode = MODE_PERCH
    e_pz = -(a_vac + inp[_I_GEST] * prm[_P_KGRAV]) / (inp[_I_KPZ] * inp[_I_KNN])   # line 46
    b = _S_TEL
    st[b], st[b + 1], st[b + 2], st[b + 3], st[b + 4], st[b + 5] = xr, yr, fz, x, y, vx
    st[b + 6], st[b + 7], st[b + 8], st[b + 9], st[b + 10], st[b + 11] = vy, dx, dy, d_norm, s_raw, g
    st[b + 12], st[b + 13], st[b + 14], st[b + 15], st[b + 16] = ex, ey, mode, n_legs, a_vac
    out[0], out[1], out[2] = tzx, tzy, e_pz
    out[3], out[4] = 1.0 if hold else 0.0, 1.0 if hinged else 0.0


class ZmpAnchoring(ZmpAnchoringReference):
    """`ZmpAnchoringReference` on the compiled cycle `_zmp_cycle`: the same parameters, results
    and telemetry attributes. `cycle()` is the 1 kHz path: the caller writes `inp`."""

    def __init__(self, af: Airframe, params: dict, phase_latch: bool = True, dt: float = 1e-3):
        self.inp = np.zeros(N_IN)
        self._est = np.zeros(N_EST)                     # `step`'s v, ω
        self.out = np.zeros(N_OUT)
        self._prm = np.zeros(_N_PRM)
        self._st = np.zeros(_N_ST)
        super().__init__(af, params, phase_latch, dt)

    def configure(self, params: dict) -> None:
        super().configure(params)
        p, af, lt = self.p, self.af, self.latch
        self._prm[:] = (p["ZMP_EPS"], p["BETA_ZMP"], p["ALPHA_ZMP"], p["G_BASE"], p["G_BOOST"],
                        p["K_INV_COMP"], p["K_D_DIV"], p["K_KIN"], p["C_BASE"], p["C_MAX"],
                        p["C_SNAP"], p["K_GRAV_SCALE"], p["FZ_MIN"], p["ZMP_CLAMP"],
                        af.contact_plane_depth, af.arm, self.dt, self.td.r, self.td.h,
                        self.f_hinge, lt.enabled, lt.n_solid, lt.d_align, p["ZMP_FZ_START"],
                        p["ZMP_START_N"])

    def reset(self) -> None:
        super().reset()
        self._st[:] = 0.0
        self._st[_S_FIXED:_S_FIXED + 4] = math.nan

    def cycle(self, est: np.ndarray) -> tuple:
        """One cycle from `inp` and the state estimate `est` (slots `_I_*`, `_E_*`)
        -> (τ_zmp,x, τ_zmp,y, e_pz, hold_vz, fixed or None)."""
        _zmp_cycle(self.inp, est, self._prm, self._st, self.out)
        st = self._st
        (self.x_raw, self.y_raw, self.f_z, self.x_zmp, self.y_zmp, self.vx_zmp, self.vy_zmp,
         self.d_x, self.d_y, self.d_norm, self.s_raw, self.g_zmp, self.e_x, self.e_y, mode, n_legs,
         self.a_vac, f0, f1, f2, f3) = st[_S_TEL:].tolist()
        self.mode, self.n_legs = int(mode), int(n_legs)
        self.latch.snap, self.latch.c_solid = bool(st[_S_SNAP] >= 0.5), int(st[_S_CSOLID])
        self.started, self.n_valid = bool(st[_S_STARTED] >= 0.5), int(st[_S_NVALID])
        tx, ty, e_pz, hold, hinged = self.out.tolist()
        fixed = None
        if hinged >= 0.5:
            fixed = self.fixed
            fixed[:] = (f0, f1, f2, f3)
        return tx, ty, e_pz, hold >= 0.5, fixed

    def step(self, switches, specific_force, gyro, v, omega, mass: float, inertia,
             thrust_total: float, tau_thrust_x: float, tau_thrust_y: float,
             kp_phi: float, kp_theta: float, a_max_dn: float, g_est: float, kp_z: float,
             k_nn_eff: float):
        """`ZmpAnchoringReference.step` through the kernel (same arguments and results)."""
        IN.pack_into(self.inp, 0, *switches, *specific_force, *gyro, mass, *inertia, thrust_total,
                     tau_thrust_x, tau_thrust_y, kp_phi, kp_theta, a_max_dn, g_est, kp_z, k_nn_eff)
        est = self._est
        est[_E_V:_E_V + 3], est[_E_OMEGA:_E_OMEGA + 3] = v, omega
        return self.cycle(est)
