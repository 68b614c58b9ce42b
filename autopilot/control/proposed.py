"""`proposed` (§2.3, §3.1.1 "Proposed (ZMP + NN + Rules)") and the cascade its ablations configure.

One cycle of `ZmpMracCascade.step` (the order of Fig. 2 and 3):

0. the estimator stream through `StateFilter` (IMU-aided; Table 1's estimator noise is white);
1. contact latch: a switch edge during `ref.landing` registers the impact and latches the contact
   phase (§2.3.2) until the landing ends; m̂, Î from `ParameterEstimator` (§2.3.5);
2. contact phase only: `ZmpAnchoring` (Eq. 5-6, Algorithm 1) -> τ_zmp, the line-46 vertical
   override e_pz, the Mode-2 e_vz suspension and the reverse-idle hinge;
3. `OuterLoop` (Eq. 7-9) -> u1_out and η_ref with its TD derivatives (TD locked in contact);
4. `Mrac` (Eq. 10-19) -> u_nn3 and τ_mrac;
5. U = [clip(u1_out + m̂ u_nn3), τ_mrac + τ_zmp] (Eq. 15-16, u1 within `OuterLoop.thrust_bounds`,
   τ_z within TAU_Z_MAX and pre-filtered for the rotor inertia, YAW_JR_COMP) -> one of two
   `Allocator`s (§2.3.4; airborne: roll/pitch first and a forward idle F_IDLE, on the final
   approach F_IDLE_LAND = f_min; contact: the collective first, f_min) with the hinged rotors held
   (Alg. 1 line 40).

In contact the previous cycle's K_nn_eff scales Eq. 8 (the outer loop runs before the inner one;
airborne it is Z_B, KNN_OUT_FLIGHT), and the previous cycle's rotor thrusts are "the commanded
thrust" of Eq. 5 and of the estimator.

Each stage is a method of `ZmpMracCascade` (`_filter`, `_latch`, `_estimate`, `_anchor`,
`_outer`, `_inner`, `_wrench`, `_allocate`, then `_telemetry`) and each stage's mathematics a
compiled kernel on flat arrays with its readable twin (`StateFilter`/`complementary_step`,
`ParameterEstimator`/`ParameterEstimatorReference`, `ZmpAnchoring`/`ZmpAnchoringReference`,
`OuterLoop`/`OuterLoopReference`, `Mrac`, `Allocator.allocate_lists`/`_allocate`). The filter's
state array (`StateFilter.est`) is read by the outer loop's and the MRAC's kernels, and the outer
loop's `out` is the MRAC's `ref`, so the stages hand numbers on without Python in between.

`Features` names the pieces; `defaults_for(features)` the MAVLink parameters they use. An
ablation declares the paper's parts it removes (`removes`, names of `PARTS`), and its `Features`
are `Features.without(removes)`: `proposed` removes nothing, `no_nn` (`no_nn.py`) the network,
`no_rules` (`no_rules.py`) the rules. Everything else -- every parameter and filter that is not
one of those parts -- is the same in all three (tests/unit/test_variants.py).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import ClassVar

import numpy as np

from landing_contract.airframe import NOMINAL, Airframe

from .allocation import Allocator
from .base import Controller, Inputs, Output, register
from .estimation import ParameterEstimator, StateFilter
from .mrac import DEFAULTS as MRAC_DEFAULTS
from .mrac import X as MRAC_X
from .mrac import DYNAMIC_GAIN_KEYS, NN_KEYS, Mrac, MracConfig
from .outer import DEFAULTS as OUTER_DEFAULTS
from .outer import IN as OUTER_IN
from .outer import _O_ETAR, _O_U1, OuterLoop
from .zmp import DEFAULTS as ZMP_DEFAULTS
from .zmp import IN as ZMP_IN
from .zmp import LATCH_KEYS, ZmpAnchoring

__all__ = ["Features", "Part", "PARTS", "defaults_for", "DEFAULTS", "TELEMETRY_KEYS", "ZmpMracCascade",
           "CascadeController", "Proposed"]

#: parameters of the cascade itself (not in the paper)
DEFAULTS: dict[str, float] = {
    # Yaw torque demand limit before the allocation [N m]. Eq. 14 maps a pitch/roll Euler
    # acceleration at non-zero roll into body-z torque (-sφ u_θ), and the rotors' yaw authority is
    # ~1/14 of roll's (k_τ/k_b · m g ≈ 0.19 N m at hover vs l (f_max - f_min) = 2.8 N m); an
    # unreachable yaw demand then dominates the allocation's least squares and takes roll and
    # pitch with it (seen in the 3-D step hover test). Clipping it keeps roll/pitch first.
    "TAU_Z_MAX": 0.2,
    # Weights of the bounded allocation (§2.3.4's QP; the paper gives none), relative to the
    # collective thrust, per row normalised to "newtons of rotor thrust" (see `allocation`).
    # Roll and pitch come first: a saturated collective (the inner loop's robust z gain asks for
    # ~85 m/s² per m/s of vertical velocity error, so a take-off step saturates u1 for ~0.2 s)
    # must not take the differential thrust that holds the attitude -- with equal weights it did,
    # and the vehicle rolled over during the take-off of the first real flights. Yaw stays last.
    "ALLOC_W_RP": 100.0,
    "ALLOC_W_YAW": 1.0,
    # In the contact phase the collective comes first: there Algorithm 1's vacuum (reverse u1,
    # lines 35-46) is the anchoring, and with roll/pitch first the inner loop's damping of the
    # swing onto the slope (TD locked, r = -η̇) took the differential thrust and ran the downhill
    # rotor at full forward thrust (seen at 45°); with equal weights (1.0) the vehicle still
    # slid off at 45°/2 m/s, with 0.1 it holds from 10° to 45° (the ZMP torque τ_zmp keeps its
    # share: it is small next to the swing damping it shares the rows with).
    "ALLOC_W_RP_C": 0.1,
    # Yaw in the contact phase comes last of all: with the TD locked (η_ref = η_est) the yaw row
    # is only the robustifier's damping of ψ̇ (Eq. 11-13), and it is taken from the difference of
    # the diagonal rotor pairs, i.e. from the vacuum: on a 50° incline the vehicle yawing while
    # it slid made the allocation give up ~20 % of the reverse thrust of rotors 1 and 3 (seen),
    # and it slid off. Lines 35-46 make adherence take "unconditional precedence".
    "ALLOC_W_YAW_C": 0.01,
    # Rotor-inertia compensation of the yaw channel (1 on, 0 off). A rotor's reaction on the
    # airframe is -s_i (k_τ Ω_i² + J_r Ω̇_i) (App. B.2, A12), but β_act (Eq. A17) maps yaw torque
    # through k_τ/k_b alone. Linearised about hover, a commanded yaw torque τ_c therefore acts as
    # τ_c (1 + s T_J), T_J = J_r / (2 k_τ Ω_hover) ≈ 0.19 s with Table 1's J_prop and our J_motor
    # reading: above 1/T_J ≈ 5 rad/s the spin-up reaction, not the drag, is the yaw actuator, 15x
    # stronger at the ~80 rad/s of the inner loop's robust gain (Eq. 11-13 on ψ). That loop
    # oscillated at ~40 Hz until the 0.2 N m clip (seen in every real flight: yaw torque pinned at
    # ±TAU_Z_MAX, the yaw saturating the allocation and taking roll and pitch with it). The
    # pre-filter 1/(1 + s T_J) on τ_z cancels that zero, so the rotors deliver the torque Eq. 14
    # asks for; the gains stay the paper's. T_J follows m̂ (Ω_hover) and the airframe's J_r.
    "YAW_JR_COMP": 1.0,
    # Forward idle thrust per rotor while airborne [N] (ours). Eq. 2's reverse branch is for the
    # contact phase (§2.1.1, §2.3.2: anchoring); in flight a rotor asked for F < 0 has to stop and
    # reverse, which the ESC's A24 slew limits make a ~60 ms dead time (braking, then the
    # back-EMF-limited spin-up the other way), and near Ω = 0 the thrust gain 2 k_b Ω vanishes.
    # In the first real flights the allocation used reverse thrust for attitude torque as soon as
    # a demand saturated, and the attitude loop then diverged. Airborne the lower bound is this
    # idle, in the contact phase it is f_min. Its size: with a CoM offset c along an arm, pitch
    # balance and yaw balance (f1 + f3 = f2 + f4) put the lighter rotor at u1 (1/4 - c/(2l)), so
    # an idle of 0.3 N needs u1 >= 7.2 N at c = 0.1 m -- above the free-flight floor (outer.py
    # T_MIN_FLIGHT, ~4.9 N): the allocation then raised the collective to keep the torques, the
    # extra thrust raised the CoM torque, and the vehicle could not descend faster than ~1.2 m/s
    # (seen: impact at 1.1 m/s for 2 m/s requested). Much lower, the light rotor runs nearly
    # stopped whenever the collective is low, and near Ω = 0 its thrust gain 2 k_b Ω and its
    # slew-limited spin-up cannot give a sudden pitch torque (a crash at the top of the climb
    # with a 0.1 m offset, seen at 0.1 N). 0.2 N (Ω ≈ 100 rad/s) needs u1 >= 4.8 N at
    # c = 0.1 m, 2.9 N at 0.05 m (the perturbation's typical offsets are a few cm).
    "F_IDLE": 0.2,
    # The lower bound during the landing's final approach (ref.landing, before contact) [N]:
    # f_min, Eq. 2's reverse branch (the paper's bidirectional allocation). A forward idle there
    # leaves the perturbation's CoM offsets (|c| ≈ 0.1 m, Table 1) unable to descend fast: pitch
    # and yaw balance put the light rotor at u1 (1/4 - c/(2l)) (see F_IDLE), in the descent that
    # rotor windmills far above its command (0.86 N for 0.2 N at 4 m/s), and the allocation buys
    # the offset's torque with collective, so the smallest thrust it can give is near or above
    # m g. Measured with F_IDLE here (vertical approach, 40° and 45°, 5 and 6 m/s, seeds 1-6,
    # 24 flights): 9 of 18 impacts within 0.3 m/s of the request (seeds 2-3: 0.8-1.9 m/s short),
    # and 6 flights never touched down: the vehicle climbed away, u1 at the floor (3.9 N) but
    # the rotors at [8.3, 8.3, 0.2, 0.2] N, to 30 m in 40 s (seed 6). With f_min: no climb-away,
    # 18 of 24 within 0.3 m/s, 16 landed (F_IDLE: 15). In normal approaches (20° and 40°, 2 and
    # 4 m/s, seeds 1-3) f_min lands 8 of 12, F_IDLE 9 of 12: there the rotors cross zero while
    # the attitude manoeuvres, and the inner loop's robust gain with the ESC's reversal dead
    # time can limit-cycle (20°/4 m/s seeds 2-3: full-range bang-bang, crash). With the
    # earlier attitude TD bound (TD_ATT_R = 200) that was 2 of 12 against 7 of 12, and the
    # default was F_IDLE. F_REV_HYST and F_REV_DWELL (below) remove most of those limit cycles.
    "F_IDLE_LAND": -3.3,
    # Spin-direction hysteresis on the final approach (ours). With F_IDLE_LAND below zero each
    # rotor keeps one direction -- forward within [F_IDLE, f_max], reverse within
    # [F_IDLE_LAND, -F_IDLE] -- and changes only when the unbounded allocation (β_act⁻¹ U) wants
    # it more than F_REV_HYST [N] beyond zero, or has wanted it beyond F_IDLE on the other side
    # for F_REV_DWELL [s]: a steady want (a CoM-offset draw's light rotor in a fast descent) is
    # followed, one oscillating about zero is not, so the rotor does not pay the ESC's reversal
    # dead time on every crossing. Without it (both 0) the inner loop limit-cycled wherever a
    # rotor was wanted near zero thrust: `no_nn` at 10°, 1 m/s (seed 0) hit at 3.05 m/s and
    # separated, `proposed` at 47.5°/1.5 m/s and 60°/1.5 m/s (seed 7) at 2.8 and 3.3 m/s; with
    # the defaults at 1.01, 1.48 and 1.50 m/s. Sweeps (TD_ATT_R = 50, F_IDLE_LAND = f_min):
    # normal approaches (20° and 40°, 2 and 4 m/s, seeds 1-3) land 12/12, all within 0.3 m/s
    # of the request (off: 8/12; F_REV_HYST alone, 0.5 / 1.0 / 1.5 / 2.5 N: 9, 9, 10, 11);
    # vertical steep descents (40° and 45°, 5 and 6 m/s, seeds 1-6) land 13/24 (off: 16;
    # F_REV_HYST = 2.5 alone: 19, but its light rotors stayed forward and seeds 2-3 hit at
    # 4.1-4.2 m/s). The steep sweep sits at the edge of what survives and changes with any
    # detail (0.15 s instead of 0.125 s: 12/24); the limit cycles were systematic. (All these
    # sweeps were flown before the mission's references were smoothed, modes.py; the present
    # steep sweep is in tests/integration/test_controllers.py.)
    "F_REV_HYST": 2.5,
    "F_REV_DWELL": 0.125,
    # Eq. 8's multiplier while airborne (0: the nominal Z_B, 1: the dynamic K_nn_eff of Eq. 12
    # everywhere). Eq. 12 raises K_nn_eff with the inner loop's error ‖ē‖ up to K_safe; feeding
    # that into the outer loop's gain (Eq. 8) makes an attitude error stiffen the position loop,
    # which asks for a larger attitude -- a positive feedback that rolled the vehicle over at
    # take-off in the real stack (CoM-offset draw). §2.3.1 motivates the coupling by the contact
    # phase (the outer loop must yield to the anchoring), so it is kept there.
    "KNN_OUT_FLIGHT": 0.0,
}

#: the flat telemetry of every cascade variant (numbers only), in publishing order
TELEMETRY_KEYS = (
    "contact", "n_legs", "latch_mode", "l_snap", "c_solid",
    "zmp_raw_x", "zmp_raw_y", "zmp_fz", "zmp_x", "zmp_y", "zmp_vx", "zmp_vy",
    "pen_x", "pen_y", "d_norm", "s_raw", "g_zmp", "tau_zmp_x", "tau_zmp_y", "a_vac", "e_pz",
    "knn_eff", "c1_hat", "w_norm", "v_norm", "r_norm",
    "u1_out", "u1", "tau_x", "tau_y", "tau_z", "phi_ref", "theta_ref", "psi_ref",
    "thrust_1", "thrust_2", "thrust_3", "thrust_4", "used_qp", "saturated", "mass_hat",
    "m_hat", "ixx_hat", "iyy_hat", "izz_hat", "u_nn3", "r_z", "r_phi", "r_theta", "r_psi",
    "nn_z", "nn_phi", "nn_theta", "nn_psi",
)


@dataclass(frozen=True)
class Features:
    """Which pieces of the paper's controller are in force."""

    nn: bool = True                      # the MRAC network (Eq. 10-19); False: plain PD
    dynamic_gain: bool = True            # Eq. 12 dynamic neural gain; False: K_nn_eff ≡ Z_B
    leakage: str = "dynamic"             # Eq. 17-18 leakage κ: "dynamic" | "static" | "none"
    phase_latch: bool = True             # Alg. 1 lines 24-29, 38-40: L_snap, snap, hinge
    td_lock: bool = True                 # §2.3.1: attitude TD locked to η_est in contact
    contact_gain_expansion: bool = True  # Remark 1, Alg. 1 line 4: α_pd, α_mrac

    def mrac_config(self) -> MracConfig:
        return MracConfig(nn=self.nn, dynamic_gain=self.dynamic_gain, leakage=self.leakage,
                          robust_bound=True, contact_boost=self.contact_gain_expansion)

    @classmethod
    def without(cls, parts) -> "Features":
        """`proposed`'s features with the `PARTS` named in `parts` removed."""
        unknown = set(parts) - set(PARTS)
        if unknown:
            raise KeyError(f"no such part(s) of the controller: {sorted(unknown)}")
        changes: dict = {}
        for name in parts:
            changes.update(PARTS[name].features)
        return replace(cls(), **changes)


@dataclass(frozen=True)
class Part:
    """A part of the paper's controller that an ablation removes: where the paper has it, the
    `Features` without it, the parameters only it uses (they leave the variant's table) and the
    ones its conventional replacement brings (they join it)."""

    paper: str
    features: dict
    params: tuple = ()
    adds: tuple = ()


#: the removable parts, each mapped to its code path (`Features`) and its parameters
PARTS: dict[str, Part] = {
    # Ŵ, V̂ and the adaptive bound ĉ1 with their adaptation laws; with ‖Ẑ‖ = 0, ĉ1 = 0 the inner
    # loop is the fixed PD K_nn_eff K_d r̄_c + K_z Z_B r̄_c (Eq. 11-13). α_mrac scales the
    # adaptation rates (Remark 1) and goes with them.
    "network": Part("Eq. 10, 11's ‖Ẑ‖, 13's Ŵᵀ Φ, 17-19, Remark 1's α_mrac",
                    {"nn": False}, tuple(k for k in NN_KEYS if k != "KAPPA_STATIC")),
    # K_nn_eff ≡ Z_B
    "dynamic_gain": Part("Eq. 12", {"dynamic_gain": False}, DYNAMIC_GAIN_KEYS),
    # κ = ĉ1 / Z_B becomes the standard static leakage (e-modification) κ = KAPPA_STATIC (§1)
    "dynamic_leakage": Part("Eq. 17-18's κ = ĉ1/Z_B", {"leakage": "static"},
                            adds=("KAPPA_STATIC",)),
    # L_snap never engages: Mode 1 while N_legs <= 2, the kill-switch with C_max at N_legs >= 3
    "phase_latch": Part("Alg. 1 lines 24-29 and 38-40: L_snap, the snap and the hinge",
                        {"phase_latch": False}, LATCH_KEYS),
}


def defaults_for(features: Features) -> dict[str, float]:
    """Every MAVLink parameter the cascade uses with these features, with its default."""
    d = {**OUTER_DEFAULTS, **MRAC_DEFAULTS, **ZMP_DEFAULTS, **DEFAULTS,
         **ParameterEstimator.defaults, **StateFilter.defaults}
    drop: set[str] = set()
    if not features.nn:
        drop.update(NN_KEYS)
    elif features.leakage != "static":
        drop.add("KAPPA_STATIC")
    if not features.dynamic_gain:
        drop.update(DYNAMIC_GAIN_KEYS)
    if not features.phase_latch:
        drop.update(LATCH_KEYS)
    if not features.contact_gain_expansion:
        drop.update(("ALPHA_PD", "ALPHA_MRAC"))
    return {k: v for k, v in d.items() if k not in drop}


_N_LEGS = {tuple(bool(b >> i & 1) for i in range(4)): (b & 1) + (b >> 1 & 1) + (b >> 2 & 1) + (b >> 3)
           for b in range(16)}                     # switch flags -> N_legs (Alg. 1 line 1)


_ZMP_AT_REST = (0.0,) * 16            # the anchoring's telemetry after `ZmpAnchoring.reset`


def _floats(a) -> list:
    """A vector of the loop's inputs as a list of floats (`tolist` for its float arrays)."""
    return a.tolist() if type(a) is np.ndarray else [float(c) for c in a]


class ZmpMracCascade:
    """Outer loop -> MRAC-NN (+ ZMP anchoring in contact) -> allocation, per `Features`."""

    def __init__(self, af: Airframe, params: dict, features: Features = Features(),
                 dt: float = 1e-3):
        self.af, self.features, self.dt = af, features, float(dt)
        self.outer = OuterLoop(af, params, dt)
        self.mrac = Mrac(af, params, features.mrac_config(), dt)
        self.zmp = ZmpAnchoring(af, params, phase_latch=features.phase_latch, dt=dt)
        self.estimator = ParameterEstimator(af, params)
        self.state_filter = StateFilter(params, dt)
        self.allocator = None
        self.configure(params)
        self.reset()

    def configure(self, params: dict) -> None:
        """Re-read the parameters (MAVLink PARAM_SET); adaptive and filter states are kept."""
        p = {**defaults_for(Features()), **params}
        self.p = p
        self.outer.configure(params)
        self.mrac.configure(params)
        self.zmp.configure(params)
        self.estimator.configure(params)
        self.state_filter.configure(params)
        self.alpha_pd = p["ALPHA_PD"] if self.features.contact_gain_expansion else 1.0
        w = (1.0, p["ALLOC_W_RP"], p["ALLOC_W_RP"], p["ALLOC_W_YAW"])
        wc = (1.0, p["ALLOC_W_RP_C"], p["ALLOC_W_RP_C"], p["ALLOC_W_YAW_C"])
        if self.allocator is None or self._alloc_w != (w, wc):
            self.allocator = Allocator(self.af, weights=w)            # airborne
            self.allocator_c = Allocator(self.af, weights=wc)         # contact phase
            self._alloc_w = (w, wc)
        # the per-cycle reads of `step`, read once here
        af = self.af
        self._knn_nominal_airborne = p["KNN_OUT_FLIGHT"] < 0.5
        self._z_b, self._tau_z_max, self._f_idle = p["Z_B"], p["TAU_Z_MAX"], p["F_IDLE"]
        self._f_idle_land = p["F_IDLE_LAND"]
        self._f_rev_hyst, self._f_rev_dwell = p["F_REV_HYST"], p["F_REV_DWELL"]
        self._yaw_jr_comp = p["YAW_JR_COMP"] > 0.5
        self._jr, self._two_k_tau, self._four_k_b = af.j_prop + af.j_motor, 2.0 * af.k_tau, 4.0 * af.k_b
        self._tz_gain_key = None                  # (m̂, dt) of the cached yaw pre-filter gain

    def reset(self) -> None:
        self.outer.reset()
        self.mrac.reset()
        self.zmp.reset()
        self.estimator.reset()
        self.state_filter.reset()
        self.contact = False
        self._u1_prev = 0.0
        self._tau_prev = (0.0, 0.0, 0.0)
        self._sign = [1, 1, 1, 1]
        self._dir = [1, 1, 1, 1]                  # spin directions of the hysteresis (F_REV_HYST)
        self._dwell = [0.0, 0.0, 0.0, 0.0]       # how long each rotor was wanted the other way
        self._dir_bounds = None                   # their per-rotor bounds; None: all forward
        self._sat_prev = False
        self._tz_f = 0.0
        self._F = np.zeros(4)
        self._tel = dict.fromkeys(TELEMETRY_KEYS, 0.0)
        self._tel["mass_hat"] = self._tel["m_hat"] = self.estimator.mass

    def step(self, x: Inputs) -> Output:
        """One cycle, the stages 0-5 of the module docstring."""
        if not x.armed:
            return self._disarmed()
        sw, ref = x.switches, x.ref
        n_legs = _N_LEGS.get(sw) if type(sw) is tuple else None
        if n_legs is None:
            n_legs = int(sw[0]) + int(sw[1]) + int(sw[2]) + int(sw[3])
        f_imu, g_imu = _floats(x.imu.specific_force), _floats(x.imu.gyro)
        self._filter(x, f_imu, g_imu)
        contact = self._latch(ref.landing, n_legs)
        m, inertia = self._estimate(x, f_imu, g_imu, contact, n_legs)
        knn = self.mrac.k_nn_eff
        if not contact and self._knn_nominal_airborne:      # Eq. 8's multiplier airborne
            knn = self._z_b
        pd_scale = self.alpha_pd if contact else 1.0        # Alg. 1 line 4 (Remark 1)
        tzx, tzy, e_pz, hold_vz, fixed = self._anchor(sw, f_imu, g_imu, m, inertia, contact,
                                                      pd_scale, knn)
        u1_out, eta_ref = self._outer(ref, m, knn, contact, e_pz, hold_vz, pd_scale)
        u_nn3, tx, ty, tz = self._inner(m, inertia, pd_scale, contact)
        u1, tz = self._wrench(u1_out, u_nn3, tz, m, contact, x.dt)
        tx += tzx
        ty += tzy
        F, used_qp, saturated = self._allocate((u1, tx, ty, tz), fixed, contact, ref.landing, x.dt)
        self._tel = tel = self._telemetry(contact, n_legs, tzx, tzy, e_pz, u1_out, u1, tx, ty, tz,
                                          eta_ref, F, used_qp, saturated, m, inertia, u_nn3)
        return Output(self._F, tel)

    # -- the stages of `step` ----------------------------------------------------------------
    def _disarmed(self) -> Output:
        tel = dict(self._tel)
        for k in ("thrust_1", "thrust_2", "thrust_3", "thrust_4"):
            tel[k] = 0.0
        return Output(np.zeros(4), tel)

    def _filter(self, x: Inputs, f_imu: list, g_imu: list) -> None:
        """0. The estimator stream, IMU-aided (`StateFilter`: Table 1's estimator noise is
        white) into `StateFilter.est`, which the later stages' kernels read."""
        est = x.est
        self.state_filter.cycle(_floats(est.p), _floats(est.v), _floats(est.q),
                                _floats(est.omega), f_imu, g_imu, x.dt)

    def _latch(self, landing: bool, n_legs: int) -> bool:
        """1. Contact latch (§2.3.2): a switch edge during `ref.landing` latches the contact
        phase until the landing ends."""
        if landing:
            if not self.contact and n_legs >= 1:
                self.contact = True
        elif self.contact:
            self.contact = False
            self.zmp.end_contact()
        return self.contact

    def _estimate(self, x: Inputs, f_imu, g_imu, contact: bool, n_legs: int):
        """1. The parameter estimator (§2.3.5) on the previous cycle's commands, R̂ and ‖v̂‖ from
        the filter's `est` -> (m̂, Î)."""
        pe = self.estimator
        pe.cycle(x.est.t, x.dt, self._u1_prev, self._tau_prev, f_imu, g_imu,
                 (not contact) and n_legs == 0, x.ref.landing, self._sat_prev,
                 self.state_filter.est)
        return pe.mass, pe.inertia_diag

    def _anchor(self, sw, f_imu, g_imu, m, inertia, contact: bool, pd_scale: float, knn: float):
        """2. ZMP anchoring, Algorithm 1 (contact phase only; v̂, ω from the filter's `est`)
        -> (τ_zmp,x, τ_zmp,y, the line-46 e_pz override or None, Mode 2's e_vz hold, the hinged
        rotors or None)."""
        if not contact:
            return 0.0, 0.0, None, False, None
        p, z = self.p, self.zmp
        kp_in = p["KP_IN"]
        ZMP_IN.pack_into(z.inp, 0, *sw, *f_imu, *g_imu, m, *inertia, self._u1_prev,
                         self._tau_prev[0], self._tau_prev[1], kp_in, kp_in, p["A_MAX_DN"],
                         p["G_EST"], p["KP_OUT_Z"] * pd_scale, knn)
        return z.cycle(self.state_filter.est)

    def _outer(self, ref, m: float, knn: float, contact: bool, e_pz, hold_vz: bool,
               pd_scale: float):
        """3. Outer loop (Eq. 7-9; in contact Alg. 1 line 3's truncation) on its kernel, which
        reads p̂, v̂, η̂ from the state filter's `est`; its `out` is the inner loop's `ref`
        -> (u1_out, η_ref)."""
        outer = self.outer
        OUTER_IN.pack_into(outer.inp, 0, *ref.p.tolist(), *ref.v.tolist(), *ref.a.tolist(),
                           ref.yaw, m, knn, contact, 0.0 if e_pz is None else e_pz,
                           e_pz is not None, hold_vz, contact and self.features.td_lock, pd_scale)
        outer.cycle(self.state_filter.est)
        o = outer.out.tolist()
        return o[_O_U1], o[_O_ETAR:_O_ETAR + 3]

    def _inner(self, m: float, inertia, pd_scale: float, contact: bool):
        """4. Inner loop (Eq. 10-19; η̂, ω from the state filter's `est`) -> (u_nn3, τ_mrac)."""
        mrac = self.mrac
        MRAC_X.pack_into(mrac.x, 0, m, *inertia, pd_scale, contact)
        return mrac.cycle(self.outer.out, self.state_filter.est)

    def _wrench(self, u1_out: float, u_nn3: float, tz: float, m: float, contact: bool,
                dt: float) -> tuple[float, float]:
        """5. Eq. 15: u1 = clip(u1_out + m̂ u_nn3) within `OuterLoop.thrust_bounds`; τ_z within
        TAU_Z_MAX and pre-filtered for the rotor inertia (YAW_JR_COMP) -> (u1, τ_z)."""
        u1 = u1_out + m * u_nn3
        t_lo, t_hi = self.outer.thrust_bounds(contact)      # Eq. 15 "bounded by physical limits"
        lo, hi = m * t_lo, m * t_hi
        u1 = hi if u1 > hi else (lo if u1 < lo else u1)
        if not math.isfinite(u1):
            u1 = 0.0
        tzm = self._tau_z_max
        tz = tzm if tz > tzm else (-tzm if tz < -tzm else tz)
        if self._yaw_jr_comp:                               # 1/(1 + s T_J), see DEFAULTS
            if self._tz_gain_key != (m, dt):                # T_J follows m̂ (fixed once locked)
                t_j = self._jr / (self._two_k_tau * math.sqrt(m * self.p["G_EST"] / self._four_k_b))
                self._tz_gain = -math.expm1(-dt / t_j)
                self._tz_gain_key = (m, dt)
            self._tz_f += self._tz_gain * (tz - self._tz_f)
            tz = self._tz_f
        return u1, tz

    def _allocate(self, U: tuple, fixed, contact: bool, landing: bool, dt: float):
        """5. One of the two `Allocator`s (§2.3.4) with the hinged rotors held (Alg. 1 line 40)
        and, on the final approach, the spin-direction hysteresis (F_REV_HYST, F_REV_DWELL)
        -> (F, used_qp, saturated); keeps what the next cycle's stages 1-2 read."""
        allocator = self.allocator_c if contact else self.allocator
        hyst, dwell = self._f_rev_hyst, self._f_rev_dwell
        if (contact or not landing or (hyst <= 0.0 and dwell <= 0.0)
                or self._f_idle_land >= 0.0):
            if self._dir_bounds is not None:                # leave the hysteresis: all forward
                self._dir[:] = (1, 1, 1, 1)
                self._dwell[:] = (0.0, 0.0, 0.0, 0.0)
                self._dir_bounds = None
            F, used_qp, saturated = allocator.allocate_lists(
                U, self._sign, fixed,
                None if contact else (self._f_idle_land if landing else self._f_idle))
        else:                                               # F_REV_HYST, F_REV_DWELL
            d, tw = self._dir, self._dwell
            want = allocator.inverse(U, d)
            fi = self._f_idle
            flipped = self._dir_bounds is None
            for i in range(4):
                back = -d[i] * want[i]                      # how far it is wanted the other way
                tw[i] = tw[i] + dt if back > fi else 0.0
                if (hyst > 0.0 and back > hyst) or (dwell > 0.0 and tw[i] >= dwell):
                    d[i] = -d[i]
                    tw[i] = 0.0
                    flipped = True
            if flipped:                                     # the bounds follow the directions
                fr, fmax = self._f_idle_land, allocator.f_max
                self._dir_bounds = ([fi if di > 0 else fr for di in d],
                                    [fmax if di > 0 else -fi for di in d])
            F, used_qp, saturated = allocator.allocate_lists(U, d, fixed, *self._dir_bounds)
        self._sat_prev = saturated
        f1, f2, f3, f4 = F
        l = self.af.arm
        self._u1_prev = f1 + f2 + f3 + f4
        self._tau_prev = (l * (f4 - f2), l * (f3 - f1), U[3])
        self._sign = [1 if f1 >= 0.0 else -1, 1 if f2 >= 0.0 else -1,
                      1 if f3 >= 0.0 else -1, 1 if f4 >= 0.0 else -1]
        self._F = np.array(F)
        return F, used_qp, saturated

    def _telemetry(self, contact, n_legs, tzx, tzy, e_pz, u1_out, u1, tx, ty, tz, eta_ref, F,
                   used_qp, saturated, m, inertia, u_nn3) -> dict:
        """The flat telemetry of `TELEMETRY_KEYS`."""
        f1, f2, f3, f4 = F
        if contact:
            z = self.zmp
            zt = (float(z.mode), float(z.latch.snap), float(z.latch.c_solid), z.x_raw, z.y_raw,
                  z.f_z, z.x_zmp, z.y_zmp, z.vx_zmp, z.vy_zmp, z.d_x, z.d_y, z.d_norm, z.s_raw,
                  z.g_zmp, z.a_vac)
        else:                   # the anchoring is at rest outside the contact phase (`_latch`)
            zt = _ZMP_AT_REST
        o = self.mrac.o                 # `Mrac.o`: the inner loop's read-outs
        return {
            "contact": float(contact), "n_legs": float(n_legs), "latch_mode": zt[0],
            "l_snap": zt[1], "c_solid": zt[2], "zmp_raw_x": zt[3], "zmp_raw_y": zt[4],
            "zmp_fz": zt[5], "zmp_x": zt[6], "zmp_y": zt[7], "zmp_vx": zt[8], "zmp_vy": zt[9],
            "pen_x": zt[10], "pen_y": zt[11], "d_norm": zt[12], "s_raw": zt[13],
            "g_zmp": zt[14], "tau_zmp_x": tzx, "tau_zmp_y": tzy,
            "a_vac": zt[15], "e_pz": 0.0 if e_pz is None else e_pz,
            "knn_eff": o[9], "c1_hat": o[14], "w_norm": o[15], "v_norm": o[16], "r_norm": o[0],
            "u1_out": u1_out, "u1": u1, "tau_x": tx, "tau_y": ty, "tau_z": tz,
            "phi_ref": eta_ref[0], "theta_ref": eta_ref[1], "psi_ref": eta_ref[2],
            "thrust_1": f1, "thrust_2": f2, "thrust_3": f3, "thrust_4": f4,
            "used_qp": float(used_qp), "saturated": float(saturated),
            "mass_hat": m, "m_hat": m,
            "ixx_hat": inertia[0], "iyy_hat": inertia[1], "izz_hat": inertia[2],
            "u_nn3": u_nn3, "r_z": o[1], "r_phi": o[2], "r_theta": o[3], "r_psi": o[4],
            "nn_z": o[5], "nn_phi": o[6], "nn_theta": o[7], "nn_psi": o[8],
        }


#: this many consecutive steps at another step size are a new loop rate, not jitter
RATE_CHANGE_STEPS = 200


class CascadeController(Controller):
    """A `Controller` running one `ZmpMracCascade` configured by the class's `features`."""

    #: the `PARTS` this variant removes from `proposed`
    removes: ClassVar[frozenset] = frozenset()
    features: ClassVar[Features] = Features()
    airframe: ClassVar[Airframe] = NOMINAL
    _dt: float = 1e-3
    _off_rate: int = 0          # consecutive steps away from the rate the cascade is built for

    def reset(self) -> None:
        self.cascade = ZmpMracCascade(self.airframe, self.params, self.features, self._dt)

    def on_params_changed(self) -> None:
        self.cascade.configure(self.params)

    def update(self, x: Inputs) -> Output:
        # The filters (TD, FHAN, Tustin, ETD2) are built for one step size. A new loop rate
        # rebuilds the cascade; a late or lost sample in real time (one long step, e.g. 6 ms
        # while a GCS switches the variant in) does not: it used to reset the flight, and a step
        # beyond a TD's h stopped the autopilot. Integrators that can take the measured step
        # (estimation, the yaw pre-filter, the hysteresis dwell) get x.dt.
        if abs(x.dt - self._dt) > 0.05 * self._dt:
            self._off_rate += 1
            if self._off_rate >= RATE_CHANGE_STEPS:
                self._dt, self._off_rate = x.dt, 0
                self.reset()
        else:
            self._off_rate = 0
        return self.cascade.step(x)


@register("proposed")
class Proposed(CascadeController):
    """ZMP anchoring + MRAC-NN + the rules: dynamic gain and leakage, phase latch, TD lock,
    contact gain expansion (§2.3). The paper (§3.2, Task 1): "The Proposed (ZMP + NN + Rules)
    architecture successfully merges all subsystems"; it removes nothing."""

    removes = frozenset()
    features = Features.without(removes)
    defaults = defaults_for(features)
