"""The controllers both sides agree on: each variant's name and its parameters (name, default,
range), declared here so that the ground station checks a scenario's `[controller]` before a
stack starts, without importing the autopilot (its controllers and their compiled kernels).

The autopilot numbers the variants as `variant_names()` does (its CTRL_VARIANT parameter) and
refuses a PARAM_SET outside `PARAMS[name].range`; tests/unit/test_controller_table.py checks
that every controller's own defaults are the ones declared here.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .bus import ZMP_LOADED_FZ

BIG = 1.0e6          # the bound of an unbounded gain: finite, far beyond any value flown


@dataclass(frozen=True)
class Range:
    lo: float
    hi: float

    def __contains__(self, x: float) -> bool:
        return math.isfinite(x) and self.lo <= x <= self.hi

    def __str__(self) -> str:
        return f"[{self.lo:g}, {self.hi:g}]"


POSITIVE = Range(0.0, BIG)        # a gain, time, weight, rate or bound: never negative
NEGATIVE = Range(-BIG, 0.0)       # a downward bound or a reverse-thrust level
SWITCH = Range(0.0, 1.0)          # on (>= 0.5) or off


@dataclass(frozen=True)
class Param:
    default: float
    range: Range


#: the state filter every variant flies on (autopilot/control/estimation.py StateFilter)
STATE_FILTER: dict[str, Param] = {
    "SF_ON": Param(1.0, SWITCH),
    "SF_SIG_A": Param(0.4, POSITIVE), "SF_SIG_G": Param(0.015, POSITIVE),
    "SF_SIG_P": Param(0.02, POSITIVE), "SF_SIG_Q": Param(0.005, POSITIVE),
    "SF_SIG_V": Param(0.05, POSITIVE),
}
#: `baseline`: the cascade PID (autopilot/control/pd.py) and its touchdown reverse thrust
PD: dict[str, Param] = {
    "BL_REV_FRAC": Param(1.0, POSITIVE), "PD_ACC_MAX": Param(8.0, POSITIVE),
    "PD_ATT_W": Param(18.0, POSITIVE), "PD_ATT_Z": Param(0.8, POSITIVE),
    "PD_I_ATT_MAX": Param(2.0, POSITIVE), "PD_I_POS_MAX": Param(3.0, POSITIVE),
    "PD_KD_XY": Param(2.4, POSITIVE), "PD_KD_Z": Param(3.2, POSITIVE),
    "PD_KI_ATT": Param(120.0, POSITIVE), "PD_KI_XY": Param(0.6, POSITIVE),
    "PD_KI_Z": Param(1.5, POSITIVE), "PD_KP_XY": Param(2.0, POSITIVE),
    "PD_KP_Z": Param(4.0, POSITIVE), "PD_TILT_MAX": Param(0.6, POSITIVE),
    "PD_YAW_W": Param(6.0, POSITIVE),
}
#: every cascade variant (`proposed`, `no_nn`, `no_rules`): outer loop Eq. 7-9, allocation, estimation, ZMP filter
CASCADE: dict[str, Param] = {
    "ALLOC_W_RP": Param(100.0, POSITIVE), "ALLOC_W_RP_C": Param(0.1, POSITIVE),
    "ALLOC_W_YAW": Param(1.0, POSITIVE), "ALLOC_W_YAW_C": Param(0.01, POSITIVE),
    "ALPHA_ZMP": Param(0.1, POSITIVE), "A_MAX_DN": Param(-17.7, NEGATIVE),
    "A_MAX_UP": Param(18.0, POSITIVE), "BETA_ZMP": Param(42.0, POSITIVE),
    "CONE_ON_THRUST": Param(1.0, SWITCH), "C_BASE": Param(0.23, POSITIVE),
    "C_MAX": Param(0.96, POSITIVE), "EST_ACT_DLY": Param(0.007, POSITIVE),
    "EST_B_PSD": Param(0.0, POSITIVE), "EST_B_SIG0": Param(0.05, POSITIVE),
    "EST_FADE_TAU": Param(0.4, POSITIVE), "EST_GYR_SIG": Param(0.015, POSITIVE),
    "EST_I_ENV": Param(0.5, POSITIVE), "EST_I_PSD": Param(0.0001, POSITIVE),
    "EST_I_SIG0": Param(0.15, POSITIVE), "EST_LOCK_GAIN": Param(0.001, POSITIVE),
    "EST_M_BAR_K": Param(50.0, POSITIVE), "EST_M_BAR_S": Param(1.0, POSITIVE),
    "EST_M_EMA_HZ": Param(20.0, POSITIVE), "EST_M_ENV": Param(0.25, POSITIVE),
    "EST_M_GAMMA": Param(3.0, POSITIVE), "EST_TILT_MAX": Param(1.0472, POSITIVE),
    "EST_T_ON": Param(0.3, POSITIVE), "EST_V_MAX": Param(0.3, POSITIVE),
    "EST_WIN": Param(4.0, POSITIVE), "EST_W_PSD": Param(0.01, POSITIVE),
    "EVZ_ONE_SIDED": Param(1.0, SWITCH), "FZ_MIN": Param(1e-05, POSITIVE),
    "F_IDLE": Param(0.2, POSITIVE), "F_IDLE_LAND": Param(-3.3, NEGATIVE),
    "F_REV_DWELL": Param(0.125, POSITIVE), "F_REV_HYST": Param(2.5, POSITIVE),
    "G_BASE": Param(0.0145, POSITIVE), "G_BOOST": Param(0.43, POSITIVE),
    "G_EST": Param(9.81, POSITIVE), "KD_IN": Param(0.113, POSITIVE),
    "KD_OUT_XY": Param(0.102, POSITIVE), "KD_OUT_Z": Param(0.146, POSITIVE),
    "KNN_OUT_FLIGHT": Param(0.0, SWITCH), "KP_IN": Param(1.7, POSITIVE),
    "KP_OUT_XY": Param(0.8, POSITIVE), "KP_OUT_Z": Param(1.15, POSITIVE),
    "K_D_DIV": Param(0.664, POSITIVE), "K_GRAV_SCALE": Param(0.75, POSITIVE),
    "K_INV_COMP": Param(4.0, POSITIVE), "K_KIN": Param(0.45, POSITIVE),
    "K_Z": Param(4.439, POSITIVE), "LPF_CONTACT": Param(0.0, SWITCH),
    "LPF_OUT_HZ": Param(8.0, POSITIVE), "LPF_OUT_ZETA": Param(0.7071, POSITIVE),
    "PHI_MAX": Param(1.0471975511965976, POSITIVE), "REF_TD_FF": Param(0.0, SWITCH),
    "REF_TD_H": Param(0.05, POSITIVE), "REF_TD_ON": Param(1.0, SWITCH),
    "REF_TD_R": Param(3.0, POSITIVE), "TAU_Z_MAX": Param(0.2, POSITIVE),
    "TD_ATT_H": Param(0.005, POSITIVE), "TD_ATT_R": Param(50.0, POSITIVE),
    "T_MIN_FLIGHT": Param(0.4, POSITIVE), "U1_INNER_FULL": Param(1.0, SWITCH),
    "YAW_JR_COMP": Param(1.0, SWITCH), "ZMP_CLAMP": Param(1.0, POSITIVE),
    "ZMP_EPS": Param(0.02, POSITIVE), "ZMP_TD_H": Param(0.127, POSITIVE),
    "ZMP_TD_R": Param(6100.0, POSITIVE), "Z_B": Param(16.43, POSITIVE),
    "ZMP_FZ_START": Param(ZMP_LOADED_FZ, POSITIVE), "ZMP_START_N": Param(2.0, POSITIVE),
    "ALPHA_PD": Param(1.7875, POSITIVE),
    **STATE_FILTER,
}
# The parts an ablation removes (autopilot/control/proposed.py PARTS), each with the
# parameters only it uses; tests/unit/test_variants.py checks the two agree.
#: the phase latch, Alg. 1 lines 24-29, 38-40 (`proposed`, `no_nn`)
PHASE_LATCH: dict[str, Param] = {
    "C_SNAP": Param(0.72, POSITIVE), "C_SOLID_N": Param(5.0, POSITIVE),
    "D_ALIGN": Param(0.005, POSITIVE), "OMEGA_ANTI_SLIP": Param(174.1, POSITIVE),
}
#: the dynamic gain expansion, Eq. 12 (`proposed`, `no_nn`)
DYNAMIC_GAIN: dict[str, Param] = {
    "ETA_S": Param(32.86, POSITIVE), "K_S": Param(0.294, POSITIVE),
    "K_SAFE": Param(49.3, POSITIVE),
}
#: the network: Ŵ, V̂, ĉ1 and their laws, Eq. 10-19, Remark 1's α_mrac (`proposed`, `no_rules`)
NN: dict[str, Param] = {
    "ALPHA_MRAC": Param(28.0, POSITIVE),
    "C1_MAX": Param(100.0, POSITIVE), "GAMMA_C1": Param(22.5, POSITIVE),
    "GAMMA_V": Param(0.0014, POSITIVE), "GAMMA_W_RP": Param(10.0, POSITIVE),
    "GAMMA_W_SCALE": Param(0.0014, POSITIVE), "GAMMA_W_XY": Param(1.0, POSITIVE),
    "GAMMA_W_YAW": Param(2.0, POSITIVE), "GAMMA_W_Z": Param(2.0, POSITIVE),
    "NN_LEAK_MX": Param(0.0, POSITIVE), "NN_V_INIT": Param(0.1, POSITIVE),
    "SIGMA_C1": Param(3.0, POSITIVE),
}
#: the static leakage that replaces the dynamic one in the conventional MRAC (`no_rules`)
STATIC_LEAKAGE: dict[str, Param] = {
    "KAPPA_STATIC": Param(0.1, POSITIVE),
}


#: variant -> its parameters, the autopilot's `Controller.defaults` of that variant
VARIANTS: dict[str, dict[str, Param]] = {
    "baseline": {**PD, **STATE_FILTER},
    "no_nn": {**CASCADE, **PHASE_LATCH, **DYNAMIC_GAIN},
    "no_rules": {**CASCADE, **NN, **STATIC_LEAKAGE},
    "proposed": {**CASCADE, **PHASE_LATCH, **DYNAMIC_GAIN, **NN},
}
#: every parameter of any variant (a name means the same thing in every variant that has it)
PARAMS: dict[str, Param] = {k: v for table in VARIANTS.values() for k, v in table.items()}
#: the parameter that chooses the controller (its value: the index in `variant_names()`)
CTRL_VARIANT = "CTRL_VARIANT"


def variant_names() -> list[str]:
    """The variants, sorted as the autopilot numbers them (CTRL_VARIANT)."""
    return sorted(VARIANTS)


def check_param(variant: str, name: str, value: float) -> str:
    """'' if `name` = `value` is a valid parameter of `variant`, else one sentence why not."""
    table = VARIANTS.get(variant)
    if table is None:
        return f"unknown controller {variant!r}; choose one of {', '.join(variant_names())}"
    p = table.get(name)
    if p is None:
        return f"controller {variant!r} has no parameter {name!r}"
    if not isinstance(value, (int, float)) or isinstance(value, bool) or value not in p.range:
        return f"parameter {name} must be a number in {p.range}, not {value!r}"
    return ""
