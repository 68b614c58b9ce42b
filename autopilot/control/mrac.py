"""MRAC-NN inner loop (§2.3.3, Eq. 10-19; Lewis's derivative-free Hebbian network, ref. [10]).

Per cycle, in generalised coordinates x = [p^e, η] (Z-Y-X Euler, Eq. A1-A2):

e = [p_ref - p, η_ref - η], ė = [v_ref - v, η̇_ref - η̇] with η̇ = T_eul⁻¹ ω
r_c = ė + Λ e, Λ = K_d⁻¹ K_p;  r̄_c = P r_c, P = diag(0, 0, 1, 1, 1, 1)     (§2.3.3)
Φ = tanh(V̂ᵀ X_nn), X_nn ∈ R³⁰                                              (Eq. 10)
u_rob = -K_z r̄_c (‖Ẑ‖_F + Z_B)                                             (Eq. 11)
K_nn_eff = Z_B + M_safe tanh((ĉ1 + η_s tanh(k_s ‖r̄_c‖)) / M_safe), M_safe = K_safe - Z_B  (Eq. 12)
u_base = K_nn_eff K_d r̄_c + P Ŵᵀ Φ - u_rob                                 (Eq. 13)
τ_mrac = Î (T_eul u_base[4:6] + C_kin), C_kin = Ṫ_eul η̇_ref                 (Eq. 14)
u1 contribution m̂ u_base[3]                                                 (Eq. 15)
dŴ/dt = Φ (Γ_W M̂_x r̄_c)ᵀ - κ ‖r̄_c‖ Ŵ Γ_W                                   (Eq. 17)
dV̂/dt = Γ_V ‖r̄_c‖ X_nn Φᵀ - κ ‖r̄_c‖ Γ_V V̂                                  (Eq. 18)
dĉ1/dt = γ ‖r̄_c‖ - σ_c1 ĉ1,  κ = ĉ1 / Z_B                                   (Eq. 19)

all three integrated with ETD2 (`filters.etd2_coefficients`), the leakage as the linear part.
M̂_x = J_qᵀ M_nom J_q = blkdiag(m̂ I3, T_eulᵀ Î T_eul) (§2.4.1, App. A.2, C).

Readings and choices (the paper is silent; each is a parameter):

* K_p, K_d ∈ R^{6x6} are the outer gains on x, y, z and the inner gains K_p,in, K_d,in on φ, θ, ψ
  (the text's diag(K_px, ..., K_pψ)); the contact gain expansion α_pd (Alg. 1 line 4) scales the
  translational block here as in the outer loop, so one set of gains is in force.
* Eq. 10 lists η̇_ref twice; the second is read as η̈_ref (30 = 12 + 6·3 entries).
* Γ_V is not given: Γ_V = GAMMA_V I30 with GAMMA_V = 0.0014, the base scale of Γ_W. In flight
  with ‖r̄_c‖ ~ 1 the hidden layer then moves on a ~10³ s time scale and ~25 s under the contact
  boost α_mrac = 28: slower than the output layer, Lewis's usual two time scales.
* Eq. 17 weights its forcing by M̂_x and not its leakage, so the network's steady output is
  (Ŵᵀ Φ)_j = ΣΦ² (M̂_x r̄_c)_j / (κ‖r̄_c‖) with κ = ĉ1/Z_B ≈ γ‖r̄_c‖/(σ_c1 Z_B): on the attitude
  rows it carries Î (≈ 0.01 kg m²), ‖Ŵᵀ Φ‖ ‖r̄_c‖ ≲ ΣΦ² Î Z_B σ_c1/γ ≈ 0.02 ΣΦ² rad/s³, whatever
  Γ_W is (unit test). NN_LEAK_MX = 1 (ours, off by default) weights the leakage by M̂_x's
  diagonal (m̂, Îxx, Îyy, Îzz) too -- Lewis's law with Γ_W M̂_x as its rate -- and the bound
  loses its Î: ΣΦ² Z_B σ_c1/γ ≈ 2.2 ΣΦ². It is the reading under which the network can hold a
  CoM offset's torque at all; tests/integration/test_controllers.py has what it does in flight.
* V̂ starts at a seeded uniform draw in ±NN_V_INIT (0.1): with V̂ = 0, Φ = tanh(0) = 0 and both
  Eq. 17 and Eq. 18 have a zero forcing term for ever. Ŵ starts at 0, ĉ1 at 0.
* ĉ1 is clamped to [0, C1_MAX] (§2.4.2's "preset software saturation limit ĉ1,max"; value not
  given: 100, where the tanh of Eq. 12 is saturated, (100 + η_s)/M_safe ≈ 4).
* C_kin = Ṫ_eul(η, η̇_ref) η̇_ref: T_eul's derivative at the measured angles along the reference
  rates, a pure feed-forward ("feedforward kinematic correction"). Eq. 14 has no ω × Îω term; the
  network is meant to learn it (it is in C_x).
* Γ_W's x, y entries only ever multiply P r̄_c = 0: Ŵ's x, y columns stay at their zero start,
  so only the four actuated columns are integrated.
* Eq. 15, u1 = u1_out + m̂ u_nn3: "the outer loop governs the primary altitude trajectory via
  u1_out, the inner loop contributes its mass-scaled adaptive Z-axis compensation (u_nn3,
  representing the third element of u_base)". Read literally (U1_INNER_FULL = 1, default),
  u_nn3 is the whole row of Eq. 13: K_nn_eff K_d,z r_z + (Ŵᵀ Φ)_3 + K_z (‖Ẑ‖ + Z_B) r_z
  ≈ 80 (ė_z + 7.9 e_z) m/s², so the inner loop stiffens and damps the altitude channel
  (ω ≈ 25 rad/s, ζ ≈ 1.5) around the outer loop's lightly damped one (ζ ≈ 0.28 with Table 1's
  K_p,z, K_d,z and K_nn = Z_B). That row needs a clean state: on the raw estimator stream
  (0.02 m, 0.05 m/s white) it is ±13 N of u1 noise, and in the first real flights, together with
  the inertia EKF's and the allocation's faults of that time, it made u1 a relay (0.1 m/s of
  climb-rate error is 8 N) and every flight diverged after take-off. With `StateFilter`
  (σ ≈ 1 mm, 4 mm/s) its noise is ~0.5 N. The other reading, U1_INNER_FULL = 0: u_nn3 =
  (P Ŵᵀ Φ)_3, the network's output alone ("adaptive compensation"), leaves altitude to the
  outer loop; it flies, but with the mode's approach-speed trim (an integral on the measured
  speed) around that ζ ≈ 0.28 loop the impact speed missed the requested one by up to 40 %
  (30°/2 m/s: 2.4; 50°/2.5 m/s: 1.7, harness) where the full row meets it within 5 %.
* Remark 1's α_mrac multiplies Γ_W and Γ_V (forcing and leakage alike) while `boost` is set (the
  contact latch); at the switch ETD2 restarts with a first-order step (Γ jumps).

Configurations (`MracConfig`): the paper's law; `plain_lewis()` drops the leakage of Eq. 17-18
(κ = 0) and the robust bound of Eq. 19 (no σ_c1, no ĉ1,max), which winds up under a persistent
error; `static` leakage (κ = KAPPA_STATIC) is the conventional e-modification; `nn=False` keeps
only the linear part, K_nn_eff K_d r̄_c - u_rob with Ẑ = 0, i.e. a plain PD on r̄_c.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from landing_contract.airframe import Airframe

from .filters import etd1_coefficients, etd1_scalar, etd2_coefficients, etd2_scalar
from .outer import DEFAULTS as OUTER_DEFAULTS
from .outer import wrap_pi

__all__ = ["DEFAULTS", "NN_KEYS", "DYNAMIC_GAIN_KEYS", "MracConfig", "Mrac", "dynamic_neural_gain"]

#: MAVLink parameters of the inner loop (Table 1 unless marked "ours").
DEFAULTS: dict[str, float] = {
    "KP_IN": 1.7,              # K_p,in (φ, θ, ψ) (Table 1)
    "KD_IN": 0.113,            # K_d,in
    "Z_B": 16.43,              # Z_B (Eq. 11-12)
    "K_SAFE": 49.30,           # K_safe (Eq. 12)
    "K_Z": 4.439,              # K_z: robustifier (Eq. 11)
    "ETA_S": 32.86,            # η_s (Eq. 12)
    "K_S": 0.294,              # k_s (Eq. 12)
    "GAMMA_C1": 22.5,          # γ (Eq. 19)
    "SIGMA_C1": 3.0,           # σ_c1 (Eq. 19)
    "C1_MAX": 100.0,           # ours: ĉ1,max software saturation (§2.4.2, value not given)
    "GAMMA_W_SCALE": 0.0014,   # Γ_W = scale · diag(XY, XY, Z, RP, RP, YAW) (Table 1)
    "GAMMA_W_XY": 1.0,
    "GAMMA_W_Z": 2.0,
    "GAMMA_W_RP": 10.0,
    "GAMMA_W_YAW": 2.0,
    "GAMMA_V": 0.0014,         # ours: Γ_V = GAMMA_V · I30 (not given)
    "NN_V_INIT": 0.1,          # ours: V̂(0) uniform in ±NN_V_INIT (seeded)
    "ALPHA_MRAC": 28.0,        # α_mrac: contact learning boost (Remark 1, Table 1)
    "KAPPA_STATIC": 0.1,       # ours: static e-modification κ of the conventional MRAC
    "NN_LEAK_MX": 0.0,         # ours: 1 = Eq. 17's leakage weighted by M̂_x's diagonal, as its
                               # forcing is (see the docstring)
    # Reading of Eq. 15's u_nn3 (see the module docstring): 1 = the whole third row of u_base
    # (Eq. 13), the literal "third element of u_base" (default); 0 = the network's z output
    # (P Ŵᵀ Φ)_3 alone.
    "U1_INNER_FULL": 1.0,
}
#: the parameters that only the network uses (a variant without it leaves them out)
NN_KEYS = ("GAMMA_C1", "SIGMA_C1", "C1_MAX", "GAMMA_W_SCALE", "GAMMA_W_XY", "GAMMA_W_Z",
           "GAMMA_W_RP", "GAMMA_W_YAW", "GAMMA_V", "NN_V_INIT", "ALPHA_MRAC", "KAPPA_STATIC",
           "NN_LEAK_MX")
#: the parameters of Eq. 12 beyond Z_B
DYNAMIC_GAIN_KEYS = ("K_SAFE", "ETA_S", "K_S")

_N_HIDDEN = 30
_N_OUT = 6


def dynamic_neural_gain(c1: float, r_norm: float, z_b: float, k_safe: float, eta_s: float,
                        k_s: float) -> float:
    """Eq. 12: K_nn_eff = Z_B + M_safe tanh((ĉ1 + η_s tanh(k_s ‖r̄_c‖)) / M_safe)."""
    m_safe = k_safe - z_b
    return z_b + m_safe * math.tanh((c1 + eta_s * math.tanh(k_s * r_norm)) / m_safe)


@dataclass(frozen=True)
class MracConfig:
    """Which parts of the adaptive law are in force."""

    nn: bool = True                 # the network: Eq. 10, the Ŵ term of Eq. 13, Eq. 17-19
    dynamic_gain: bool = True       # Eq. 12; False: K_nn_eff ≡ Z_B (the static bound K_min)
    leakage: str = "dynamic"        # κ = ĉ1/Z_B; "static": κ = KAPPA_STATIC; "none": κ = 0
    robust_bound: bool = True       # Eq. 19's σ_c1 leakage and the ĉ1,max clamp
    contact_boost: bool = True      # Remark 1: Γ_W, Γ_V ×α_mrac in the contact phase

    def __post_init__(self):
        if self.leakage not in ("dynamic", "static", "none"):
            raise ValueError(f"leakage must be 'dynamic', 'static' or 'none', not {self.leakage!r}")

    @classmethod
    def plain_lewis(cls) -> "MracConfig":
        """Lewis's Hebbian laws without leakage and without the robust bound (winds up)."""
        return cls(leakage="none", robust_bound=False)


class Mrac:
    """The MRAC-NN of §2.3.3 with its adaptive state Ŵ (30x6), V̂ (30x30), ĉ1."""

    def __init__(self, af: Airframe, params: dict, config: MracConfig = MracConfig(),
                 dt: float = 1e-3, seed: int = 0):
        self.af = af
        self.config = config
        self.dt = float(dt)
        self.seed = int(seed)
        # Both forcing terms are rank one, f_W = Φ gᵀ and f_V = s X Φᵀ, so ETD2's
        # c_n f_n + c_{n-1} f_{n-1} is one (30x2)(2xk) product of the last two X, Φ, g.
        self._XX = np.zeros((2, 30))                    # rows X_nn at n, n-1
        self._PH = np.zeros((2, _N_HIDDEN))             # rows Φ at n, n-1
        self._X = self._XX[0]
        self._phi = self._PH[0]
        self._h = np.zeros(_N_HIDDEN)
        # work arrays of `_adapt` (the same products as `Wa += PH.T @ C`, `V += (XX.T * c) @ PH`,
        # written in place; the temporaries keep the layout numpy would give them)
        self._PHT = self._PH.T
        self._e4 = np.zeros(4)
        self._C = np.zeros((2, 4))
        self._dW = np.zeros((_N_HIDDEN, 4))
        self._Xs = np.zeros((2, 30)).T                  # (30, 2), F-ordered like XX.T * c
        self._Xs0, self._Xs1 = self._Xs.T               # its columns (contiguous)
        self._X1 = self._XX[1]
        self._dV = np.zeros((30, _N_HIDDEN))
        self.configure(params)
        self.reset()

    # -- parameters ------------------------------------------------------------------------
    def configure(self, params: dict) -> None:
        keys = {**OUTER_DEFAULTS, **DEFAULTS}
        p = {**keys, **{k: float(v) for k, v in params.items() if k in keys}}
        self.p = p
        kp = (p["KP_OUT_XY"], p["KP_OUT_XY"], p["KP_OUT_Z"], p["KP_IN"], p["KP_IN"], p["KP_IN"])
        kd = (p["KD_OUT_XY"], p["KD_OUT_XY"], p["KD_OUT_Z"], p["KD_IN"], p["KD_IN"], p["KD_IN"])
        self.kd = kd
        self.lam = tuple(a / b for a, b in zip(kp, kd))      # Λ = K_d⁻¹ K_p
        s = p["GAMMA_W_SCALE"]
        self.gamma_w = (s * p["GAMMA_W_XY"], s * p["GAMMA_W_XY"], s * p["GAMMA_W_Z"],
                        s * p["GAMMA_W_RP"], s * p["GAMMA_W_RP"], s * p["GAMMA_W_YAW"])
        self._gw_act = (self.gamma_w[2], self.gamma_w[3], self.gamma_w[5])   # z, roll/pitch, yaw
        self.gamma_v = p["GAMMA_V"]
        sig = p["SIGMA_C1"] if self.config.robust_bound else 0.0
        self._c1_coef = etd2_coefficients(-sig, self.dt)
        self._c1_coef1 = etd1_coefficients(-sig, self.dt)
        # the per-cycle reads of `update`, read once here (configure runs on every PARAM_SET)
        cfg = self.config
        self._gain = (p["Z_B"], p["K_SAFE"], p["ETA_S"], p["K_S"], p["K_Z"])
        self._u1_full = p["U1_INNER_FULL"] >= 0.5
        self._kappa = ({"dynamic": None, "static": p["KAPPA_STATIC"], "none": 0.0}[cfg.leakage])
        self._leak_mx = p["NN_LEAK_MX"] >= 0.5

    def reset(self) -> None:
        """Back to the initial weights (seeded)."""
        self._Wa = np.zeros((_N_HIDDEN, 4))             # Ŵ's columns z, φ, θ, ψ (P passes)
        if self.config.nn:
            rng = np.random.default_rng(self.seed)
            v0 = self.p["NN_V_INIT"]
            self.V = rng.uniform(-v0, v0, size=(30, _N_HIDDEN))
        else:
            self.V = np.zeros((30, _N_HIDDEN))
        self._XX[:] = 0.0
        self._PH[:] = 0.0
        self._g_prev = (0.0, 0.0, 0.0, 0.0)
        self._sv_prev = 0.0
        self.c1 = 0.0
        self._c1_fprev = None
        self._have_prev = False
        self._boost_prev = False
        self.k_nn_eff = self.p["Z_B"]
        self.r_norm = 0.0
        self.r_bar = (0.0, 0.0, 0.0, 0.0)
        self.w_norm = 0.0
        self.v_norm = float(np.sqrt(np.vdot(self.V, self.V)))
        self.u_base = (0.0,) * 6
        self.nn_out = (0.0,) * 4                        # Ŵᵀ Φ on z, φ, θ, ψ (Eq. 13)

    @property
    def W(self) -> np.ndarray:
        """Ŵ (30x6); its x, y columns are identically zero (P r̄_c has no x, y)."""
        W = np.zeros((_N_HIDDEN, _N_OUT))
        W[:, 2:] = self._Wa
        return W

    @property
    def z_norm(self) -> float:
        """‖Ẑ‖_F = √(‖Ŵ‖_F² + ‖V̂‖_F²) (Eq. 11)."""
        return math.sqrt(self.w_norm * self.w_norm + self.v_norm * self.v_norm)

    # -- one cycle -------------------------------------------------------------------------
    def update(self, e_p, e_v, p_ref, v_ref, a_ref, eta_ref, eta_ref_d, eta_ref_dd, eta, omega,
               mass: float, inertia, pd_scale: float = 1.0, boost: bool = False
               ) -> tuple[float, float, float, float]:
        """e_p, e_v: translational errors (3, world); p_ref, v_ref, a_ref: references in force;
        eta_ref, eta_ref_d, eta_ref_dd: η_ref and its TD derivatives; eta: (φ, θ, ψ) estimate;
        omega: body rates; mass, inertia (Ixx, Iyy, Izz): m̂, Î; pd_scale: α_pd in contact;
        boost: the contact latch (Remark 1).

        Returns (u_nn3, τ_x, τ_y, τ_z): the z pseudo-acceleration of Eq. 15 [m/s²] and τ_mrac
        of Eq. 14 [N m]. Then integrates Eq. 17-19 one step.
        """
        cfg = self.config
        phi, theta, psi = eta
        sp, cp = math.sin(phi), math.cos(phi)
        st, ct = math.sin(theta), math.cos(theta)
        # Errors and the composite error on the actuated manifold.
        e3 = eta_ref[0] - phi
        e4 = eta_ref[1] - theta
        e5 = wrap_pi(eta_ref[2] - psi)
        wx, wy, wz = omega
        a = sp * wy + cp * wz
        ed3 = eta_ref_d[0] - (wx + a * st / ct)             # η̇ = T_eul⁻¹ ω
        ed4 = eta_ref_d[1] - (cp * wy - sp * wz)
        ed5 = eta_ref_d[2] - a / ct
        lam = self.lam
        rz = e_v[2] + lam[2] * e_p[2]                       # r̄_c = P (ė + Λ e)
        r3 = ed3 + lam[3] * e3
        r4 = ed4 + lam[4] * e4
        r5 = ed5 + lam[5] * e5
        nr = math.sqrt(rz * rz + r3 * r3 + r4 * r4 + r5 * r5)
        self.r_norm = nr
        self.r_bar = (rz, r3, r4, r5)

        # Network output (Eq. 10, Φ = tanh(V̂ᵀ X_nn)).
        if cfg.nn:
            self._XX[1] = self._XX[0]                   # shift n -> n-1
            self._PH[1] = self._PH[0]
            X = self._X
            X[:] = [*e_p, e3, e4, e5, *e_v, ed3, ed4, ed5, *p_ref, *eta_ref, *v_ref, *eta_ref_d,
                    *a_ref, *eta_ref_dd]
            phi_h = self._phi
            np.dot(X, self.V, self._h)
            np.tanh(self._h, phi_h)
            y = np.dot(phi_h, self._Wa).tolist()            # Ŵᵀ Φ (z, φ, θ, ψ)
        else:
            y = (0.0,) * 4
        self.nn_out = y
        z_norm = math.sqrt(self.w_norm * self.w_norm + self.v_norm * self.v_norm)

        # Eq. 12 and Eq. 11-13.
        zb, k_safe, eta_s, k_s, k_z = self._gain
        if cfg.dynamic_gain:
            knn = dynamic_neural_gain(self.c1, nr, zb, k_safe, eta_s, k_s)
        else:
            knn = zb
        self.k_nn_eff = knn
        rob = k_z * (z_norm + zb)                          # u_rob = -rob r̄_c (Eq. 11)
        kd = self.kd
        u2 = (knn * kd[2] * pd_scale + rob) * rz + y[0]     # Eq. 13
        u3 = (knn * kd[3] + rob) * r3 + y[1]
        u4 = (knn * kd[4] + rob) * r4 + y[2]
        u5 = (knn * kd[5] + rob) * r5 + y[3]
        self.u_base = (0.0, 0.0, u2, u3, u4, u5)
        u_nn3 = u2 if self._u1_full else y[0]              # Eq. 15's u_nn3 (see docstring)

        # Eq. 14: τ = Î (T_eul u_rot + Ṫ_eul η̇_ref).
        pd_, td_, sd_ = eta_ref_d
        ckin1 = -ct * td_ * sd_
        ckin2 = -sp * pd_ * td_ + (-st * sp * td_ + ct * cp * pd_) * sd_
        ckin3 = -cp * pd_ * td_ + (-st * cp * td_ - ct * sp * pd_) * sd_
        ixx, iyy, izz = inertia
        tau_x = ixx * (u3 - st * u5 + ckin1)
        tau_y = iyy * (cp * u4 + ct * sp * u5 + ckin2)
        tau_z = izz * (-sp * u4 + ct * cp * u5 + ckin3)

        if cfg.nn:
            self._adapt(rz, r3, r4, r5, nr, sp, cp, st, ct, mass, inertia,
                        boost and cfg.contact_boost)
        return u_nn3, tau_x, tau_y, tau_z

    def _adapt(self, rz, r3, r4, r5, nr, sp, cp, st, ct, mass, inertia, boost) -> None:
        """Eq. 17-19, one ETD2 step each."""
        cfg, p, dt = self.config, self.p, self.dt
        b = p["ALPHA_MRAC"] if boost else 1.0
        if boost != self._boost_prev:                       # Γ jumps: restart the multistep
            self._have_prev = False
            self._boost_prev = boost
        kappa = self._kappa                                 # static or none
        if kappa is None:
            kappa = self.c1 / self._gain[0]                 # κ = ĉ1 / Z_B
        # M̂_x r̄_c = [m̂ r_z, T_eulᵀ Î T_eul r_rot] (x, y are zero).
        ixx, iyy, izz = inertia
        q1 = ixx * (r3 - st * r5)
        q2 = iyy * (cp * r4 + ct * sp * r5)
        q3 = izz * (-sp * r4 + ct * cp * r5)
        m3 = q1
        m4 = cp * q2 - sp * q3
        m5 = -st * q1 + ct * sp * q2 + ct * cp * q3
        gz, grp, gyaw = self._gw_act
        g = (b * gz * mass * rz, b * grp * m3, b * grp * m4, b * gyaw * m5)   # Γ_W M̂_x r̄_c
        gp = self._g_prev
        sv = b * self.gamma_v * nr                           # Γ_V ‖r̄_c‖
        lk = -kappa * nr * b                                 # leakage rate per unit Γ
        # (equal rates give equal coefficients: Γ_W's z and yaw entries are equal by default)
        if self._leak_mx:                                   # leakage weighted like the forcing
            lz, lx, ly, lyaw = lk * gz * mass, lk * grp * ixx, lk * grp * iyy, lk * gyaw * izz
        else:
            lz, lx, ly, lyaw = lk * gz, lk * grp, lk * grp, lk * gyaw
        if self._have_prev:                                  # ETD2
            ez, nz, pz = etd2_scalar(lz, dt)
            er, nr_, pr = etd2_scalar(lx, dt)
            eq, nq, pq = (er, nr_, pr) if ly == lx else etd2_scalar(ly, dt)
            ey, ny, py = (ez, nz, pz) if lyaw == lz else etd2_scalar(lyaw, dt)
            ev, nv, pv = etd2_scalar(lk * self.gamma_v, dt)
        else:                                               # ETD1 start (no f_{n-1})
            ez, nz = etd1_scalar(lz, dt)
            er, nr_ = etd1_scalar(lx, dt)
            eq, nq = (er, nr_) if ly == lx else etd1_scalar(ly, dt)
            ey, ny = (ez, nz) if lyaw == lz else etd1_scalar(lyaw, dt)
            ev, nv = etd1_scalar(lk * self.gamma_v, dt)
            pz = pr = pq = py = pv = 0.0
            self._have_prev = True
        Wa, V = self._Wa, self.V
        e4, C = self._e4, self._C
        e4[0] = ez
        e4[1] = er
        e4[2] = eq
        e4[3] = ey
        C[0] = (g[0] * nz, g[1] * nr_, g[2] * nq, g[3] * ny)
        C[1] = (gp[0] * pz, gp[1] * pr, gp[2] * pq, gp[3] * py)
        np.multiply(Wa, e4, Wa)                             # Eq. 17: Ŵ <- E Ŵ + c_n f_n + c_p f_p
        np.add(Wa, np.matmul(self._PHT, C, self._dW), Wa)
        np.multiply(self._X, sv * nv, self._Xs0)            # Xs = XX.T * (c_n s_n, c_p s_{n-1})
        np.multiply(self._X1, self._sv_prev * pv, self._Xs1)
        np.multiply(V, ev, V)                               # Eq. 18
        np.add(V, np.matmul(self._Xs, self._PH, self._dV), V)
        self._g_prev, self._sv_prev = g, sv

        # Eq. 19: dĉ1/dt = γ ‖r̄_c‖ - σ_c1 ĉ1.
        f = p["GAMMA_C1"] * nr
        if self._c1_fprev is None:
            E, c = self._c1_coef1
            c1 = E * self.c1 + c * f
        else:
            E, cn, cprev = self._c1_coef
            c1 = E * self.c1 + cn * f + cprev * self._c1_fprev
        self._c1_fprev = f
        if cfg.robust_bound:
            c1_max = p["C1_MAX"]
            c1 = 0.0 if c1 < 0.0 else (c1_max if c1 > c1_max else c1)
        self.c1 = c1
        Wf = Wa.ravel()
        Vf = V.ravel()
        self.w_norm = math.sqrt(float(np.dot(Wf, Wf)))
        self.v_norm = math.sqrt(float(np.dot(Vf, Vf)))
