"""Cascade PD with integral action: position/velocity -> thrust vector -> attitude -> torques
(the free-flight controller of the baseline, as an industry autopilot has it; geometric
attitude error after Lee et al. 2010).

Outer loop: a_des = K_p e_p + K_d e_v + K_i ∫e_p + a_ff, thrust vector f = m (a_des + g e3)
limited to a tilt cone; u1 = f · R e3 (Eq. 9's extraction). Inner loop: e_R = ½ vee(R_dᵀR −
RᵀR_d), τ = I (−k_R e_R − k_ω ω − k_i ∫e_R) + ω × I ω; allocation with β_act⁻¹ (Eq. A17).
The integrators carry what a PD cannot: the CoM offset's constant torque and the mass error;
they run only while no landing-gear switch is pressed, with clamps against wind-up.
"""
from __future__ import annotations

import math

import numpy as np

from landing_contract.airframe import GRAVITY, NOMINAL, Airframe
from landing_contract.linalg import cross3

from .allocation import allocator_for
from .base import Inputs

DEFAULTS = {
    "PD_KP_XY": 2.0,      # [1/s^2]  horizontal position stiffness (ω_n ≈ 1.4 rad/s)
    "PD_KD_XY": 2.4,      # [1/s]    ζ ≈ 0.85
    "PD_KP_Z": 4.0,
    "PD_KD_Z": 3.2,
    "PD_TILT_MAX": 0.6,   # [rad]    tilt cone of the thrust vector
    "PD_ATT_W": 18.0,     # [rad/s]  attitude loop natural frequency
    "PD_ATT_Z": 0.8,      #          attitude loop damping ratio
    "PD_YAW_W": 6.0,      # [rad/s]  yaw loop natural frequency
    "PD_ACC_MAX": 8.0,    # [m/s^2]  horizontal acceleration limit
    "PD_KI_XY": 0.6,      # [1/s^3]  position integral (mass and drag errors)
    "PD_KI_Z": 1.5,
    "PD_I_POS_MAX": 3.0,  # [m/s^2]  clamp of the position integral's acceleration
    "PD_KI_ATT": 120.0,   # [1/s^3]  attitude integral (≈ k_R / 2.7 s): CoM-offset torque
    "PD_I_ATT_MAX": 2.0,  # [N m]    clamp of the attitude integral's torque
}


def vee(M: np.ndarray) -> np.ndarray:
    return np.array([M[2, 1], M[0, 2], M[1, 0]])


def _clip(v: float, lo: float, hi: float) -> float:
    """np.clip on floats: min(max(v, lo), hi), NaN anywhere gives NaN."""
    if lo != lo or hi != hi:
        return math.nan
    v = lo if lo > v else v
    return hi if hi < v else v


class CascadePD:
    """The state and the arithmetic are Python floats (elementwise, as numpy would do them);
    the sums of products (norms, dot products, the 3x3 products) stay numpy calls: BLAS
    evaluates them with fused multiply-adds, which plain Python cannot reproduce."""

    def __init__(self, params: dict[str, float], af: Airframe = NOMINAL):
        self.p, self.af = params, af
        self._I = af.inertia
        self._I_diag = tuple(np.diag(self._I).tolist())
        self._i_pos = [0.0, 0.0, 0.0]     # ∫ e_p dt [m s]
        self._i_att = [0.0, 0.0, 0.0]     # ∫ e_R dt [rad s]
        self.integrate = False

    i_pos = property(lambda self: np.array(self._i_pos))
    i_att = property(lambda self: np.array(self._i_att))

    def thrust_vector(self, x: Inputs) -> np.ndarray:
        """Desired force in the world frame [N]."""
        return np.array(self._thrust_vector(x))

    def _thrust_vector(self, x: Inputs) -> tuple[float, float, float]:
        P, est, ref = self.p, x.est, x.ref
        (rp0, rp1, rp2), (p0, p1, p2) = ref.p.tolist(), est.p.tolist()
        (rv0, rv1, rv2), (v0, v1, v2) = ref.v.tolist(), est.v.tolist()
        ep0, ep1, ep2 = rp0 - p0, rp1 - p1, rp2 - p2
        ev0, ev1, ev2 = rv0 - v0, rv1 - v1, rv2 - v2
        kixy, kiz = P["PD_KI_XY"], P["PD_KI_Z"]
        i0, i1, i2 = self._i_pos
        if self.integrate:
            imax, dt = P["PD_I_POS_MAX"], x.dt
            lxy, lz = imax / max(kixy, 1e-9), imax / max(kiz, 1e-9)
            i0 = _clip(i0 + ep0 * dt, -lxy, lxy)
            i1 = _clip(i1 + ep1 * dt, -lxy, lxy)
            i2 = _clip(i2 + ep2 * dt, -lz, lz)
            self._i_pos = [i0, i1, i2]
        kpxy, kdxy = P["PD_KP_XY"], P["PD_KD_XY"]
        ra0, ra1, ra2 = ref.a.tolist()
        a0 = kpxy * ep0 + kdxy * ev0 + kixy * i0 + ra0
        a1 = kpxy * ep1 + kdxy * ev1 + kixy * i1 + ra1
        a2 = P["PD_KP_Z"] * ep2 + P["PD_KD_Z"] * ev2 + kiz * i2 + ra2
        ah = math.hypot(a0, a1)
        amax = P["PD_ACC_MAX"]
        if ah > amax:
            k = amax / ah
            a0 *= k
            a1 *= k
        m = self.af.mass
        f0, f1, f2 = m * (a0 + 0.0), m * (a1 + 0.0), m * (a2 + GRAVITY)
        f2 = max(f2, 0.1 * m * GRAVITY)
        fh, tmax = math.hypot(f0, f1), math.tan(P["PD_TILT_MAX"])
        if fh > f2 * tmax:
            k = f2 * tmax / fh
            f0 *= k
            f1 *= k
        return f0, f1, f2

    def attitude_torque(self, R: np.ndarray, omega: np.ndarray, R_d: np.ndarray, dt: float) -> np.ndarray:
        P = self.p
        M = (R_d.T @ R - R.T @ R_d).tolist()
        e0, e1, e2 = 0.5 * M[2][1], 0.5 * M[0][2], 0.5 * M[1][0]      # ½ vee(R_dᵀR - RᵀR_d)
        wn, z, wy = P["PD_ATT_W"], P["PD_ATT_Z"], P["PD_YAW_W"]
        kr, kry = wn * wn, wy * wy
        kw, kwy = 2 * z * wn, 2 * z * wy
        I = self._I
        ki = P["PD_KI_ATT"]
        i0, i1, i2 = self._i_att
        if self.integrate and ki > 0:
            imax = P["PD_I_ATT_MAX"]
            Ixx, Iyy, Izz = self._I_diag
            l0, l1, l2 = imax / (ki * Ixx), imax / (ki * Iyy), imax / (ki * Izz)
            i0 = _clip(i0 + e0 * dt, -l0, l0)
            i1 = _clip(i1 + e1 * dt, -l1, l1)
            i2 = _clip(i2 + e2 * dt, -l2, l2)
            self._i_att = [i0, i1, i2]
        w0, w1, w2 = omega.tolist()
        v = np.array([-kr * e0 - kw * w0 - ki * i0, -kr * e1 - kw * w1 - ki * i1,
                      -kry * e2 - kwy * w2 - ki * i2])
        return I @ v + cross3(omega, I @ omega)

    def update(self, x: Inputs) -> tuple[np.ndarray, dict]:
        sw = x.switches
        self.integrate = not (sw[0] or sw[1] or sw[2] or sw[3]) if len(sw) == 4 else not any(sw)
        f0, f1, f2 = self._thrust_vector(x)
        f = np.array((f0, f1, f2))
        R = x.est.R
        n = math.sqrt(f.dot(f))                            # np.linalg.norm(f)
        b30, b31, b32 = f0 / n, f1 / n, f2 / n
        c10, c11 = math.cos(x.ref.yaw), math.sin(x.ref.yaw)  # c1 = (cos ψ, sin ψ, 0)
        b2 = np.array((b31 * 0.0 - b32 * c11, b32 * c10 - b30 * 0.0, b30 * c11 - b31 * c10))
        b2 /= math.sqrt(b2 @ b2)
        b20, b21, b22 = b2.tolist()
        R_d = np.array([[b21 * b32 - b22 * b31, b20, b30],            # [b2 × b3, b2, b3]
                        [b22 * b30 - b20 * b32, b21, b31],
                        [b20 * b31 - b21 * b30, b22, b32]])
        u1 = float(f @ R[:, 2])
        t0, t1, t2 = self.attitude_torque(R, x.est.omega, R_d, x.dt).tolist()
        F, _, saturated = allocator_for(self.af).allocate_lists((u1, t0, t1, t2), (1, 1, 1, 1))
        return np.array(F), {"u1": u1, "tau_x": t0, "tau_y": t1, "tau_z": t2,
                             "saturated": float(saturated)}
