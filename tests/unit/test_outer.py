"""Outer loop (§2.3.1, Eq. 7-9) against the rotation matrix of Eq. A1 and hand values."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from autopilot.control.outer import (DEFAULTS, OuterLoop, OuterLoopReference, attitude_from_thrust,
                                     euler_zyx, thrust_cone, thrust_limits, wrap_pi)
from landing_contract.airframe import GRAVITY, NOMINAL

G = GRAVITY
A_UP, A_DN, PHI_MAX = DEFAULTS["A_MAX_UP"], DEFAULTS["A_MAX_DN"], DEFAULTS["PHI_MAX"]


def rot_a1(phi, theta, psi):
    """R_b^e of Eq. A1, entry by entry."""
    cf, sf, ct, st_, cs, ss = (math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta),
                               math.cos(psi), math.sin(psi))
    return np.array([[cs * ct, cs * sf * st_ - cf * ss, sf * ss + cf * cs * st_],
                     [ss * ct, cf * cs + sf * ss * st_, cf * ss * st_ - cs * sf],
                     [-st_, ct * sf, cf * ct]])


angle = st.floats(-1.4, 1.4)


@settings(max_examples=200, deadline=None)
@given(angle, angle, st.floats(-3.1, 3.1))
def test_euler_zyx_inverts_a1(phi, theta, psi):
    got = euler_zyx(rot_a1(phi, theta, psi))
    np.testing.assert_allclose(got, (phi, theta, psi), atol=1e-9)


@settings(max_examples=300, deadline=None)
@given(st.floats(-20, 20), st.floats(-20, 20), st.floats(-20, 20), st.floats(-3.1, 3.1))
def test_eq9_attitude_reproduces_the_thrust_line(tx, ty, tz, yaw):
    """u1 R_b^e(φ, θ, ψ) e3 / m = t for forward thrust; -t for reverse (b3 stays upright)."""
    n = math.sqrt(tx * tx + ty * ty + tz * tz)
    assume(n > 1e-3 and abs(tz) > 1e-3 * n and math.hypot(tx, ty) < 20 * abs(tz))
    m = 1.3
    u1, phi, theta = attitude_from_thrust(tx, ty, tz, yaw, m)
    b3 = rot_a1(phi, theta, yaw)[:, 2]
    np.testing.assert_allclose(u1 / m * b3, (tx, ty, tz), atol=1e-9 * max(1.0, n))
    assert math.copysign(1.0, u1) == math.copysign(1.0, tz)
    assert b3[2] > 0.0


def test_eq9_hand_values():
    assert attitude_from_thrust(0.0, 0.0, G, 0.0, 1.0) == (pytest.approx(G), 0.0, 0.0)
    u1, phi, theta = attitude_from_thrust(G * math.tan(0.3), 0.0, G, 0.0, 1.0)
    assert theta == pytest.approx(0.3) and phi == pytest.approx(0.0)   # nose down to go +x
    assert u1 == pytest.approx(G / math.cos(0.3))
    u1, phi, theta = attitude_from_thrust(0.0, 0.0, -3.0, 0.7, 1.0)
    assert (u1, phi, theta) == (pytest.approx(-3.0), 0.0, 0.0)         # reverse, level


@settings(max_examples=300, deadline=None)
@given(st.floats(-50, 50), st.floats(-50, 50), st.floats(-50, 50))
def test_thrust_cone_bounds(ax, ay, az):
    tx, ty, tz = thrust_cone(ax, ay, az, G, A_UP, A_DN, PHI_MAX)
    assert A_DN + G - 1e-12 <= tz <= A_UP + G + 1e-12
    txy = math.hypot(tx, ty)
    if tz <= 0.0:
        assert txy == 0.0                                   # reverse thrust: no tilt
    else:
        assert txy <= tz * math.tan(PHI_MAX) * (1 + 1e-12)
        assert math.hypot(txy, tz) <= (A_UP + G) * (1 + 1e-12)
        if txy > 0:                                         # direction kept
            assert tx * ax + ty * ay >= 0.0
    # inside every bound: unchanged
    if A_DN < az < A_UP and az + G > 0:
        if math.hypot(ax, ay) < min((az + G) * math.tan(PHI_MAX),
                                    math.sqrt(max((A_UP + G) ** 2 - (az + G) ** 2, 0.0))):
            assert (tx, ty, tz) == pytest.approx((ax, ay, az + G))


def test_thrust_limits():
    lo, hi = thrust_limits(1.0, G, A_UP, A_DN)
    assert lo == pytest.approx(-17.7 + G) and hi == pytest.approx(18.0 + G)
    assert 4 * NOMINAL.f_min < lo < 0 < hi < 4 * NOMINAL.f_max


def test_wrap_pi():
    assert wrap_pi(math.pi + 0.1) == pytest.approx(-math.pi + 0.1)
    assert wrap_pi(-0.2) == pytest.approx(-0.2)


def make(**kw):
    return OuterLoop(NOMINAL, {**DEFAULTS, **kw})


def test_hover_at_reference_commands_mg_level():
    ol = make()
    for _ in range(50):
        u1, eta_ref, d, dd = ol.update((0, 0, 1), (0, 0, 0), (0, 0, 1), (0, 0, 0), (0, 0, 0),
                                       0.4, (0.0, 0.0, 0.4), 1.0, 16.43)
    assert u1 == pytest.approx(G)
    np.testing.assert_allclose(eta_ref, (0, 0, 0.4), atol=1e-12)
    assert d == (0.0, 0.0, 0.0)


def test_eq8_lpf_settles_to_the_pd_effort():
    """Constant errors: a_filt -> a_raw = K_nn (K_p e_p + K_d e_v) (unit DC gain of the LPF).
    The reference shaper is off: it would follow the (inconsistent) constant p_ref, v_ref."""
    ol = make(REF_TD_ON=0.0)
    knn = 20.0
    for _ in range(1000):
        u1, *_ = ol.update((0, 0, 1.0), (0, 0, 0.0), (0, 0, 1.1), (0, 0, 0.2), (0, 0, 0), 0.0,
                           (0, 0, 0), 1.0, knn)
    want = knn * (DEFAULTS["KP_OUT_Z"] * 0.1 + DEFAULTS["KD_OUT_Z"] * 0.2)
    assert ol.a_raw[2] == pytest.approx(want)
    assert ol.a_filt[2] == pytest.approx(want, rel=1e-6)
    assert u1 == pytest.approx(want + G, rel=1e-6)


def test_contact_truncation_override_and_td_lock():
    """Eq. 7 contact: e_xy = 0, p_ref = p, v_ref,xy = a_ref = 0; line 46's e_pz drives a_raw,z;
    Mode 2 holds e_vz = 0; the TD is locked to η_est with zero derivatives (two-sided e_vz)."""
    ol = make(REF_TD_ON=0.0, EVZ_ONE_SIDED=0.0)   # the airborne cycle's v_ref is the mode's
    knn, scale, e_pz = 16.43, DEFAULTS["ALPHA_PD"], -0.7
    eta = (0.25, -0.3, 1.0)
    # the last airborne cycle descends at 1 m/s upward reference (any value): contact holds it
    ol.update((1, 2, 3), (0, 0, 0), (1, 2, 3), (0, 0, 1.0), (0, 0, 0), 0.0, eta, 1.0, knn)
    u1, eta_ref, d, dd = ol.update((1, 2, 3), (0.5, 0.5, -2.0), (9, 9, 9), (1, 1, 1), (3, 3, 3),
                                   0.0, eta, 1.0, knn, contact=True, e_pz_override=e_pz,
                                   lock_td=True, pd_scale=scale)
    assert ol.p_ref == [1, 2, 3] and ol.v_ref == [0.0, 0.0, 1.0] and ol.a_ref == [0.0] * 3
    assert ol.e_p == [0.0, 0.0, 0.0] and ol.e_v == [0.0, 0.0, 3.0]     # v_ref,z - v_z
    kz = knn * scale
    assert ol.a_raw[:2] == [0.0, 0.0]
    assert ol.a_raw[2] == pytest.approx(kz * (DEFAULTS["KP_OUT_Z"] * e_pz + DEFAULTS["KD_OUT_Z"] * 3))
    assert eta_ref == eta and d == (0.0, 0.0, 0.0) and dd == (0.0, 0.0, 0.0)
    ol.update((1, 2, 3), (0, 0, -2.0), (9, 9, 9), (0, 0, 0), (0, 0, 0), 0.0, eta, 1.0, knn,
              contact=True, e_pz_override=e_pz, hold_vz=True, lock_td=True)
    assert ol.e_v == [0.0, 0.0, 0.0]


def test_contact_e_vz_is_one_sided_by_default():
    """EVZ_ONE_SIDED: in contact e_vz may push the vehicle down, never lift it."""
    ol = make(REF_TD_ON=0.0)
    ol.update((0, 0, 1), (0, 0, -1), (0, 0, 1), (0, 0, -1.0), (0, 0, 0), 0.0, (0, 0, 0), 1.0, 16.43)
    for vz, want in ((-1.8, 0.0), (-0.4, -0.6), (0.5, -1.5)):   # too fast down, slower, bounce
        ol.update((0, 0, 1), (0, 0, vz), (0, 0, 1), (0, 0, 0.0), (0, 0, 0), 0.0, (0, 0, 0), 1.0,
                  16.43, contact=True)
        assert ol.e_v[2] == pytest.approx(want)


def test_contact_holds_the_last_airborne_descent_reference():
    """The mode zeroes v_ref in the cycle the switches close; contact keeps the descent's v_ref,z."""
    ol = make(REF_TD_ON=0.0)
    ol.update((0, 0, 1), (0, 0, -1), (0, 0, 1), (0, 0, -1.0), (0, 0, 0), 0.0, (0, 0, 0), 1.0, 16.43)
    ol.update((0, 0, 1), (0, 0, -1), (0, 0, 1), (0, 0, 0.0), (0, 0, 0), 0.0, (0, 0, 0), 1.0, 16.43,
              contact=True)
    assert ol.v_ref[2] == pytest.approx(-1.0) and ol.e_v[2] == pytest.approx(0.0)


def test_contact_bypasses_the_lpf():
    """LPF_CONTACT = 0: Alg. 1's line-46 override reaches a_des in the first contact cycle."""
    ol = make()
    ol.update((0, 0, 1), (0, 0, 0), (0, 0, 1), (0, 0, 0), (0, 0, 0), 0.0, (0, 0, 0), 1.0, 16.43)
    ol.update((0, 0, 1), (0, 0, 0), (0, 0, 1), (0, 0, 0), (0, 0, 0), 0.0, (0, 0, 0), 1.0, 16.43,
              contact=True, e_pz_override=-0.3, hold_vz=True)
    assert ol.a_filt[2] == ol.a_raw[2] == pytest.approx(16.43 * DEFAULTS["KP_OUT_Z"] * -0.3)


def test_thrust_bounds_on_the_thrust_line_with_a_flight_floor():
    """a_max^± bound t_z = a_des,z + ĝ; airborne t_z >= T_MIN_FLIGHT ĝ (no reverse thrust)."""
    ol = make()
    assert ol.thrust_bounds(True) == (A_DN, A_UP)
    assert ol.thrust_bounds(False) == (DEFAULTS["T_MIN_FLIGHT"] * G, A_UP)
    assert make(CONE_ON_THRUST=0.0).thrust_bounds(True) == (A_DN + G, A_UP + G)
    # a large downward demand airborne: u1 stays at the floor, forward
    for _ in range(500):
        u1, *_ = ol.update((0, 0, 5), (0, 0, 0), (0, 0, 0), (0, 0, 0), (0, 0, 0), 0.0,
                           (0, 0, 0), 1.0, 16.43)
    assert u1 == pytest.approx(DEFAULTS["T_MIN_FLIGHT"] * G)
    # in contact the same demand reverses, down to a_max^- (per unit mass)
    for _ in range(3):
        u1, *_ = ol.update((0, 0, 5), (0, 0, 0), (0, 0, 0), (0, 0, 0), (0, 0, 0), 0.0, (0, 0, 0),
                           1.0, 16.43, contact=True, e_pz_override=-5.0, hold_vz=True)
    assert u1 == pytest.approx(A_DN)


def test_reference_shaper_turns_a_ramp_with_velocity_steps_into_a_smooth_one():
    """REF_TD: the mode's 1.5 m/s climb to 3 m (a velocity step at each end) becomes a reference
    with |a| <= REF_TD_R and no velocity overshoot, lagging by v²/(2R) while the ramp runs, and
    it reaches the ramp's end without overshoot."""
    r = DEFAULTS["REF_TD_R"]
    ol = make()
    dt = 1e-3
    v_prev, peak_a, peak_v, peak_p, lag = 0.0, 0.0, 0.0, 0.0, None
    for k in range(-100, 5000):
        moving = 0 <= k < 2000                   # 2 s at 1.5 m/s, then hold at 3 m
        p_mode = 1.5 * min(max(k, 0), 2000) * dt
        ol.update((0, 0, 0), (0, 0, 0), (0, 0, p_mode), (0, 0, 1.5 if moving else 0.0),
                  (0, 0, 0), 0.0, (0, 0, 0), 1.0, 16.43)
        peak_a = max(peak_a, abs(ol.v_ref[2] - v_prev) / dt)
        peak_v, peak_p = max(peak_v, ol.v_ref[2]), max(peak_p, ol.p_ref[2])
        v_prev = ol.v_ref[2]
        if k == 1500:
            lag = p_mode - ol.p_ref[2]
    assert peak_a <= r * (1 + 1e-9)
    assert peak_v <= 1.5 + 1e-9
    assert lag == pytest.approx(1.5 ** 2 / (2 * r), abs=0.01)
    assert peak_p <= 3.0 + 0.005
    assert ol.p_ref[2] == pytest.approx(3.0, abs=1e-3) and abs(ol.v_ref[2]) < 1e-3


def test_attitude_td_tracks_with_bounded_acceleration():
    ol = make(REF_TD_ON=0.0)        # a_ref alone, without a consistent p_ref, v_ref
    r = DEFAULTS["TD_ATT_R"]
    peak = 0.0
    for _ in range(800):     # a 2 m/s² lateral demand: θ_raw = atan(2/g)
        u1, eta_ref, d, dd = ol.update((0, 0, 0), (0, 0, 0), (0, 0, 0), (0, 0, 0), (2.0, 0, 0),
                                       0.0, (0, 0, 0), 1.0, 16.43)
        peak = max(peak, max(abs(v) for v in dd))
    assert eta_ref[1] == pytest.approx(math.atan2(2.0, G), abs=1e-6)
    assert peak <= r * (1 + 1e-9)


small = st.floats(-3.0, 3.0)
vec3 = st.tuples(small, small, small)
cycle_inputs = st.tuples(
    vec3, vec3, vec3, st.one_of(st.just((0.0, 0.0, 0.0)), vec3), st.one_of(st.just((0.0, 0.0, 0.0)), vec3),
    st.floats(-7.0, 7.0), st.tuples(st.floats(-1.2, 1.2), st.floats(-1.2, 1.2), st.floats(-3.1, 3.1)),
    st.floats(0.5, 2.0), st.floats(1.0, 50.0), st.booleans(), st.one_of(st.none(), small),
    st.booleans(), st.booleans(), st.sampled_from([1.0, DEFAULTS["ALPHA_PD"]]))


@settings(max_examples=150, deadline=None)
@given(st.lists(cycle_inputs, min_size=1, max_size=40),
       st.fixed_dictionaries({"REF_TD_FF": st.sampled_from([0.0, 1.0]),
                              "REF_TD_ON": st.sampled_from([0.0, 1.0]),
                              "LPF_CONTACT": st.sampled_from([0.0, 1.0]),
                              "EVZ_ONE_SIDED": st.sampled_from([0.0, 1.0]),
                              "CONE_ON_THRUST": st.sampled_from([0.0, 1.0])}))
def test_kernel_computes_the_reference_cycle(seq, flags):
    """`OuterLoop` (the kernel `_outer_cycle`) against `OuterLoopReference` over random cycle
    sequences: the same results and attributes, to 1e-12 (math.hypot: CPython's own algorithm
    against the C library's in the kernel may differ in the last bit)."""
    ker, ref = make_pair(**flags)
    for (p, v, pr, vr, ar, yaw, eta, m, knn, contact, epz, hold, lock, scale) in seq:
        args = (p, v, pr, vr, ar, yaw, eta, m, knn, contact, epz if contact else None,
                hold and contact, lock and contact, scale if contact else 1.0)
        a, b = ker.update(*args), ref.update(*args)
        np.testing.assert_allclose(a[0], b[0], rtol=1e-12, atol=1e-12)
        for x, y in zip(a[1:], b[1:]):
            np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-9)
        for name in ("e_p", "e_v", "p_ref", "v_ref", "a_ref", "a_raw", "a_filt", "a_des"):
            np.testing.assert_allclose(getattr(ker, name), getattr(ref, name), rtol=1e-12,
                                       atol=1e-12, err_msg=name)


def make_pair(**kw):
    return OuterLoop(NOMINAL, {**DEFAULTS, **kw}), OuterLoopReference(NOMINAL, {**DEFAULTS, **kw})


def test_kernel_keeps_its_state_across_a_parameter_change():
    """PARAM_SET mid-flight (a new LPF cut-off and TD bound): both restart the LPF at a_filt
    and keep the TD's state."""
    ker, ref = make_pair()
    args = ((0, 0, 1), (0.1, 0, 0), (1, 0, 1.5), (0, 0, 0), (0, 0, 0), 0.3, (0.1, 0.05, 0.2), 1.0, 16.43)
    for _ in range(30):
        ker.update(*args), ref.update(*args)
    for o in (ker, ref):
        o.configure({"LPF_OUT_HZ": 12.0, "TD_ATT_R": 80.0})
    for _ in range(30):
        a, b = ker.update(*args), ref.update(*args)
    np.testing.assert_allclose(a[0], b[0], rtol=1e-12)
    np.testing.assert_allclose(a[1], b[1], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(ker.a_filt, ref.a_filt, rtol=1e-12, atol=1e-12)
