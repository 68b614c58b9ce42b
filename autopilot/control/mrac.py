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
  CoM offset's torque at all. With it, GAMMA_W_SCALE = 100 (Table 1's rate then learns on a
  ~10⁴ s scale) and GAMMA_V = 0 it learns in seconds: scenarios/hover-com-offset.toml has the
  flags and the figures, tests/integration/test_controllers.py what it does in flight.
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
import struct
from dataclasses import dataclass

import numpy as np

from landing_contract.airframe import Airframe

from .filters import etd1_coefficients, etd2_coefficients
from .jit import F8, MAT, VEC, helper, kernel, types
from .outer import DEFAULTS as OUTER_DEFAULTS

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


@helper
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
        self._XX = np.zeros((2, 30))                    # rows X_nn at n, n-1
        self._PH = np.zeros((2, _N_HIDDEN))             # rows Φ at n, n-1
        self._phi = self._PH[0]
        self._prm = np.zeros(_N_PRM)                    # what `_mrac_cycle` reads
        self._st = np.zeros(_N_ST)                      # ĉ1 and the multistep's memory
        self._out = np.zeros(_N_OUT_K)
        self.ref = np.zeros(N_REF)                      # `cycle`'s inputs (see the slots)
        self.x = np.zeros(N_X)
        self._est = np.zeros(N_EST)                     # `update`'s η, ω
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
        cfg = self.config
        sig = p["SIGMA_C1"] if cfg.robust_bound else 0.0
        prm = self._prm                                 # the kernel's reads, set on every PARAM_SET
        prm[_LAM:_LAM + 4] = self.lam[2:]
        prm[_KD:_KD + 4] = kd[2:]
        prm[[_ZB, _KSAFE, _ETAS, _KS, _KZ]] = (p["Z_B"], p["K_SAFE"], p["ETA_S"], p["K_S"], p["K_Z"])
        prm[[_GZ, _GRP, _GYAW, _GV]] = (*self._gw_act, self.gamma_v)
        prm[_AMRAC] = p["ALPHA_MRAC"]
        prm[_KAPPA_DYN] = float(cfg.leakage == "dynamic")
        prm[_KAPPA] = {"dynamic": 0.0, "static": p["KAPPA_STATIC"], "none": 0.0}[cfg.leakage]
        prm[_LEAK_MX] = float(p["NN_LEAK_MX"] >= 0.5)
        prm[_U1_FULL] = float(p["U1_INNER_FULL"] >= 0.5)
        prm[[_NN, _DYN_GAIN, _BOOST_ON, _ROBUST]] = (cfg.nn, cfg.dynamic_gain, cfg.contact_boost,
                                                     cfg.robust_bound)
        prm[[_GC1, _C1MAX]] = (p["GAMMA_C1"], p["C1_MAX"])
        prm[[_C1E, _C1N, _C1P]] = etd2_coefficients(-sig, self.dt)
        prm[[_C1E1, _C1C1]] = etd1_coefficients(-sig, self.dt)
        prm[_DT] = self.dt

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
        self._st[:] = 0.0                               # ĉ1 = 0, no f_{n-1} yet
        self._st[_V_NORM] = float(np.sqrt(np.vdot(self.V, self.V)))
        self.k_nn_eff = self.p["Z_B"]
        # the last cycle's read-outs (`_out`, see `cycle`): ‖r̄_c‖, r̄_c (z, φ, θ, ψ), Ŵᵀ Φ (z, φ,
        # θ, ψ, Eq. 13), K_nn_eff, u_base's z, φ, θ, ψ rows, ĉ1, ‖Ŵ‖_F, ‖V̂‖_F
        self.o = [0.0] * 9 + [self.k_nn_eff] + [0.0] * 6 + [float(self._st[_V_NORM])]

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
        of Eq. 14 [N m]. Then integrates Eq. 17-19 one step (`_mrac_cycle`).
        """
        ref, est = self.ref, self._est
        _REF.pack_into(ref, 0, *e_p, *e_v, *p_ref, *v_ref, *a_ref, *eta_ref, *eta_ref_d, *eta_ref_dd)
        est[_E_ETA:_E_ETA + 3], est[_E_OMEGA:_E_OMEGA + 3] = eta, omega
        X.pack_into(self.x, 0, mass, *inertia, pd_scale, bool(boost))
        res = self.cycle(ref, est)
        return res

    def cycle(self, ref: np.ndarray, est: np.ndarray) -> tuple[float, float, float, float]:
        """`update` on arrays: `ref` the references and errors (slots `R_*`, the outer loop's
        `out`), `est` the state estimate (`_E_*`, the state filter's), `self.x` (slots `X_*`)
        written by the caller."""
        res = _mrac_cycle(ref, est, self.x, self._prm, self._st, self._XX, self._PH, self.V, self._Wa,
                          self._out)
        o = self.o = self._out.tolist()
        self.k_nn_eff = o[9]
        return res

    # the last cycle's read-outs
    r_norm = property(lambda self: self.o[0], doc="‖r̄_c‖")
    r_bar = property(lambda self: tuple(self.o[1:5]), doc="r̄_c on z, φ, θ, ψ")
    nn_out = property(lambda self: tuple(self.o[5:9]), doc="Ŵᵀ Φ on z, φ, θ, ψ (Eq. 13)")
    u_base = property(lambda self: (0.0, 0.0, *self.o[10:14]), doc="u_base (Eq. 13)")

    # the adaptive state the kernel carries from cycle to cycle (`_st`)
    @property
    def c1(self) -> float:
        """ĉ1 (Eq. 19)."""
        return float(self._st[_C1])

    @property
    def w_norm(self) -> float:
        """‖Ŵ‖_F."""
        return float(self._st[_W_NORM])

    @property
    def v_norm(self) -> float:
        """‖V̂‖_F."""
        return float(self._st[_V_NORM])


# -- the compiled cycle ----------------------------------------------------------------------
# `_prm`: the parameters, written by `Mrac.configure`
(_LAM, _KD) = (0, 4)                                    # Λ, K_d on z, φ, θ, ψ (4 each)
(_ZB, _KSAFE, _ETAS, _KS, _KZ, _GZ, _GRP, _GYAW, _GV, _AMRAC, _KAPPA_DYN, _KAPPA, _LEAK_MX,
 _U1_FULL, _NN, _DYN_GAIN, _BOOST_ON, _ROBUST, _GC1, _C1MAX, _C1E, _C1N, _C1P, _C1E1, _C1C1,
 _DT, _N_PRM) = range(8, 35)
# `_st`: the adaptive scalars
(_C1, _GP, _SVP, _C1FP, _HAVE_C1FP, _HAVE_PREV, _BOOST_PREV, _W_NORM, _V_NORM,
 _N_ST) = (0, 1, 5, 6, 7, 8, 9, 10, 11, 12)
_N_OUT_K = 17                                           # `_out`: see `Mrac.cycle`
# `ref` of `_mrac_cycle`: e_p, e_v, p_ref, v_ref, a_ref, η_ref, η̇_ref, η̈_ref (3 each), the
# first slots of the outer loop's `out` (`outer._O_*`, checked in tests/unit/test_mrac.py)
(R_EP, R_EV, R_PREF, R_VREF, R_AREF, R_ETAR, R_ETAD, R_ETADD, N_REF) = range(0, 27, 3)
# `x`: m̂, Îxx, Îyy, Îzz, α_pd, boost (the contact latch)
(X_MASS, X_INERTIA, X_SCALE, X_BOOST, N_X) = (0, 1, 4, 5, 6)
# `est`, the state estimate (`estimation.StateFilter.est`): η, ω
(_E_ETA, _E_OMEGA, N_EST) = (19, 22, 25)
X, _REF = struct.Struct(f"<{N_X}d"), struct.Struct(f"<{N_REF}d")   # pack `x`, `ref`
_TWO_PI = 2.0 * math.pi

# ETD2 (Cox & Matthews 2002) coefficients for dx/dt = a x + f, a scalar: the operations of
# `filters.etd2_coefficients`, its φ2 series unrolled (Horner in the same order).
_PHI2_SERIES_Z = 0.1
_T0, _T1, _T2, _T3, _T4, _T5, _T6, _T7, _T8 = (1.0 / math.factorial(k + 2) for k in range(9))


@helper
def etd2_scalar(a: float, dt: float) -> tuple[float, float, float]:
    """(E, c_now, c_prev) of `filters.etd2_coefficients` for a float `a`."""
    z = a * dt
    if z == 0.0:
        phi1, phi2 = 1.0, 0.5
    else:
        em1 = math.expm1(z)
        phi1 = em1 / z
        if -_PHI2_SERIES_Z < z < _PHI2_SERIES_Z:
            phi2 = ((((((((_T8 * z + _T7) * z + _T6) * z + _T5) * z + _T4) * z + _T3) * z + _T2)
                     * z + _T1) * z + _T0)
        else:
            phi2 = (em1 - z) / (z * z)
    return math.exp(z), dt * (phi1 + phi2), -dt * phi2


@helper
def etd1_scalar(a: float, dt: float) -> tuple[float, float]:
    """(E, c) of `filters.etd1_coefficients` for a float `a`."""
    z = a * dt
    return math.exp(z), dt * (1.0 if z == 0.0 else math.expm1(z) / z)


@helper
def _etd_step_coefficients(a: float, dt: float, multistep: bool) -> tuple[float, float, float]:
    """(E, c_now, c_prev) of one step: ETD2's, or ETD1's (c_prev = 0) when there is no f_{n-1}."""
    if multistep:
        return etd2_scalar(a, dt)
    E, c = etd1_scalar(a, dt)
    return E, c, 0.0


@helper
def _adapt(rz, r3, r4, r5, nr, sp, cp, s_t, ct, mass, ixx, iyy, izz, boost, prm, st, XX, PH,
           V, Wa):
    """Eq. 17-19, one ETD2 step each."""
    dt = prm[_DT]
    b = prm[_AMRAC] if boost else 1.0
    if boost != (st[_BOOST_PREV] >= 0.5):               # Γ jumps: restart the multistep
        st[_HAVE_PREV] = 0.0
        st[_BOOST_PREV] = 1.0 if boost else 0.0
    c1 = st[_C1]
    zb = prm[_ZB]
    kappa = c1 / zb if prm[_KAPPA_DYN] >= 0.5 else prm[_KAPPA]   # κ = ĉ1 / Z_B, or static/none
    # M̂_x r̄_c = [m̂ r_z, T_eulᵀ Î T_eul r_rot] (x, y are zero).
    q1 = ixx * (r3 - s_t * r5)
    q2 = iyy * (cp * r4 + ct * sp * r5)
    q3 = izz * (-sp * r4 + ct * cp * r5)
    m3 = q1
    m4 = cp * q2 - sp * q3
    m5 = -s_t * q1 + ct * sp * q2 + ct * cp * q3
    gz, grp, gyaw, gv = prm[_GZ], prm[_GRP], prm[_GYAW], prm[_GV]
    g0, g1, g2, g3 = b * gz * mass * rz, b * grp * m3, b * grp * m4, b * gyaw * m5  # Γ_W M̂_x r̄_c
    sv = b * gv * nr                                     # Γ_V ‖r̄_c‖
    lk = -kappa * nr * b                                 # leakage rate per unit Γ
    if prm[_LEAK_MX] >= 0.5:                             # leakage weighted like the forcing
        lz, lx, ly, lyaw = lk * gz * mass, lk * grp * ixx, lk * grp * iyy, lk * gyaw * izz
    else:
        lz, lx, ly, lyaw = lk * gz, lk * grp, lk * grp, lk * gyaw
    multistep = st[_HAVE_PREV] >= 0.5                    # ETD2; else its ETD1 start
    st[_HAVE_PREV] = 1.0
    ez, nz, pz = _etd_step_coefficients(lz, dt, multistep)
    er, nr_, pr = _etd_step_coefficients(lx, dt, multistep)
    eq, nq, pq = _etd_step_coefficients(ly, dt, multistep)
    ey, ny, py = _etd_step_coefficients(lyaw, dt, multistep)
    ev, nv, pv = _etd_step_coefficients(lk * gv, dt, multistep)
    # Eq. 17: Ŵ <- E Ŵ + c_n f_n + c_p f_{n-1}, f = Φ (Γ_W M̂_x r̄_c)ᵀ, per column z, φ, θ, ψ
    E = (ez, er, eq, ey)
    cn = (g0 * nz, g1 * nr_, g2 * nq, g3 * ny)
    cp_ = (st[_GP] * pz, st[_GP + 1] * pr, st[_GP + 2] * pq, st[_GP + 3] * py)
    w = 0.0
    for i in range(Wa.shape[0]):
        p0, p1 = PH[0, i], PH[1, i]
        for j in range(4):
            x = E[j] * Wa[i, j] + (p0 * cn[j] + p1 * cp_[j])
            Wa[i, j] = x
            w += x * x
    # Eq. 18: V̂ <- E V̂ + c_n f_n + c_p f_{n-1}, f = Γ_V ‖r̄_c‖ X_nn Φᵀ
    s0, s1 = sv * nv, st[_SVP] * pv
    v = 0.0
    for i in range(V.shape[0]):
        a0, a1 = XX[0, i] * s0, XX[1, i] * s1
        for j in range(V.shape[1]):
            x = ev * V[i, j] + (a0 * PH[0, j] + a1 * PH[1, j])
            V[i, j] = x
            v += x * x
    st[_GP], st[_GP + 1], st[_GP + 2], st[_GP + 3], st[_SVP] = g0, g1, g2, g3, sv

    # Eq. 19: dĉ1/dt = γ ‖r̄_c‖ - σ_c1 ĉ1.
    f = prm[_GC1] * nr
    if st[_HAVE_C1FP] < 0.5:
        c1 = prm[_C1E1] * c1 + prm[_C1C1] * f
        st[_HAVE_C1FP] = 1.0
    else:
        c1 = prm[_C1E] * c1 + prm[_C1N] * f + prm[_C1P] * st[_C1FP]
    st[_C1FP] = f
    if prm[_ROBUST] >= 0.5:
        c1_max = prm[_C1MAX]
        c1 = 0.0 if c1 < 0.0 else (c1_max if c1 > c1_max else c1)
    st[_C1] = c1
    st[_W_NORM] = math.sqrt(w)
    st[_V_NORM] = math.sqrt(v)


@helper
def _wrap_pi(a: float) -> float:
    """`outer.wrap_pi`."""
    return (a + math.pi) % _TWO_PI - math.pi


@kernel(types.UniTuple(F8, 4)(VEC, VEC, VEC, VEC, VEC, MAT, MAT, MAT, MAT, VEC))
def _mrac_cycle(ref, est, x, prm, st, XX, PH, V, Wa, out):
    """One cycle of Eq. 10-19 (see `Mrac.update`): the references and errors in `ref`, η and ω
    in `est`, m̂, Î, α_pd, boost in `x` (slots `R_*`, `_E_*`, `X_*`); the adaptive state in st,
    XX, PH, V, Wa."""
    ep0, ep1, ep2, ev0, ev1, ev2 = ref[0], ref[1], ref[2], ref[3], ref[4], ref[5]
    pr0, pr1, pr2, vr0, vr1, vr2 = ref[6], ref[7], ref[8], ref[9], ref[10], ref[11]
    ar0, ar1, ar2, phi_r, theta_r, psi_r = ref[12], ref[13], ref[14], ref[15], ref[16], ref[17]
    pd_, td_, sd_, phi_dd, theta_dd, psi_dd = ref[18], ref[19], ref[20], ref[21], ref[22], ref[23]
    phi, theta, psi = est[_E_ETA], est[_E_ETA + 1], est[_E_ETA + 2]
    wx, wy, wz = est[_E_OMEGA], est[_E_OMEGA + 1], est[_E_OMEGA + 2]
    mass, ixx, iyy, izz, pd_scale, boost = x[0], x[1], x[2], x[3], x[4], x[5] >= 0.5
    e5 = _wrap_pi(psi_r - psi)
    sp, cp = math.sin(phi), math.cos(phi)
    s_t, ct = math.sin(theta), math.cos(theta)
    # Errors and the composite error on the actuated manifold.
    e3 = phi_r - phi
    e4 = theta_r - theta
    a = sp * wy + cp * wz
    ed3 = pd_ - (wx + a * s_t / ct)                     # η̇ = T_eul⁻¹ ω
    ed4 = td_ - (cp * wy - sp * wz)
    ed5 = sd_ - a / ct
    rz = ev2 + prm[_LAM] * ep2                          # r̄_c = P (ė + Λ e)
    r3 = ed3 + prm[_LAM + 1] * e3
    r4 = ed4 + prm[_LAM + 2] * e4
    r5 = ed5 + prm[_LAM + 3] * e5
    nr = math.sqrt(rz * rz + r3 * r3 + r4 * r4 + r5 * r5)

    # Network output (Eq. 10, Φ = tanh(V̂ᵀ X_nn)).
    nn = prm[_NN] >= 0.5
    y0 = y1 = y2 = y3 = 0.0
    if nn:
        for i in range(XX.shape[1]):                    # shift n -> n-1
            XX[1, i] = XX[0, i]
        for j in range(PH.shape[1]):
            PH[1, j] = PH[0, j]
        X = XX[0]
        X[0], X[1], X[2], X[3], X[4], X[5] = ep0, ep1, ep2, e3, e4, e5
        X[6], X[7], X[8], X[9], X[10], X[11] = ev0, ev1, ev2, ed3, ed4, ed5
        X[12], X[13], X[14], X[15], X[16], X[17] = pr0, pr1, pr2, phi_r, theta_r, psi_r
        X[18], X[19], X[20], X[21], X[22], X[23] = vr0, vr1, vr2, pd_, td_, sd_
        X[24], X[25], X[26], X[27], X[28], X[29] = ar0, ar1, ar2, phi_dd, theta_dd, psi_dd
        ph = PH[0]
        for j in range(V.shape[1]):
            ph[j] = 0.0
        for i in range(V.shape[0]):
            xi = X[i]
            for j in range(V.shape[1]):
                ph[j] += xi * V[i, j]
        for j in range(V.shape[1]):
            p = math.tanh(ph[j])
            ph[j] = p
            y0 += p * Wa[j, 0]                          # Ŵᵀ Φ (z, φ, θ, ψ)
            y1 += p * Wa[j, 1]
            y2 += p * Wa[j, 2]
            y3 += p * Wa[j, 3]
    w_norm, v_norm = st[_W_NORM], st[_V_NORM]
    z_norm = math.sqrt(w_norm * w_norm + v_norm * v_norm)

    # Eq. 12 and Eq. 11-13.
    zb = prm[_ZB]
    c1 = st[_C1]
    if prm[_DYN_GAIN] >= 0.5:
        knn = dynamic_neural_gain(c1, nr, zb, prm[_KSAFE], prm[_ETAS], prm[_KS])
    else:
        knn = zb
    rob = prm[_KZ] * (z_norm + zb)                      # u_rob = -rob r̄_c (Eq. 11)
    u2 = (knn * prm[_KD] * pd_scale + rob) * rz + y0    # Eq. 13
    u3 = (knn * prm[_KD + 1] + rob) * r3 + y1
    u4 = (knn * prm[_KD + 2] + rob) * r4 + y2
    u5 = (knn * prm[_KD + 3] + rob) * r5 + y3
    u_nn3 = u2 if prm[_U1_FULL] >= 0.5 else y0          # Eq. 15's u_nn3 (see the docstring)

    # Eq. 14: τ = Î (T_eul u_rot + Ṫ_eul η̇_ref).
    ckin1 = -ct * td_ * sd_
    ckin2 = -sp * pd_ * td_ + (-s_t * sp * td_ + ct * cp * pd_) * sd_
    ckin3 = -cp * pd_ * td_ + (-s_t * cp * td_ - ct * sp * pd_) * sd_
    tau_x = ixx * (u3 - s_t * u5 + ckin1)
    tau_y = iyy * (cp * u4 + ct * sp * u5 + ckin2)
    tau_z = izz * (-sp * u4 + ct * cp * u5 + ckin3)
    out[0], out[1], out[2], out[3], out[4] = nr, rz, r3, r4, r5
    out[5], out[6], out[7], out[8], out[9] = y0, y1, y2, y3, knn
    out[10], out[11], out[12], out[13] = u2, u3, u4, u5
    if nn:
        _adapt(rz, r3, r4, r5, nr, sp, cp, s_t, ct, mass, ixx, iyy, izz,
               boost and prm[_BOOST_ON] >= 0.5, prm, st, XX, PH, V, Wa)
    out[14], out[15], out[16] = st[_C1], st[_W_NORM], st[_V_NORM]
    return u_nn3, tau_x, tau_y, tau_z
