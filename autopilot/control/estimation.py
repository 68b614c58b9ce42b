"""Initial parameter estimation for ZMP anchoring (§2.3.5): m̂ and Î_base = diag(Îxx, Îyy, Îzz).

What §2.3.5 says, and how each sentence is read here (the paper gives no equations or numbers for
this section; every value below is our choice, a MAVLink-style parameter with its default):

* "mass adaptation is restricted to the vertical axis": a normalised-gradient law on the thrust
  axis, whose model is u1 = m a_z,imu -- the z row of the ZMP estimator's own GRF model
  F_grf = m̂ a_imu - F_rotor (§2.2.1), which must vanish in free flight:
  dm̂/dt = λ γ_m f (u1 - m̂ f)/(1 + f²) with f = a_z,imu. Using the body z axis rather than world
  z keeps lateral body drag out of the regression; the two agree in hover. R only gates it: no
  mass learning beyond EST_TILT_MAX of tilt. Ground effect during the first decimetres of the
  climb makes the real thrust exceed u1 and biases m̂ low by the same fraction (a few %).
* "a zero-leakage barrier ... disabled while m̂ remains within a predefined safe envelope.
  Boundary violations trigger an exponential penalty": a leakage -σ(m̂)(m̂ - m_base) with
  σ = 0 for |m̂ - m_base| <= Δ and σ = σ_b (exp(k_b (|m̂ - m_base| - Δ)/m_base) - 1) beyond
  (continuous at the envelope edge). Δ = EST_M_ENV · m_base.
* "subsequently processed via a 20 Hz EMA": y <- y + α (m̂ - y), α = 1 - exp(-2π 20 Hz dt),
  i.e. a one-pole smoother with a 20 Hz corner; `mass` is its output.
* "an EKF estimates the roll and pitch rotational inertias": two 3-state EKFs, state
  (ω_i, 1/I_i, b_i), model dω_i/dt = (1/I_i)(τ_i + b_i u1 - (I_k - I_j) ω_j ω_k) (Euler's
  equations with the nominal diagonal inertia of Eq. A8-A9; the cross term uses the gyro and the
  current estimates), measurement the gyro. The inverse inertia makes the model linear in the
  parameter. b_i is the lever arm by which the collective thrust u1 acts about the true CoM:
  the controller's allocation assumes the symmetric origin (β_nom, Eq. A17) while the plant's
  thrust acts about the shifted CoM (β_true, Eq. A16: τ = l ΔF - c × u1 e3, so b_x = -c_y,
  b_y = c_x). With the CoM offsets of §3.1.1 (up to 0.12 m) that torque is up to ~1 N m at
  hover thrust, as large as the commands. Without it (the first, 2-state version) the EKF had to
  explain it with 1/I: at lift-off, while the commanded torque still opposed the offset's, Î
  went to its +50 % envelope within 10 ms in every real flight and raised the attitude loop gain
  by 1.5x. With b_i, 1/I is learnt from what varies independently of u1. b_i is a nuisance
  state: it keeps learning after the fade, only 1/I is faded and locked.
* Learning needs the command to be what acts. Three gates, all ours: it starts EST_T_ON after
  the first airborne cycle (the rotors start from rest at arming and the ESC's A24 slew limit
  takes ~0.1 s to bring them to the commanded speed: during that spin-up the commanded thrust is
  up to twice the real one); it pauses while the allocation saturates (the commanded wrench is
  then not the one requested, and the rotors are slewing); and it pauses above EST_V_MAX of
  speed, because the rotor model both estimates rest on (Eq. 2, F = k_b Ω²) holds in hover only:
  with the plant's BEMT inflow (App. B.2) the 1.5 m/s take-off climb gives 80-85 % of the
  commanded thrust, which read as a 20 % heavier vehicle in the first real flights.
* "Izz is scaled relative to the active mass ratio": Îzz = Izz,nom m̂/m_base.
* "A sigmoid function fades learning rates to zero shortly after takeoff ... locking the
  parameters": λ(t) = 1/(1 + exp((t - t_takeoff - T_w)/τ_f)) multiplies γ_m and the parameter
  rows of the Kalman gain; t_takeoff is the first cycle with airborne = True. Below EST_LOCK_GAIN,
  or as soon as `landing` is set, the estimates are locked until `reset()`.

The torque and thrust commands are delayed by EST_ACT_DLY before they meet the measurements: the
ESC transport delay (2 ms, Table 1), the ESC's 70 Hz Butterworth (√2/(2π·70 Hz) ≈ 3.2 ms of group
delay) and the IMU transport delay (2 ms) add up to ≈ 7 ms. Pass the commands in force when the
measurements were taken (the previous cycle's output).
"""
from __future__ import annotations

import math
import struct
from collections import deque

import numpy as np

from landing_contract.airframe import Airframe
from landing_contract.linalg import quat_to_matrix

from .jit import VEC, helper, kernel, types

__all__ = ["ParameterEstimator", "ParameterEstimatorReference", "StateFilter", "complementary_step",
           "learning_fade"]


def learning_fade(t_since_takeoff: float, window: float, tau: float) -> float:
    """Sigmoid learning fade λ ∈ (0, 1) (§2.3.5): ≈ 1 at takeoff, 1/2 at `window`, -> 0 after."""
    z = (t_since_takeoff - window) / tau
    if z > 700.0:
        return 0.0
    return 1.0 / (1.0 + math.exp(z))


class ParameterEstimatorReference:
    """Vertical-axis mass adaptation and an inertia EKF over the takeoff window (§2.3.5); the
    readable version of `ParameterEstimator`'s kernel `_estimator_cycle`, which computes the
    same."""

    #: parameter name (<= 16 chars) -> default. None of these are given by the paper.
    defaults: dict[str, float] = {
        "EST_WIN": 4.0,          # T_w: learning window after takeoff, sigmoid midpoint [s]
        "EST_FADE_TAU": 0.4,     # τ_f: sigmoid width [s] (λ(takeoff) = 1/(1+e^-10))
        "EST_LOCK_GAIN": 1e-3,   # λ below which the estimates lock
        "EST_M_GAMMA": 3.0,      # γ_m: mass adaptation rate [1/s]
        "EST_M_ENV": 0.25,       # Δ/m_base: zero-leakage envelope half width
        "EST_M_BAR_S": 1.0,      # σ_b: barrier leakage scale [1/s]
        "EST_M_BAR_K": 50.0,     # k_b: barrier exponent per unit m_base beyond the envelope
        "EST_M_EMA_HZ": 20.0,    # EMA corner frequency [Hz]
        "EST_TILT_MAX": 1.0472,  # no mass learning beyond this tilt [rad]
        "EST_ACT_DLY": 0.007,    # command-to-measurement delay [s]
        "EST_GYR_SIG": 0.015,    # gyro noise σ [rad/s] (Table 1)
        "EST_W_PSD": 0.01,       # process noise PSD on ω (unmodelled torque) [rad²/s³]
        "EST_I_SIG0": 0.15,      # prior σ of 1/I, relative
        "EST_I_PSD": 1e-4,       # random-walk PSD of 1/I, relative² per second
        "EST_I_ENV": 0.5,        # Î confined to (1 ± EST_I_ENV) I_nom
        "EST_B_SIG0": 0.05,      # prior σ of the thrust lever arm b (CoM offset) [m]
        "EST_B_PSD": 0.0,        # random-walk PSD of b [m²/s] (0: a constant of the flight)
        "EST_T_ON": 0.3,         # learning starts this long after the first airborne cycle [s]
        "EST_V_MAX": 0.3,        # no learning above this speed (rotor model = hover) [m/s]
    }

    def __init__(self, af: Airframe, params: dict[str, float] | None = None):
        """`params` may be a whole controller parameter dict: keys not starting with "EST_" are
        ignored; an unknown "EST_" key is an error."""
        self.af = af
        self.params = dict(self.defaults)
        if params:
            bad = sorted(k for k in params if k.startswith("EST_") and k not in self.defaults)
            if bad:
                raise KeyError(f"unknown estimator parameter(s) {bad}; "
                               f"known: {sorted(self.defaults)}")
            self.params.update({k: float(v) for k, v in params.items() if k in self.defaults})
        self.reset()

    def reset(self) -> None:
        """Back to the nominal airframe, learning re-armed for the next takeoff."""
        af = self.af
        self.m_base = af.mass
        self._m = af.mass                       # raw m̂
        self._m_ema = af.mass
        self._a = [1.0 / af.ixx, 1.0 / af.iyy]  # EKF parameters 1/Ixx, 1/Iyy
        self._a_nom = [1.0 / af.ixx, 1.0 / af.iyy]
        self._w = [0.0, 0.0]                    # EKF rate states ω_x, ω_y
        self._b = [0.0, 0.0]                    # EKF thrust lever arms b_x = -c_y, b_y = c_x [m]
        self._P = [None, None]                  # per axis covariance of (ω, 1/I, b): its upper
                                                # triangle (p00, p01, p02, p11, p12, p22)
        self._ekf_live = False
        self._t0: float | None = None
        self._lam = 0.0
        self._locked = False
        self._delay: deque | None = None
        self._delay_key = None
        self._inertia = np.diag([af.ixx, af.iyy, af.izz])
        self._inertia_ro = self._inertia.view()
        self._inertia_ro.flags.writeable = False
        self.inertia_diag = (float(af.ixx), float(af.iyy), float(af.izz))  # the same, as floats

    # -- read-outs -----------------------------------------------------------------------------
    @property
    def mass(self) -> float:
        """m̂ after the 20 Hz EMA [kg]."""
        return self._m_ema

    @property
    def mass_raw(self) -> float:
        return self._m

    @property
    def inertia(self) -> np.ndarray:
        """Î_base = diag(Îxx, Îyy, Izz,nom m̂/m_base) [kg m²], read-only view."""
        return self._inertia_ro

    @property
    def learning_gain(self) -> float:
        """λ: 0 before takeoff and once locked, the sigmoid fade in between."""
        return self._lam

    @property
    def locked(self) -> bool:
        return self._locked

    def lock(self) -> None:
        """Freeze the estimates (landing, §2.3.5) until `reset()`."""
        self._locked = True
        self._lam = 0.0

    # -- the update ----------------------------------------------------------------------------
    def _delayed(self, dt: float, u1: float, tau) -> tuple[float, float, float, float]:
        key = (dt, self.params["EST_ACT_DLY"])  # params may be changed in place (PARAM_SET)
        if self._delay is None or self._delay_key != key:
            n = max(0, int(round(key[1] / dt)))
            self._delay = deque(self._delay or (), maxlen=n + 1)
            self._delay_key = key
        sample = (u1, float(tau[0]), float(tau[1]), float(tau[2]))
        d = self._delay
        if not d:
            d.extend([sample] * d.maxlen)
        d.append(sample)
        return d[0]

    def update(self, t: float, dt: float, thrust_cmd_total: float, torque_cmd, specific_force_b,
               gyro_b, R, airborne: bool, landing: bool, saturated: bool = False,
               speed: float = 0.0) -> None:
        """One cycle: thrust u1 [N] and torque [N m] commands in force, IMU specific force
        [m/s²] and gyro [rad/s] in FLU, attitude R body -> world, phase flags; `saturated`:
        the allocation could not give the demanded wrench, `speed`: ‖v‖ [m/s] (learning pauses
        while saturated or faster than EST_V_MAX, see above)."""
        if self._locked:
            return
        if landing:
            self.lock()
            return
        p = self.params
        u1, tx, ty, _ = self._delayed(dt, float(thrust_cmd_total), torque_cmd)
        if self._t0 is None:
            if not airborne:
                return
            self._t0 = t
        lam = learning_fade(t - self._t0, p["EST_WIN"], p["EST_FADE_TAU"])
        if lam < p["EST_LOCK_GAIN"]:
            self.lock()
            return
        self._lam = lam
        if not airborne:                        # bounce / ground contact: contact forces and
            self._ekf_live = False              # torques are not in the model, pause
            return
        wx, wy, wz = float(gyro_b[0]), float(gyro_b[1]), float(gyro_b[2])
        learn = (t - self._t0 >= p["EST_T_ON"]) and not saturated and speed <= p["EST_V_MAX"]

        # Mass: normalised gradient on u1 = m a_z,imu with the zero-leakage barrier (§2.3.5).
        if learn and float(R[2][2]) >= math.cos(p["EST_TILT_MAX"]):
            f = float(specific_force_b[2])
            m, mb = self._m, self.m_base
            g = lam * p["EST_M_GAMMA"] / (1.0 + f * f)
            excess = abs(m - mb) - p["EST_M_ENV"] * mb
            sig = (0.0 if excess <= 0.0       # zero leakage inside the envelope
                   else p["EST_M_BAR_S"] * math.expm1(p["EST_M_BAR_K"] * excess / mb))
            a = -(g * f * f + sig)              # dm/dt = a m + b, exact over dt (ETD1)
            b = g * f * u1 + sig * mb
            if a < 0.0:
                e = math.exp(a * dt)
                m = e * m + (e - 1.0) / a * b
            else:
                m = m + dt * b
            self._m = m
            self._m_ema += -math.expm1(-2.0 * math.pi * p["EST_M_EMA_HZ"] * dt) * (m - self._m_ema)

        # Inertia: one EKF per axis, state (ω_i, 1/I_i), Euler's equations, gyro measurement.
        ixx, iyy = 1.0 / self._a[0], 1.0 / self._a[1]
        izz = self.af.izz * self._m_ema / self.m_base
        rg = p["EST_GYR_SIG"] ** 2
        if not self._ekf_live:
            s0, sb = p["EST_I_SIG0"], p["EST_B_SIG0"]
            self._w = [wx, wy]
            self._P = [(rg, 0.0, 0.0, (s0 * self._a_nom[i]) ** 2, 0.0, sb * sb) for i in range(2)]
            self._ekf_live = True
        else:
            qw = p["EST_W_PSD"] * dt
            qb = p["EST_B_PSD"] * dt
            qi = p["EST_I_PSD"]
            env = p["EST_I_ENV"]
            g = lam if learn else 0.0
            gb = 1.0 if learn else 0.0
            tau_eff = (tx - (izz - iyy) * wy * wz,  # I_xx dω_x/dt = τ_x + b_x u1 - (I_zz - I_yy) ω_y ω_z
                       ty - (ixx - izz) * wz * wx)  # I_yy dω_y/dt = τ_y + b_y u1 - (I_xx - I_zz) ω_z ω_x
            meas = (wx, wy)
            for i in range(2):
                a_nom = self._a_nom[i]
                ai, wi, bi = self._a[i], self._w[i], self._b[i]
                j = dt * (tau_eff[i] + bi * u1)  # ∂ω+/∂(1/I)
                k = dt * ai * u1                 # ∂ω+/∂b
                w_pred = wi + ai * j
                p00, p01, p02, p11, p12, p22 = self._P[i]
                # P <- F P Fᵀ + Q with F = [[1, j, k], [0, 1, 0], [0, 0, 1]]
                r00 = p00 + j * p01 + k * p02
                p01 = p01 + j * p11 + k * p12
                p02 = p02 + j * p12 + k * p22
                p00 = r00 + j * p01 + k * p02 + qw
                p11 = p11 + qi * a_nom * a_nom * dt
                p22 = p22 + qb
                s = p00 + rg
                k0 = p00 / s
                k1 = g * p01 / s                # learning fade (and gates) on the 1/I row
                k2 = gb * p02 / s
                innov = meas[i] - w_pred
                self._w[i] = w_pred + k0 * innov
                ai = ai + k1 * innov
                lo, hi = a_nom / (1.0 + env), a_nom / (1.0 - env)
                ai = lo if ai < lo else ai      # min(max(ai, lo), hi)
                ai = hi if ai > hi else ai
                self._a[i] = ai
                self._b[i] = bi + k2 * innov
                # Joseph form P+ = (I - K H) P (I - K H)ᵀ + K R Kᵀ, H = [1, 0, 0]: valid for the
                # faded and gated gains too. A = (I - KH)P; only the upper triangle is kept.
                a00, a01, a02 = p00 - k0 * p00, p01 - k0 * p01, p02 - k0 * p02
                a10, a11, a12 = p01 - k1 * p00, p11 - k1 * p01, p12 - k1 * p02
                a20, a22 = p02 - k2 * p00, p22 - k2 * p02
                self._P[i] = (a00 - a00 * k0 + k0 * k0 * rg, a01 - a00 * k1 + k0 * k1 * rg,
                              a02 - a00 * k2 + k0 * k2 * rg, a11 - a10 * k1 + k1 * k1 * rg,
                              a12 - a10 * k2 + k1 * k2 * rg, a22 - a20 * k2 + k2 * k2 * rg)
        I = self._inertia
        ixx, iyy = 1.0 / self._a[0], 1.0 / self._a[1]
        I[0, 0], I[1, 1], I[2, 2] = ixx, iyy, izz
        self.inertia_diag = (ixx, iyy, izz)


#: the filtered state `StateFilter.est` (its kernel's st): p̂, v̂ (world), q̂, R̂ row by row, η̂ =
#: Z-Y-X Euler angles of R̂ (`outer.euler_zyx`), ω (the gyro); the outer loop's and the MRAC's
#: kernels read it (`outer._E_*`, `mrac._E_*`, checked in tests/unit/test_mrac.py)
(E_P, E_V, E_Q, E_R, E_ETA, E_OMEGA, N_EST) = (0, 3, 6, 10, 19, 22, 25)
_NO_EST = np.zeros(N_EST)                   # (`ParameterEstimator.update` reads no `est`)


# -- the compiled estimator cycle -------------------------------------------------------------
# `_prm` (ParameterEstimator.configure): the EST_* parameters in `defaults` order, then m_base,
# Izz,nom, 1/Ixx,nom, 1/Iyy,nom
_EST_KEYS = tuple(ParameterEstimatorReference.defaults)
(_P_WIN, _P_FADE_TAU, _P_LOCK_GAIN, _P_M_GAMMA, _P_M_ENV, _P_M_BAR_S, _P_M_BAR_K, _P_M_EMA_HZ,
 _P_TILT_MAX, _P_ACT_DLY, _P_GYR_SIG, _P_W_PSD, _P_I_SIG0, _P_I_PSD, _P_I_ENV, _P_B_SIG0, _P_B_PSD,
 _P_T_ON, _P_V_MAX, _P_M_BASE, _P_IZZ, _P_A_NOM, _N_PRM_E) = range(23)
_N_PRM_E += 1                                       # (_P_A_NOM has two entries)
assert _EST_KEYS[_P_V_MAX] == "EST_V_MAX" and len(_EST_KEYS) == _P_M_BASE
# `_st`: flags and estimates, the two EKFs' (ω, 1/I, b) and covariance triangles, then the
# command delay line (its length, capacity and entries, oldest first, 4 floats each)
(_S_LOCKED, _S_HAVE_T0, _S_T0, _S_LAM, _S_M, _S_M_EMA, _S_EKF_LIVE, _S_A, _S_W, _S_B, _S_P,
 _S_NEW_I, _S_DLY_KEY_DT, _S_DLY_KEY_D, _S_DLY_N, _S_DLY_LEN, _S_DLY) = (
    0, 1, 2, 3, 4, 5, 6, 7, 9, 11, 13, 25, 26, 27, 28, 29, 30)
_DLY_CAP = 1024                                     # entries: EST_ACT_DLY up to ~1 s at 1 kHz
_N_ST_E = _S_DLY + 4 * _DLY_CAP
# `inp`: t, dt, u1, τ (3), specific force (3), gyro (3), R_zz, airborne, landing, saturated, ‖v‖
(_I_T, _I_DT, _I_U1, _I_TAU, _I_F, _I_G, _I_RZZ, _I_AIR, _I_LAND, _I_SAT, _I_SPEED, _I_FROM_EST,
 _N_IN_E) = (0, 1, 2, 3, 6, 9, 12, 13, 14, 15, 16, 17, 18)
# (_I_FROM_EST set: R_zz and ‖v‖ from the filter's `est` instead, slots `E_*`)
_IN_E = struct.Struct(f"<{_N_IN_E}d")


@helper
def _delayed(st, dt, u1, tx, ty, tz, dly):
    """`ParameterEstimatorReference._delayed`: the command EST_ACT_DLY ago (a deque of
    round(dly/dt) + 1 entries, rebuilt keeping its newest when dt or the delay change)."""
    if st[_S_DLY_N] < 0.0 or st[_S_DLY_KEY_DT] != dt or st[_S_DLY_KEY_D] != dly:
        n = int(np.rint(dly / dt))
        n = 0 if n < 0 else n
        m = n + 1 if n + 1 <= _DLY_CAP else _DLY_CAP
        ln = int(st[_S_DLY_LEN])
        if ln > m:                                      # deque(old, maxlen=m): the newest m
            k = ln - m
            for j in range(4 * m):
                st[_S_DLY + j] = st[_S_DLY + 4 * k + j]
            ln = m
        st[_S_DLY_N], st[_S_DLY_LEN] = m, ln
        st[_S_DLY_KEY_DT], st[_S_DLY_KEY_D] = dt, dly
    m, ln = int(st[_S_DLY_N]), int(st[_S_DLY_LEN])
    if ln == 0:                                         # fill with the first sample
        for k in range(m):
            b = _S_DLY + 4 * k
            st[b], st[b + 1], st[b + 2], st[b + 3] = u1, tx, ty, tz
        ln = m
    if ln == m:                                         # append: the oldest drops out
        for j in range(4 * (m - 1)):
            st[_S_DLY + j] = st[_S_DLY + 4 + j]
        ln = m - 1
    b = _S_DLY + 4 * ln
    st[b], st[b + 1], st[b + 2], st[b + 3] = u1, tx, ty, tz
    st[_S_DLY_LEN] = ln + 1
    return st[_S_DLY], st[_S_DLY + 1], st[_S_DLY + 2]


@kernel(types.void(VEC, VEC, VEC, VEC))
def _estimator_cycle(inp, est, prm, st):
    """One cycle of `ParameterEstimatorReference.update` (§2.3.5) on flat arrays (slots above;
    R_zz and ‖v‖ from `inp`, or with _I_FROM_EST from the state filter's `est`)."""
    if st[_S_LOCKED] >= 0.5:
        return
    if inp[_I_LAND] >= 0.5:
        st[_S_LOCKED], st[_S_LAM] = 1.0, 0.0
        return
    t, dt = inp[_I_T], inp[_I_DT]
    airborne = inp[_I_AIR] >= 0.5
    u1, tx, ty = _delayed(st, dt, inp[_I_U1], inp[_I_TAU], inp[_I_TAU + 1], inp[_I_TAU + 2],
                          prm[_P_ACT_DLY])
    if st[_S_HAVE_T0] < 0.5:
        if not airborne:
            return
        st[_S_HAVE_T0], st[_S_T0] = 1.0, t
    z = (t - st[_S_T0] - prm[_P_WIN]) / prm[_P_FADE_TAU]          # `learning_fade`
    lam = 0.0 if z > 700.0 else 1.0 / (1.0 + math.exp(z))
    if lam < prm[_P_LOCK_GAIN]:
        st[_S_LOCKED], st[_S_LAM] = 1.0, 0.0
        return
    st[_S_LAM] = lam
    if not airborne:                                    # bounce / ground contact: pause
        st[_S_EKF_LIVE] = 0.0
        return
    wx, wy, wz = inp[_I_G], inp[_I_G + 1], inp[_I_G + 2]
    if inp[_I_FROM_EST] >= 0.5:
        rzz = est[E_R + 8]
        v0, v1, v2 = est[E_V], est[E_V + 1], est[E_V + 2]
        speed = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
    else:
        rzz, speed = inp[_I_RZZ], inp[_I_SPEED]
    learn = ((t - st[_S_T0] >= prm[_P_T_ON]) and not inp[_I_SAT] >= 0.5
             and speed <= prm[_P_V_MAX])
    mb = prm[_P_M_BASE]

    # Mass: normalised gradient on u1 = m a_z,imu with the zero-leakage barrier.
    if learn and rzz >= math.cos(prm[_P_TILT_MAX]):
        f = inp[_I_F + 2]
        m = st[_S_M]
        g = lam * prm[_P_M_GAMMA] / (1.0 + f * f)
        excess = abs(m - mb) - prm[_P_M_ENV] * mb
        sig = 0.0 if excess <= 0.0 else prm[_P_M_BAR_S] * math.expm1(prm[_P_M_BAR_K] * excess / mb)
        a = -(g * f * f + sig)                          # dm/dt = a m + b, exact over dt (ETD1)
        b = g * f * u1 + sig * mb
        if a < 0.0:
            e = math.exp(a * dt)
            m = e * m + (e - 1.0) / a * b
        else:
            m = m + dt * b
        st[_S_M] = m
        st[_S_M_EMA] += -math.expm1(-2.0 * math.pi * prm[_P_M_EMA_HZ] * dt) * (m - st[_S_M_EMA])

    # Inertia: one EKF per axis, state (ω_i, 1/I_i, b_i), Euler's equations, gyro measurement.
    ixx, iyy = 1.0 / st[_S_A], 1.0 / st[_S_A + 1]
    izz = prm[_P_IZZ] * st[_S_M_EMA] / mb
    rg = prm[_P_GYR_SIG] ** 2
    if st[_S_EKF_LIVE] < 0.5:
        s0, sb = prm[_P_I_SIG0], prm[_P_B_SIG0]
        st[_S_W], st[_S_W + 1] = wx, wy
        for i in range(2):
            b6 = _S_P + 6 * i
            st[b6], st[b6 + 1], st[b6 + 2] = rg, 0.0, 0.0
            st[b6 + 3], st[b6 + 4], st[b6 + 5] = (s0 * prm[_P_A_NOM + i]) ** 2, 0.0, sb * sb
        st[_S_EKF_LIVE] = 1.0
    else:
        qw = prm[_P_W_PSD] * dt
        qb = prm[_P_B_PSD] * dt
        qi = prm[_P_I_PSD]
        env = prm[_P_I_ENV]
        g = lam if learn else 0.0
        gb = 1.0 if learn else 0.0
        for i in range(2):
            if i == 0:
                tau_eff, meas = tx - (izz - iyy) * wy * wz, wx
            else:
                tau_eff, meas = ty - (ixx - izz) * wz * wx, wy
            a_nom = prm[_P_A_NOM + i]
            ai, wi, bi = st[_S_A + i], st[_S_W + i], st[_S_B + i]
            j = dt * (tau_eff + bi * u1)
            k = dt * ai * u1
            w_pred = wi + ai * j
            b6 = _S_P + 6 * i
            p00, p01, p02, p11, p12, p22 = st[b6], st[b6 + 1], st[b6 + 2], st[b6 + 3], st[b6 + 4], st[b6 + 5]
            r00 = p00 + j * p01 + k * p02
            p01 = p01 + j * p11 + k * p12
            p02 = p02 + j * p12 + k * p22
            p00 = r00 + j * p01 + k * p02 + qw
            p11 = p11 + qi * a_nom * a_nom * dt
            p22 = p22 + qb
            s = p00 + rg
            k0 = p00 / s
            k1 = g * p01 / s
            k2 = gb * p02 / s
            innov = meas - w_pred
            st[_S_W + i] = w_pred + k0 * innov
            ai = ai + k1 * innov
            lo, hi = a_nom / (1.0 + env), a_nom / (1.0 - env)
            ai = lo if ai < lo else ai
            ai = hi if ai > hi else ai
            st[_S_A + i] = ai
            st[_S_B + i] = bi + k2 * innov
            a00, a01, a02 = p00 - k0 * p00, p01 - k0 * p01, p02 - k0 * p02
            a10, a11, a12 = p01 - k1 * p00, p11 - k1 * p01, p12 - k1 * p02
            a20, a22 = p02 - k2 * p00, p22 - k2 * p02
            st[b6] = a00 - a00 * k0 + k0 * k0 * rg
            st[b6 + 1] = a01 - a00 * k1 + k0 * k1 * rg
            st[b6 + 2] = a02 - a00 * k2 + k0 * k2 * rg
            st[b6 + 3] = a11 - a10 * k1 + k1 * k1 * rg
            st[b6 + 4] = a12 - a10 * k2 + k1 * k2 * rg
            st[b6 + 5] = a22 - a20 * k2 + k2 * k2 * rg
    st[_S_NEW_I] = 1.0                                  # Î from the EKF's 1/I (see `_sync`)


class ParameterEstimator(ParameterEstimatorReference):
    """`ParameterEstimatorReference` on the compiled cycle `_estimator_cycle`: the same
    parameters, read-outs and results. Call `configure()` after changing `params` in place."""

    def __init__(self, af: Airframe, params: dict[str, float] | None = None):
        self._inp = np.zeros(_N_IN_E)
        self._prm = np.zeros(_N_PRM_E)
        self._st = np.zeros(_N_ST_E)
        super().__init__(af, params)

    def configure(self, params: dict[str, float] | None = None) -> None:
        if params:
            self.params.update({k: float(v) for k, v in params.items() if k in self.defaults})
        prm, af, p = self._prm, self.af, self.params
        prm[:_P_M_BASE] = [p[k] for k in _EST_KEYS]
        prm[_P_M_BASE], prm[_P_IZZ] = af.mass, af.izz
        prm[_P_A_NOM], prm[_P_A_NOM + 1] = 1.0 / af.ixx, 1.0 / af.iyy

    def reset(self) -> None:
        super().reset()
        self.configure()
        st, af = self._st, self.af
        st[:_S_DLY] = 0.0
        st[_S_M] = st[_S_M_EMA] = af.mass
        st[_S_A], st[_S_A + 1] = 1.0 / af.ixx, 1.0 / af.iyy
        st[_S_DLY_N] = -1.0                             # no delay line yet
        self._sync()

    def _sync(self) -> None:
        """The read-outs from the kernel's state."""
        locked, _, _, lam, m, m_ema, _, a0, a1, _, _, _, _, *_ = self._st[:_S_DLY_KEY_DT].tolist()
        self._locked, self._lam, self._m, self._m_ema = locked >= 0.5, lam, m, m_ema
        if self._st[_S_NEW_I] >= 0.5:                   # (until the EKF ran: the nominal Î)
            self._st[_S_NEW_I] = 0.0
            ixx, iyy = 1.0 / a0, 1.0 / a1
            izz = self.af.izz * m_ema / self.m_base
            I = self._inertia
            I[0, 0], I[1, 1], I[2, 2] = ixx, iyy, izz
            self.inertia_diag = (ixx, iyy, izz)

    @property
    def _b(self) -> list:
        """The EKFs' thrust lever arms (b_x, b_y) [m]."""
        return self._st[_S_B:_S_B + 2].tolist()

    @_b.setter
    def _b(self, value) -> None:                        # (the reference's reset writes it)
        pass

    def lock(self) -> None:
        super().lock()
        self._st[_S_LOCKED], self._st[_S_LAM] = 1.0, 0.0

    def update(self, t: float, dt: float, thrust_cmd_total: float, torque_cmd, specific_force_b,
               gyro_b, R, airborne: bool, landing: bool, saturated: bool = False,
               speed: float = 0.0) -> None:
        """`ParameterEstimatorReference.update` through the kernel."""
        if self._locked:
            return
        inp = self._inp
        _IN_E.pack_into(inp, 0, t, dt, thrust_cmd_total, *torque_cmd, *specific_force_b, *gyro_b,
                        R[2][2], airborne, landing, saturated, speed, False)
        _estimator_cycle(inp, _NO_EST, self._prm, self._st)
        self._sync()

    def cycle(self, t: float, dt: float, thrust_cmd_total: float, torque_cmd, specific_force_b,
              gyro_b, airborne: bool, landing: bool, saturated: bool, est: np.ndarray) -> None:
        """`update` with R_zz and ‖v‖ read from the state filter's `est` (the 1 kHz path)."""
        if self._locked:
            return
        _IN_E.pack_into(self._inp, 0, t, dt, thrust_cmd_total, *torque_cmd, *specific_force_b,
                        *gyro_b, 0.0, airborne, landing, saturated, 0.0, True)
        _estimator_cycle(self._inp, est, self._prm, self._st)
        self._sync()


class StateFilter:
    """IMU-aided smoothing of the estimator stream before the controller sees it (ours).

    Why. Table 1 gives the estimator outputs as white noise per 1 ms sample (0.02 m, 0.05 m/s,
    0.005 rad, 0.15 rad/s), and §3.1.1 says the paper's EKF states are "then route[d] through a
    discrete low-pass filter" before the controller (the stack's vehicle filters only the IMU).
    The paper's own gains cannot take that noise unfiltered: the inner loop's z row (Eq. 11-13,
    15) is ~85 (ė_z + 7.9 e_z) m/s² per unit error, so 0.02 m of position noise alone is ±13 N of
    u1 noise on a 10 N hover (the rotors saturate every few ms); the roll/pitch rows put
    ~0.15 N m of torque noise on the rates. A plain low-pass strong enough would add tens of
    milliseconds of lag inside loops that cross over near 80 rad/s, so instead the filter is
    complementary: the IMU (which the controller already has, §2.2.1, and which is 10x quieter on
    the rates) carries the high frequencies and the estimator the low ones. This is what any
    flight controller does with its EKF outputs; the controller itself is unchanged.

    * Position and velocity, per world axis: a steady-state Kalman filter on (p, v) driven by the
      accelerometer, a = R̂ f_imu - g e3, corrected by the estimator's p and v. Its gains come from
      the discrete Riccati equation with the Table 1 noise figures (SF_SIG_A on the driving
      acceleration, SF_SIG_P, SF_SIG_V on the measurements): σ ≈ 1 mm and 4 mm/s after it.
    * Attitude: q̂ <- q̂ ⊗ exp(½ ω_gyro dt), then pulled towards the estimator's q by the
      steady-state gain of the same construction (gyro noise SF_SIG_G as the random walk, SF_SIG_Q
      as the measurement): ~3 rad/s of bandwidth, σ ≈ 0.3 mrad.
    * Body rates: the gyroscope (0.015 rad/s white, low-passed at 100 Hz in the IMU) instead of the
      estimator's 0.15 rad/s.
    The IMU is ~1.6 ms later than the estimator (its low-pass); the gyro bias walk (Table 1 does
    not size it) is far below what the 3 rad/s correction removes. SF_ON = 0 passes the estimate
    through unchanged.
    """

    defaults: dict[str, float] = {
        "SF_ON": 1.0,            # 1: filter, 0: pass the estimator stream through
        "SF_SIG_P": 0.02,        # estimator position noise σ [m] (Table 1)
        "SF_SIG_V": 0.05,        # estimator velocity noise σ [m/s] (Table 1)
        "SF_SIG_Q": 0.005,       # estimator attitude noise σ [rad] (Table 1)
        "SF_SIG_A": 0.40,        # accelerometer noise σ [m/s²] (Table 1)
        "SF_SIG_G": 0.015,       # gyroscope noise σ [rad/s] (Table 1)
    }

    def __init__(self, params: dict[str, float] | None = None, dt: float = 1e-3, g: float = 9.81):
        self.params = dict(self.defaults)
        if params:
            self.params.update({k: float(v) for k, v in params.items() if k in self.defaults})
        self.dt, self.g = float(dt), float(g)
        self._key = None
        self.configure()
        self.reset()

    def configure(self, params: dict[str, float] | None = None) -> None:
        if params:
            self.params.update({k: float(v) for k, v in params.items() if k in self.defaults})
        p, dt = self.params, self.dt
        key = (p["SF_SIG_P"], p["SF_SIG_V"], p["SF_SIG_Q"], p["SF_SIG_A"], p["SF_SIG_G"], dt)
        if key == self._key:
            return
        self._key = key
        from scipy.linalg import solve_discrete_are
        F = np.array([[1.0, dt], [0.0, 1.0]])
        G = np.array([[0.5 * dt * dt], [dt]])
        Q = G @ G.T * p["SF_SIG_A"] ** 2
        R = np.diag([p["SF_SIG_P"] ** 2, p["SF_SIG_V"] ** 2])
        P = solve_discrete_are(F.T, np.eye(2), Q, R)              # a priori covariance
        K = P @ np.linalg.inv(P + R)
        self._K = [float(K[0, 0]), float(K[0, 1]), float(K[1, 0]), float(K[1, 1])]
        q = (p["SF_SIG_G"] * dt) ** 2
        r = p["SF_SIG_Q"] ** 2
        pm = 0.5 * (q + math.sqrt(q * q + 4.0 * q * r))          # scalar random walk + noise
        self._k_att = pm / (pm + r)
        self._prm = np.array([*self._K, self._k_att, self.g])     # `_complementary_step`'s

    def reset(self) -> None:
        self._live = False
        self._meas = np.zeros(_MEAS.size // 8)
        self._st = self.est = np.zeros(N_EST)                 # p̂, v̂, q̂ of `_complementary_step`, then R̂
        self._out = ([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0],
                     [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], [0.0, 0.0, 0.0])

    # the last output (p, v, q, R, ω), as arrays
    def _last(self, k: int):
        o = self._out
        if o is None:                           # after `cycle`: from `est`
            e = self.est.tolist()
            o = self._out = (e[E_P:E_P + 3], e[E_V:E_V + 3], e[E_Q:E_Q + 4],
                             [e[E_R:E_R + 3], e[E_R + 3:E_R + 6], e[E_R + 6:E_R + 9]],
                             e[E_OMEGA:E_OMEGA + 3])
        return np.array(o[k], dtype=float)

    p = property(lambda self: self._last(0))
    v = property(lambda self: self._last(1))
    q = property(lambda self: self._last(2))
    R = property(lambda self: self._last(3))
    omega = property(lambda self: self._last(4))

    def update(self, p_meas, v_meas, q_meas, omega_meas, specific_force, gyro, dt: float):
        """One cycle -> (p, v, R, ω) as numpy arrays (world z-up; R body -> world; ω FLU)."""
        if self.params["SF_ON"] < 0.5:
            qw, qx, qy, qz = (float(c) for c in q_meas)
            p, v = np.asarray(p_meas, float), np.asarray(v_meas, float)
            q, omega = np.asarray(q_meas, float), np.asarray(omega_meas, float)
            R = np.array(_quat_R(qw, qx, qy, qz))
            self._out = (p.tolist(), v.tolist(), q.tolist(), R.tolist(), omega.tolist())
            return p, v, R, omega
        f = [[float(c) for c in a] for a in (p_meas, v_meas, q_meas, omega_meas, specific_force, gyro)]
        p, v, R, omega = self.update_lists(*f, dt)
        return np.array(p), np.array(v), np.array(R), np.array(omega)

    def cycle(self, p_meas: list, v_meas: list, q_meas: list, omega_meas: list,
              specific_force: list, gyro: list, dt: float) -> None:
        """`update_lists` without building its lists: the 1 kHz path, whose kernels read `est`."""
        if self.params["SF_ON"] < 0.5 or not self._live or abs(dt - self.dt) > 0.05 * self.dt:
            self.update_lists(p_meas, v_meas, q_meas, omega_meas, specific_force, gyro, dt)
            return
        _MEAS.pack_into(self._meas, 0, *p_meas, *v_meas, *q_meas, *gyro, *specific_force, self.dt)
        _complementary_step(self._meas, self._st, self._prm)
        self._out = None                        # (the properties read `est` then)

    def update_lists(self, p_meas: list, v_meas: list, q_meas: list, omega_meas: list,
                     specific_force: list, gyro: list, dt: float):
        """`update` for the 1 kHz path: inputs and outputs are lists of floats (R nested), the
        outputs fresh each cycle."""
        if self.params["SF_ON"] < 0.5:
            R = _quat_R(*q_meas)
            self._out = (p_meas[:], v_meas[:], q_meas[:], R, omega_meas[:])
            (r00, _, _), (r10, _, _), (r20, r21, r22) = R
            self.est[:] = (*p_meas, *v_meas, *q_meas, *R[0], *R[1], *R[2],
                           *_euler_zyx(r00, r10, r20, r21, r22), *omega_meas)
            return p_meas[:], v_meas[:], R, omega_meas[:]
        if abs(dt - self.dt) > 0.05 * self.dt:
            self.dt = float(dt)
            self._key = None
            self.configure()
        if not self._live:
            self._live = True
            st = self._st
            st[0:3], st[3:6], st[6:10] = p_meas, v_meas, q_meas
        gx, gy, gz = gyro
        _MEAS.pack_into(self._meas, 0, *p_meas, *v_meas, *q_meas, gx, gy, gz, *specific_force,
                        self.dt)
        _complementary_step(self._meas, self._st, self._prm)
        o = self._st.tolist()
        p, v, q = o[0:3], o[3:6], o[6:10]
        R = [o[10:13], o[13:16], o[16:19]]
        omega = [gx, gy, gz]
        self._out = (p, v, q, R, omega)
        return p, v, R, omega                   # (fresh lists; nothing here changes them)


@helper
def _quat_r9(w: float, x: float, y: float, z: float):
    """The rotation matrix (body -> world) of a unit quaternion (w, x, y, z), row by row."""
    return (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y))


def _qmul(a, b) -> tuple:
    """Hamilton product a ⊗ b of quaternions (w, x, y, z)."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return (w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2)


def complementary_step(p_hat, v_hat, q_hat, p_meas, v_meas, q_meas, gyro, f_imu, dt: float,
                       K, k_att: float, g: float):
    """One cycle of `StateFilter` (its docstring), the readable version of the kernel
    `_complementary_step` -> (p̂, v̂, q̂, R̂) [R̂ as an array].

    q̂ <- q̂ ⊗ (1, ½ ω dt), pulled by k_att along e = vec(q̂* ⊗ q_meas) (the shorter way round),
    normalised; then per world axis the steady-state Kalman predictor-corrector on (p, v)
    driven by a = R̂ f_imu - g e3, with gain K = (K00, K01, K10, K11)."""
    h = 0.5 * dt
    q = _qmul(q_hat, (1.0, gyro[0] * h, gyro[1] * h, gyro[2] * h))
    e = _qmul((q[0], -q[1], -q[2], -q[3]), q_meas)
    k = k_att if e[0] >= 0.0 else -k_att
    q = _qmul(q, (1.0, k * e[1], k * e[2], k * e[3]))
    q = np.array(q) / math.sqrt(sum(c * c for c in q))
    R = quat_to_matrix(q)
    a = R @ np.asarray(f_imu, float) - np.array([0.0, 0.0, g])
    p_pred = np.asarray(p_hat, float) + dt * np.asarray(v_hat, float) + 0.5 * dt * dt * a
    v_pred = np.asarray(v_hat, float) + dt * a
    ip, iv = np.asarray(p_meas, float) - p_pred, np.asarray(v_meas, float) - v_pred
    return p_pred + K[0] * ip + K[1] * iv, v_pred + K[2] * ip + K[3] * iv, q, R


_MEAS = struct.Struct("<17d")        # `_complementary_step`'s meas: p, v, q, gyro, f_imu, dt



@helper
def _euler_zyx(r00: float, r10: float, r20: float, r21: float, r22: float):
    """`outer.euler_zyx` from the entries of R it reads."""
    s = -r20
    s = 1.0 if s > 1.0 else (-1.0 if s < -1.0 else s)
    return math.atan2(r21, r22), math.asin(s), math.atan2(r10, r00)


@kernel(types.void(VEC, VEC, VEC))
def _complementary_step(meas, st, prm):
    """One cycle of `StateFilter` (`complementary_step` is the readable version): meas = (p, v,
    q of the estimator, gyro, specific force, dt); st = (p̂, v̂, q̂) in and out, followed by the
    new q̂'s R, η̂ and ω (`E_*`); prm = (K00, K01, K10, K11, k_att, g)."""
    pm0, pm1, pm2, vm0, vm1, vm2 = meas[0], meas[1], meas[2], meas[3], meas[4], meas[5]
    mw, mx, my, mz, gx, gy, gz = meas[6], meas[7], meas[8], meas[9], meas[10], meas[11], meas[12]
    fx, fy, fz, dt = meas[13], meas[14], meas[15], meas[16]
    # Attitude: propagate with the gyro, then correct towards the estimate.
    w, x, y, z = st[6], st[7], st[8], st[9]
    h = 0.5 * dt
    ax, ay, az = gx * h, gy * h, gz * h
    w, x, y, z = (w - x * ax - y * ay - z * az, x + w * ax + y * az - z * ay,
                  y + w * ay + z * ax - x * az, z + w * az + x * ay - y * ax)
    # e = 2 vec(q̂* ⊗ q_meas), the body-frame rotation from q̂ to the estimate
    ew = w * mw + x * mx + y * my + z * mz
    ex = w * mx - x * mw - y * mz + z * my
    ey = w * my + x * mz - y * mw - z * mx
    ez = w * mz - x * my + y * mx - z * mw
    k = prm[4] if ew >= 0.0 else -prm[4]                  # shortest way round
    ax, ay, az = k * ex, k * ey, k * ez                   # ½ (2 k vec) = k vec
    w, x, y, z = (w - x * ax - y * ay - z * az, x + w * ax + y * az - z * ay,
                  y + w * ay + z * ax - x * az, z + w * az + x * ay - y * ax)
    n = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w * n, x * n, y * n, z * n
    st[6], st[7], st[8], st[9] = w, x, y, z
    R = _quat_r9(w, x, y, z)
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
    # Translation: accelerometer-driven predictor, corrected by the estimate.
    acc = (r00 * fx + r01 * fy + r02 * fz,
           r10 * fx + r11 * fy + r12 * fz,
           r20 * fx + r21 * fy + r22 * fz - prm[5])
    p_meas, v_meas = (pm0, pm1, pm2), (vm0, vm1, vm2)
    k00, k01, k10, k11 = prm[0], prm[1], prm[2], prm[3]
    half = 0.5 * dt * dt
    for i in range(3):
        a = acc[i]
        v = st[3 + i]
        p_ = st[i] + dt * v + half * a
        v_ = v + dt * a
        ip = p_meas[i] - p_
        iv = v_meas[i] - v_
        st[i] = p_ + k00 * ip + k01 * iv
        st[3 + i] = v_ + k10 * ip + k11 * iv
    for i in range(9):
        st[E_R + i] = R[i]
    st[E_ETA], st[E_ETA + 1], st[E_ETA + 2] = _euler_zyx(r00, r10, r20, r21, r22)
    st[E_OMEGA], st[E_OMEGA + 1], st[E_OMEGA + 2] = gx, gy, gz


def _quat_R(w: float, x: float, y: float, z: float) -> list:
    """Rotation matrix (body -> world) of a unit quaternion (w, x, y, z), as nested lists."""
    r = _quat_r9(w, x, y, z)
    return [list(r[0:3]), list(r[3:6]), list(r[6:9])]
