"""Rotor aerodynamics of the plant (App. B.2): BEMT thrust, reactive yaw, flapping, drag, gyro.

What `RotorAero.wrench` returns, and where the world applies it:

* ``thrust[i]``: signed rotor force along +z body [N] (negative = reverse thrust, as Eq. 2),
  ground effect included. Apply it **at rotor hub i**; its moment about the CoM comes from
  that point of application and is *not* in ``torque_body``.
* ``force_body``: parasitic drag (A13) + blade-flapping forces, body frame [N]. Apply **at the
  body-frame origin** (the nominal CoM, the rotor plane).
* ``torque_body``: parasitic drag (A14) + flapping hub moments + the moments of the flapping
  forces (which act at the hubs) about the body origin + gyroscopic reactions (A12) + the sum
  of the reactive yaw torques ``yaw_torque``. Body frame [N m], about the body origin.

Inflow model (the paper names Glauert's implicit equation by Newton–Raphson, VRS-capable, and
nothing more; this is our choice). Per rotor, in that rotor's own thrust frame (climb velocity
V_c along its thrust direction, edgewise speed V_x, induced velocity v, tip speed V_t = |Ω|R):

    blade elements (linear twist, uniform inflow; Leishman, Principles of Helicopter
    Aerodynamics, Ch. 3):   T/(ρA) = k1 (V_t² + 1.5 V_x²) − k2 V_t (V_c + v)
    momentum (Glauert):     T/(ρA) = 2 v U,  U² = V_x² + (V_c + v)² + g V_c² δ²(s)

U is Glauert's mass-flow velocity with one addition, active only when the free stream opposes
the wake (descent, V_c·T < 0): a bump δ²(s) = D exp(−((s − s_c)/h)²) in s = |v/V_c|, faded
with edgewise speed by g = exp(−8 V_x²/V_c²). It fills the gap 0.5 < s < 1 where Glauert's
equation has no physical root (the vortex-ring and turbulent-wake states): the product
v·U is then strictly increasing in v for every (V_c, V_x), so the coupled BEMT equation has
exactly one root, which a bracketed Newton–Raphson finds from any start. (D, s_c, h) were
fitted to Leishman's empirical VRS curve (Principles of Helicopter Aerodynamics, 2nd ed.,
§2.14: κ + k1 x + … + k4 x⁴, x = V_c/v_h, with κ = 1.15 normalised to 1): within 12 %
for −2 ≤ V_c/v_h ≤ −0.3; it equals Glauert exactly in climb, hover and forward flight, and
to < 1 % in the windmill-brake state (V_c/v_h < −2.2).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from landing_contract.airframe import Airframe

from .step_kernels import AERO, aero_wrench


@dataclass(frozen=True)
class RotorAeroParams:
    # Rotor radius: not given. 13-inch props (R = 0.165 m) are the largest that clear each
    # other on a 0.24 m "+" frame (hub spacing 0.34 m), and the smallest for which k_tau is
    # consistent with momentum theory (k_prof > 0): hover figure of merit ≈ 0.83.
    radius: float = 0.165                 # R [m]
    rho: float = 1.225                    # air density [kg/m^3], ISA sea level
    solidity: float = 0.13                # σ = N c / (π R), two 34 mm blades (chosen)
    lift_slope: float = 5.73              # blade-section lift-curve slope a [1/rad] (≈ 0.9·2π)
    mu_cap: float = 0.5                   # advance ratio above which the μ² term is held [-]
    # VRS bump δ²(s) (see module docstring): fitted to Leishman's empirical curve.
    vrs_d: float = 0.12
    vrs_sc: float = 0.96
    vrs_h: float = 0.29
    eps_omega: float = 1e-3               # ε of the induced-torque term [rad/s] (App. B.2)
    # Blade flapping (lumped: thrust tilt β = flap_gain·μ away from the hub's edgewise velocity).
    # flap_gain chosen so the resulting rotor drag at hover is ≈ 0.25 N/(m/s) for the 1 kg
    # vehicle, the order reported for ~1 kg quadrotors (Mahony, Kumar & Corke, IEEE RAM 2012).
    flap_gain: float = 0.9                # dβ/dμ [rad]
    flap_max: float = 0.25                # β cap [rad]
    hub_stiffness: float = 0.1            # k_β, hub moment per flap angle [N m/rad] (chosen)
    # Parasitic drag (A13, A14), body axes; not given. D_v2 = ½ρC_dA with C_d ≈ 1, frontal
    # area 0.015 m² (x, y) and planform 0.045 m² (z); D_ω2 from the arms' ½ρC_d w ∫r³dr.
    d_v1: tuple[float, float, float] = (0.01, 0.01, 0.01)       # [N s/m]
    d_v2: tuple[float, float, float] = (0.01, 0.01, 0.027)      # [N s²/m²]
    d_w1: tuple[float, float, float] = (1e-4, 1e-4, 1e-4)       # [N m s/rad]
    d_w2: tuple[float, float, float] = (3e-5, 3e-5, 5e-5)       # [N m s²/rad²]
    nr_tol: float = 1e-9                  # Newton–Raphson step tolerance [m/s]
    nr_max_iter: int = 50
    # Switches: bemt=False gives Eq. 2 thrust and k_tau·Ω² yaw exactly (no inflow physics).
    bemt: bool = True
    flapping: bool = True
    drag: bool = True
    gyroscopic: bool = True

    @property
    def disc_area(self) -> float:
        return math.pi * self.radius * self.radius


@dataclass(frozen=True)
class BladeConstants:
    """Per-direction blade-element constants, derived so that hover reproduces Eq. 2."""

    k1: float        # (σa/2)(θ_75/3) [-]
    k2: float        # σa/4 [-]
    k_prof: float    # profile part of the yaw torque coefficient [N m s²/rad²]
    theta75: float   # implied blade pitch at 0.75 R [rad] (for logging)


def blade_constants(k_thrust: float, k_torque: float, p: RotorAeroParams) -> BladeConstants:
    """Choose θ_75 so hover thrust is k Ω² (Eq. 2) and k_prof so hover yaw torque is k_τ Ω²."""
    area = p.disc_area
    ct_hover = k_thrust / (p.rho * area * p.radius ** 2)          # hover C_T, independent of Ω
    k2 = p.solidity * p.lift_slope / 4.0
    k1 = ct_hover + k2 * math.sqrt(ct_hover / 2.0)
    # hover induced torque T v_h / Ω = k^1.5 Ω² / sqrt(2ρA): the rest is profile drag
    k_prof = k_torque - k_thrust ** 1.5 / math.sqrt(2.0 * p.rho * area)
    if k_prof <= 0.0:
        raise ValueError(
            f"rotor radius {p.radius} m is too small for k_tau={k_torque}: momentum theory "
            "needs more power than the torque coefficient allows; raise RotorAeroParams.radius")
    return BladeConstants(k1, k2, k_prof, 6.0 * k1 / (p.solidity * p.lift_slope))


def mass_flow_velocity(v: float, v_climb: float, v_edge: float, p: RotorAeroParams,
                       orientation: float = 1.0) -> float:
    """Glauert's mass-flow velocity U with the descent (VRS) bump; orientation = sign of thrust."""
    u = v_climb + v
    u2 = v_edge * v_edge + u * u
    vc2 = v_climb * v_climb
    if v_climb * orientation < 0.0 and vc2 > 1e-18:   # free stream opposes the wake: descent
        s = orientation * v / abs(v_climb)
        z = (s - p.vrs_sc) / p.vrs_h
        u2 += vc2 * p.vrs_d * math.exp(-z * z - 8.0 * v_edge * v_edge / vc2)
    return math.sqrt(u2)


def induced_velocity(omega_abs: float, v_climb: float, v_edge: float, bc: BladeConstants,
                     p: RotorAeroParams, v_guess: float | None = None) -> tuple[float, float, int]:
    """Solve the coupled BEMT/Glauert equation (App. B.2) for one rotor by safeguarded Newton.

    omega_abs: |Ω| [rad/s]; v_climb: V_c, hub velocity along the rotor's thrust direction
    [m/s] (negative = descent); v_edge: V_x, edgewise hub speed [m/s] (≥ 0).
    Returns (v_ind [m/s], thrust T along the rotor's thrust direction [N], iterations).
    """
    vt = omega_abs * p.radius
    if vt < 1e-9:
        return 0.0, 0.0, 0
    vx2 = v_edge * v_edge
    cap2 = p.mu_cap * p.mu_cap * vt * vt
    k1x = bc.k1 * (vt * vt + 1.5 * (vx2 if vx2 < cap2 else cap2))
    k2vt = bc.k2 * vt
    c0 = k1x - k2vt * v_climb                      # T/(ρA) with no induced velocity
    if c0 == 0.0:
        return 0.0, 0.0, 0
    o = 1.0 if c0 > 0.0 else -1.0                  # orientation of the thrust
    # f(v) = 2 v U(v) − (c0 − k2 V_t v) is strictly increasing; f(0) = −c0, f(c0/k2Vt) ≥ 0.
    lo, hi = (0.0, c0 / k2vt) if o > 0.0 else (c0 / k2vt, 0.0)
    v = v_guess if v_guess is not None else o * math.sqrt(abs(c0) * 0.5)   # hover-like start
    if not lo < v < hi:
        v = 0.5 * (lo + hi)
    vc2 = v_climb * v_climb
    descent = v_climb * o < 0.0 and vc2 > 1e-18      # the VRS bump; nil below 1e-9 m/s
    if descent:
        inv_vc = 1.0 / abs(v_climb)
        fade = p.vrs_d * vc2 * math.exp(-8.0 * vx2 / vc2)
        sc, h2 = p.vrs_sc, p.vrs_h * p.vrs_h
    tol = p.nr_tol
    for it in range(1, p.nr_max_iter + 1):
        u = v_climb + v
        u2 = vx2 + u * u
        du2 = 2.0 * u                               # d(U²)/dv
        if descent:
            s = o * v * inv_vc
            z = s - sc
            bump = fade * math.exp(-z * z / h2)
            u2 += bump
            du2 += bump * (-2.0 * z / h2) * o * inv_vc
        big_u = math.sqrt(u2) if u2 > 1e-300 else 1e-150
        f = 2.0 * v * big_u - c0 + k2vt * v
        if f > 0.0:
            hi = v
        else:
            lo = v
        df = 2.0 * big_u + v * du2 / big_u + k2vt
        step = f / df
        if abs(step) < tol:
            v -= step
            break
        v_new = v - step
        if not lo < v_new < hi:                     # Newton left the bracket: bisect
            v_new = 0.5 * (lo + hi)
        v = v_new
        if hi - lo < tol:
            break
    thrust = p.rho * p.disc_area * (c0 - k2vt * v)
    return v, thrust, it


@dataclass
class AeroResult:
    thrust: np.ndarray        # (4,) signed rotor force along +z body at each hub [N]
    yaw_torque: np.ndarray    # (4,) reactive yaw torque on the body about +z [N m] (in torque_body)
    v_ind: np.ndarray         # (4,) induced velocity, positive along each rotor's wake [m/s]
    force_body: np.ndarray    # (3,) drag + flapping, at the body origin [N]
    torque_body: np.ndarray   # (3,) drag + flapping + gyroscopic + Σ yaw_torque [N m]


class RotorAero:
    """The four rotors' aerodynamics and rotor-inertia reactions (App. B.2, A12–A14).

    Holds only the last induced velocities (warm start for Newton–Raphson), so it is cheap
    and stateless in effect: results do not depend on the call history beyond convergence.
    """

    def __init__(self, params: RotorAeroParams | None = None, airframe: Airframe | None = None,
                 j_rotor: np.ndarray | None = None):
        self.p = p = params or RotorAeroParams()
        af = airframe or Airframe()
        self.bc_fwd = blade_constants(af.k_b, af.k_tau, p)
        self.bc_rev = blade_constants(af.k_b_rev, af.k_tau_rev, p)
        self._k_b, self._k_b_rev = af.k_b, af.k_b_rev
        self._k_tau, self._k_tau_rev = af.k_tau, af.k_tau_rev
        self._hubs = [tuple(map(float, r)) for r in af.rotor_positions()]
        self._spin = [float(s) for s in af.spin]
        j = np.full(4, af.j_prop + af.j_motor) if j_rotor is None else np.asarray(j_rotor, float)
        self._sj = [s * float(ji) for s, ji in zip(self._spin, j)]   # s_i J_r,i
        self.rec = self._record(af)
        self.reset()

    def _record(self, af: Airframe) -> np.ndarray:
        """These parameters as the compiled twin's record (`step_kernels.AERO`)."""
        p, rec = self.p, np.zeros(1, AERO)
        for name in ("radius", "rho", "mu_cap", "vrs_d", "vrs_sc", "vrs_h", "eps_omega", "flap_gain",
                     "flap_max", "hub_stiffness", "d_v1", "d_v2", "d_w1", "d_w2", "nr_tol",
                     "nr_max_iter", "bemt", "flapping", "drag", "gyroscopic"):
            rec[name] = getattr(p, name)
        rec["area"] = p.disc_area
        rec["bc"] = [[b.k1, b.k2, b.k_prof] for b in (self.bc_fwd, self.bc_rev)]
        rec["k_b"], rec["k_b_rev"], rec["k_tau"], rec["k_tau_rev"] = (
            self._k_b, self._k_b_rev, self._k_tau, self._k_tau_rev)
        rec["hubs"], rec["spin"], rec["sj"] = self._hubs, self._spin, self._sj
        rec["omega_max"], rec["omega_max_rev"] = af.omega_max, af.omega_max_rev
        return rec

    def reset(self) -> None:
        self.rec["v_prev"] = np.nan             # no Newton warm start yet
        self.rec["v_ind"] = 0.0
        self.rec["omega"] = 0.0

    def wrench(self, omega, omega_dot, v_body, w_body, ge_ratio=None) -> AeroResult:
        """Rotor and airframe aerodynamic wrench for one step (see the module docstring).

        omega, omega_dot: (4,) signed rotor speeds [rad/s] and accelerations [rad/s²];
        v_body: (3,) velocity of the body origin in body axes [m/s] (still air);
        w_body: (3,) body rates [rad/s]; ge_ratio: (4,) Cheeseman–Bennett factors (A15)
        computed by `ground_effect.thrust_ratio`, or None. They scale forward thrust only
        (a reverse rotor blows away from the ground); yaw torque keeps the out-of-ground-effect
        induced power (constant power: ground effect buys thrust, not torque).

        This is the readable implementation; `wrench_compiled` (and the plant's step) run its
        compiled twin, `step_kernels.aero_wrench`. Both keep the warm start in `rec.v_prev`.
        """
        p = self.p
        om = omega.tolist() if hasattr(omega, "tolist") else list(omega)
        vx, vy, vz = (v_body.tolist() if hasattr(v_body, "tolist") else v_body)
        wx, wy, wz = (w_body.tolist() if hasattr(w_body, "tolist") else w_body)
        ge = None if ge_ratio is None else (
            ge_ratio.tolist() if hasattr(ge_ratio, "tolist") else list(ge_ratio))
        thrust = [0.0] * 4
        yaw = [0.0] * 4
        vind = [0.0] * 4
        fx = fy = 0.0
        tx = ty = tz = 0.0
        r_rot = p.radius
        v_prev = self.rec["v_prev"][0]
        for i in range(4):
            o = om[i]
            d = 1.0 if o >= 0.0 else -1.0
            oa = abs(o)
            rx, ry, rz = self._hubs[i]
            hvx = vx + wy * rz - wz * ry           # hub velocity v + ω × r
            hvy = vy + wz * rx - wx * rz
            hvz = vz + wx * ry - wy * rx
            v_edge = math.sqrt(hvx * hvx + hvy * hvy)
            if p.bemt:
                bc = self.bc_fwd if d > 0.0 else self.bc_rev
                v_climb = d * hvz
                guess = float(v_prev[i])
                v, t, _ = induced_velocity(oa, v_climb, v_edge, bc, p,
                                           None if math.isnan(guess) else guess)
                v_prev[i] = v
                # App. B.2: τ_z,i = [k_prof Ω² + (v_z + v_ind) F/(|Ω| + ε)], reacting on the body
                q = bc.k_prof * o * o + (v_climb + v) * t / (oa + p.eps_omega)
            else:                                   # Eq. 2 and the static torque coefficients
                kb = self._k_b if d > 0.0 else self._k_b_rev
                t = kb * o * o
                v = math.sqrt(t / (2.0 * p.rho * p.disc_area))
                q = (self._k_tau if d > 0.0 else self._k_tau_rev) * o * o
            f = d * t                               # signed force along +z body
            if ge is not None and f > 0.0:
                f *= ge[i]                          # Eq. A15
            thrust[i] = f
            vind[i] = v
            yaw[i] = -self._spin[i] * d * q          # reaction opposes the spin s_i sgn(Ω)
            tz += yaw[i]
            if p.flapping and v_edge > 1e-9 and oa * r_rot > 0.0:   # (subnormal |Ω|: none)
                # thrust tilt β = flap_gain·μ (capped) away from the edgewise velocity;
                # the tilted thrust's in-plane part is -|F| β v̂ whatever the thrust sign.
                kap = p.flap_gain / (oa * r_rot)
                if kap * v_edge > p.flap_max:
                    kap = p.flap_max / v_edge
                af_ = abs(f) * kap
                ffx, ffy = -af_ * hvx, -af_ * hvy
                fx += ffx
                fy += ffy
                tz += rx * ffy - ry * ffx           # force at the hub: r × F (hubs at rz = 0 ...
                tx += -rz * ffy                     # ... but keep the general terms)
                ty += rz * ffx
                # hub-spring moment k_β (e_z × δn), δn = -sgn(F) κ v_hub,xy
                kb_tilt = p.hub_stiffness * (-kap if f >= 0.0 else kap)
                tx += -kb_tilt * hvy
                ty += kb_tilt * hvx
        fz = 0.0
        if p.drag:                                   # Eq. A13, A14
            a1, a2 = p.d_v1, p.d_v2
            fx -= (a1[0] + a2[0] * abs(vx)) * vx
            fy -= (a1[1] + a2[1] * abs(vy)) * vy
            fz -= (a1[2] + a2[2] * abs(vz)) * vz
            b1, b2 = p.d_w1, p.d_w2
            tx -= (b1[0] + b2[0] * abs(wx)) * wx
            ty -= (b1[1] + b2[1] * abs(wy)) * wy
            tz -= (b1[2] + b2[2] * abs(wz)) * wz
        if p.gyroscopic:                             # Eq. A12, moved to the right-hand side
            od = omega_dot.tolist() if hasattr(omega_dot, "tolist") else list(omega_dot)
            sj = self._sj
            h = sj[0] * om[0] + sj[1] * om[1] + sj[2] * om[2] + sj[3] * om[3]
            hd = sj[0] * od[0] + sj[1] * od[1] + sj[2] * od[2] + sj[3] * od[3]
            tx -= wy * h                             # -(ω × e3) H
            ty += wx * h
            tz -= hd                                 # -e3 dH/dt
        return AeroResult(np.array(thrust), np.array(yaw), np.array(vind),
                          np.array((fx, fy, fz)), np.array((tx, ty, tz)))

    def wrench_compiled(self, omega, omega_dot, v_body, w_body, ge_ratio=None) -> AeroResult:
        """`wrench`, computed by its compiled twin (`step_kernels.aero_wrench`)."""
        res = np.empty(18)
        f8 = lambda x: np.ascontiguousarray(x, dtype=float)     # noqa: E731
        ge = np.ones(4) if ge_ratio is None else f8(ge_ratio)
        aero_wrench(f8(omega), f8(omega_dot), f8(v_body), f8(w_body), ge, self.rec, res)
        return AeroResult(res[0:4], res[4:8], res[8:12], res[12:15], res[15:18])
