"""ZMP anchoring (§2.2, App. D.2, Algorithm 1) against hand calculations and independent maths.

"On the boundary" for A23, precisely: let s_raw = |x| + |y| - l and s_eff the Huber blend.
For every p with s_raw >= ε, the foot point q = p - d lies on the diamond's boundary
(|q_x| + |q_y| = l) and is the Euclidean nearest point of the diamond to p, so ‖d‖ = dist(p, S).
Inside the band (-ε < s_raw < ε) A23 projects onto the diamond shrunk by the Huber deficit:
q is the nearest point of {|x| + |y| <= ρ}, ρ = l + s_raw - s_eff ∈ [l - ε, l]. The reference
projection is Duchi et al.'s (2008) sort-based projection onto an L1 ball, not the Voronoi test.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from autopilot.control.zmp import (DEFAULTS, MODE_PERCH, MODE_SEARCH_ALIGN, MODE_SNAP, PhaseLatch,
                                   ZmpAnchoring, huber_band, kinetic_shock_compressor,
                                   rational_gain_expansion, tanh_barrier,
                                   vertical_error_projection, zmp_error, zmp_estimate,
                                   zmp_penetration, zmp_penetration_rate, zmp_restoring_torque)
from landing_contract.airframe import GRAVITY, NOMINAL

L = NOMINAL.arm
EPS = DEFAULTS["ZMP_EPS"]
H = NOMINAL.contact_plane_depth      # Eq. 6's h_com: the plane the feet touch
INERTIA = (NOMINAL.ixx, NOMINAL.iyy, NOMINAL.izz)
coord = st.floats(-1.0, 1.0, allow_nan=False)


def project_l1_ball(p: np.ndarray, radius: float) -> np.ndarray:
    """Euclidean projection onto {‖x‖₁ <= radius} (Duchi, Shalev-Shwartz, Singer, Chandra 2008)."""
    if np.abs(p).sum() <= radius:
        return p.copy()
    u = np.sort(np.abs(p))[::-1]
    css = np.cumsum(u)
    k = np.nonzero(u * np.arange(1, len(u) + 1) > (css - radius))[0][-1]
    theta = (css[k] - radius) / (k + 1.0)
    return np.sign(p) * np.maximum(np.abs(p) - theta, 0.0)


# -- Huber band -------------------------------------------------------------------------------

@pytest.mark.parametrize("edge", [-EPS, EPS])
def test_huber_band_is_c1_at_both_edges(edge):
    h = 1e-7
    below, d_below = huber_band(edge - h, EPS)
    above, d_above = huber_band(edge + h, EPS)
    assert above - below == pytest.approx(2 * h * huber_band(edge, EPS)[1], abs=1e-12)  # C⁰
    assert d_above == pytest.approx(d_below, abs=1e-5)                                    # C¹
    # the analytic slopes at the edges: 0 at -ε (joins the zero branch), 1 at +ε (joins s_raw)
    assert huber_band(edge, EPS)[1] == pytest.approx(0.0 if edge < 0 else 1.0)
    # and the derivative it reports is the derivative of its value (central difference)
    for s in (edge - 1e-4, edge + 1e-4):
        fd = (huber_band(s + 1e-8, EPS)[0] - huber_band(s - 1e-8, EPS)[0]) / 2e-8
        assert fd == pytest.approx(huber_band(s, EPS)[1], abs=1e-6)


def test_huber_band_values():
    assert huber_band(-0.03, EPS) == (0.0, 0.0)
    assert huber_band(0.0, EPS)[0] == pytest.approx(EPS / 4)
    assert huber_band(0.05, EPS) == (0.05, 1.0)


# -- Voronoi projection (A23) -----------------------------------------------------------------

@settings(max_examples=400, deadline=None)
@given(coord, coord)
def test_penetration_foot_point_is_the_nearest_boundary_point(x, y):
    s_raw = abs(x) + abs(y) - L
    assume(s_raw >= EPS)
    dx, dy = zmp_penetration(x, y, L, EPS)
    q = np.array([x - dx, y - dy])
    assert abs(q[0]) + abs(q[1]) == pytest.approx(L, abs=1e-12)        # on ∂S_diamond
    np.testing.assert_allclose(q, project_l1_ball(np.array([x, y]), L), atol=1e-12)
    assert math.hypot(dx, dy) == pytest.approx(                          # ‖d‖ = dist(p, S)
        np.linalg.norm(np.array([x, y]) - project_l1_ball(np.array([x, y]), L)), abs=1e-12)


@settings(max_examples=300, deadline=None)
@given(st.floats(-EPS + 1e-9, EPS - 1e-9), st.floats(0.0, 2 * math.pi), st.floats(0.0, 1.0))
def test_penetration_in_the_band_projects_onto_the_shrunk_diamond(s_raw, ang, frac):
    # a point with the given s_raw, anywhere along the diamond's perimeter in any quadrant
    r = L + s_raw
    a = frac * r
    x, y = math.copysign(a, math.cos(ang)), math.copysign(r - a, math.sin(ang))
    dx, dy = zmp_penetration(x, y, L, EPS)
    s_eff = huber_band(s_raw, EPS)[0]
    rho = L + s_raw - s_eff
    q = np.array([x - dx, y - dy])
    assert abs(q[0]) + abs(q[1]) == pytest.approx(rho, abs=1e-12)
    np.testing.assert_allclose(q, project_l1_ball(np.array([x, y]), rho), atol=1e-12)


@settings(max_examples=300, deadline=None)
@given(st.floats(0.0, 1.0), st.floats(0.0, 2 * math.pi), st.floats(0.0, 1.0))
def test_penetration_is_zero_on_and_inside_the_inner_band_edge(depth, ang, frac):
    # a point on the diamond |x| + |y| = r, r from 0 to the inner band edge L - EPS (inclusive),
    # anywhere along it in any quadrant (generated there, not filtered: most of [-1, 1]² is out)
    r = depth * (L - EPS)
    a = frac * r
    x, y = math.copysign(a, math.cos(ang)), math.copysign(r - a, math.sin(ang))
    assume(abs(x) + abs(y) - L <= -EPS)     # only the edge itself, where rounding goes either way
    assert zmp_penetration(x, y, L, EPS) == (0.0, 0.0)
    assert zmp_penetration_rate(x, y, 1.0, -2.0, L, EPS) == (0.0, 0.0, 0.0, 0.0)


@settings(max_examples=200, deadline=None)
@given(coord, coord, st.floats(-1, 1), st.floats(-1, 1))
def test_penetration_rate_is_the_directional_derivative(x, y, vx, vy):
    """Line 14 against a central difference of A23 (away from Voronoi boundaries and axes)."""
    h = 1e-7
    s_raw = abs(x) + abs(y) - L
    assume(s_raw > -EPS + 1e-4 and abs(abs(s_raw) - EPS) > 1e-4)
    assume(min(abs(x), abs(y)) > 1e-4)
    s_eff = huber_band(s_raw, EPS)[0]
    assume(abs(abs(x) - 0.5 * s_eff) > 1e-4 and abs(abs(y) - 0.5 * s_eff) > 1e-4)
    _, _, ddx, ddy = zmp_penetration_rate(x, y, vx, vy, L, EPS)
    p1 = zmp_penetration(x + h * vx, y + h * vy, L, EPS)
    p0 = zmp_penetration(x - h * vx, y - h * vy, L, EPS)
    assert ddx == pytest.approx((p1[0] - p0[0]) / (2 * h), abs=1e-5)
    assert ddy == pytest.approx((p1[1] - p0[1]) / (2 * h), abs=1e-5)


# -- Eq. 5-6 by hand --------------------------------------------------------------------------

def test_zmp_resting_level_is_at_the_origin():
    m = NOMINAL.mass
    x, y, fz = zmp_estimate(m, INERTIA, H, (0.0, 0.0, GRAVITY), (0, 0, 0), (0, 0, 0), 0.0, 0.0, 0.0)
    assert (x, y) == (0.0, 0.0)
    assert fz == pytest.approx(m * GRAVITY)


@pytest.mark.parametrize("theta_deg", [10.0, 20.0, 35.0])
def test_zmp_resting_on_an_incline_moves_downhill_by_h_tan(theta_deg):
    """Nose-down pitch θ (rotation about +y), at rest: a_imu = Rᵀ(0,0,g) = g(-sinθ, 0, cosθ);
    the centre of pressure lies h tanθ ahead (downhill), tipping at tanθ = l/h."""
    th = math.radians(theta_deg)
    sf = (-GRAVITY * math.sin(th), 0.0, GRAVITY * math.cos(th))
    x, y, _ = zmp_estimate(1.0, INERTIA, H, sf, (0, 0, 0), (0, 0, 0), 0.0, 0.0, 0.0)
    assert x == pytest.approx(H * math.tan(th))
    assert y == pytest.approx(0.0, abs=1e-15)


def test_zmp_with_thrust_and_a_lateral_ground_force():
    """Level, 4 N of rotor thrust, the ground pushes 2 N along -y at the feet: normal force
    N = mg - T; moment balance about the CoM puts the centre of pressure at y = -h F_y / N."""
    m, T, Fy = 1.0, 4.0, -2.0
    N = m * GRAVITY - T
    sf = (0.0, Fy / m, (T + N) / m)
    x, y, fz = zmp_estimate(m, INERTIA, H, sf, (0, 0, 0), (0, 0, 0), T, 0.0, 0.0)
    assert fz == pytest.approx(N)
    assert y == pytest.approx(-H * Fy / N)            # = +0.25·2/5.81 ≈ 0.0861 m
    assert y == pytest.approx(0.08606, abs=1e-5)
    assert x == 0.0


def test_zmp_rotor_torque_and_angular_acceleration_terms():
    m = 1.0
    # a 0.1 N m nose-down rotor torque at rest shifts the pressure forward by τ_y / F_z
    x, _, _ = zmp_estimate(m, INERTIA, H, (0, 0, GRAVITY), (0, 0, 0), (0, 0, 0), 0.0, 0.0, 0.1)
    assert x == pytest.approx(0.1 / (m * GRAVITY))
    # an angular acceleration α_y with no rotor torque needs a ground torque I_yy α_y
    x2, _, _ = zmp_estimate(m, INERTIA, H, (0, 0, GRAVITY), (0, 0, 0), (0, 2.0, 0), 0.0, 0.0, 0.0)
    assert x2 == pytest.approx(-NOMINAL.iyy * 2.0 / (m * GRAVITY))
    # gyroscopic term (ω × Iω)_x = (Izz - Iyy) ω_y ω_z enters y
    w = (0.0, 3.0, 4.0)
    _, y3, _ = zmp_estimate(m, INERTIA, H, (0, 0, GRAVITY), w, (0, 0, 0), 0.0, 0.0, 0.0)
    assert y3 == pytest.approx((NOMINAL.izz - NOMINAL.iyy) * 12.0 / (m * GRAVITY))


def test_zmp_fz_floor_in_free_fall():
    x, y, fz = zmp_estimate(1.0, INERTIA, H, (0.01, 0.0, 0.0), (0, 0, 0), (0, 0, 0), 0.0, 0.0, 0.0)
    assert fz == 0.0
    assert math.isfinite(x) and x == pytest.approx(-H * 0.01 / 1e-5)


@settings(max_examples=200, deadline=None)
@given(coord, coord)
def test_restoring_torque_moves_the_quasistatic_zmp_inward(x, y):
    """Line 32 (sign read for FLU): the torque, fed back through Eq. 5-6 as rotor torque, moves
    the ZMP against the penetration: Δ = (τ_y, -τ_x)/F_z has Δ·d < 0."""
    assume(abs(x) + abs(y) - L > EPS)
    ex, ey, dx, dy, *_ = zmp_error(x, y, 0.0, 0.0, L, DEFAULTS)
    tx, ty = zmp_restoring_torque(ex, ey, 1.7, 1.7, 1.0, L)
    sf = (0.0, 0.0, GRAVITY)
    x0, y0, _ = zmp_estimate(1.0, INERTIA, H, sf, (0, 0, 0), (0, 0, 0), 0.0, 0.0, 0.0)
    x1, y1, _ = zmp_estimate(1.0, INERTIA, H, sf, (0, 0, 0), (0, 0, 0), 0.0, tx, ty)
    assert (x1 - x0) * dx + (y1 - y0) * dy < 0.0


# -- Barrier, rational expansion, compressor, line 46 -----------------------------------------

def test_tanh_barrier_and_guard():
    beta = DEFAULTS["BETA_ZMP"]
    assert tanh_barrier(-EPS / 2, beta, EPS) == (0.0, beta)        # centre s_center = -ε/2
    assert tanh_barrier(10.0, beta, EPS) == (1.0, 0.0)             # early-exit guard
    assert tanh_barrier(-10.0, beta, EPS) == (-1.0, 0.0)
    s = 0.003
    fd = (tanh_barrier(s + 1e-8, beta, EPS)[0] - tanh_barrier(s - 1e-8, beta, EPS)[0]) / 2e-8
    assert fd == pytest.approx(tanh_barrier(s, beta, EPS)[1], rel=1e-6)


@settings(max_examples=100, deadline=None)
@given(st.floats(0.01, 1.0), st.floats(0.001, 2.0))
def test_rational_gain_expansion(g_nom, d):
    k, a = DEFAULTS["K_INV_COMP"], DEFAULTS["ALPHA_ZMP"]
    g, dg_dn, dg_dd = rational_gain_expansion(g_nom, d, k, a)
    eta = g_nom * d * k
    assert g == pytest.approx(g_nom * math.sqrt(1 + (eta ** 3 / (eta ** 2 + 3 * a)) ** 2))
    assert g >= g_nom
    h = 1e-6
    assert dg_dd == pytest.approx((rational_gain_expansion(g_nom, d + h, k, a)[0]
                                   - rational_gain_expansion(g_nom, d - h, k, a)[0]) / (2 * h),
                                  rel=1e-4, abs=1e-6)
    assert dg_dn == pytest.approx((rational_gain_expansion(g_nom + h, d, k, a)[0]
                                   - rational_gain_expansion(g_nom - h, d, k, a)[0]) / (2 * h),
                                  rel=1e-4, abs=1e-6)


def test_kinetic_shock_compressor():
    cb, cm, kk = DEFAULTS["C_BASE"], DEFAULTS["C_MAX"], DEFAULTS["K_KIN"]
    assert kinetic_shock_compressor(0.5, 0.5, kk, cb, cm) == cb           # soft: E_k < 1
    ek = (9.0 + 25.0) * kk                                                 # 3 m/s, 5 rad/s
    assert kinetic_shock_compressor(9.0, 25.0, kk, cb, cm) == pytest.approx(cb * ek ** 0.25)
    assert kinetic_shock_compressor(1e4, 0.0, kk, cb, cm) == cm            # capped


def test_vertical_error_projection_commands_the_vacuum_through_eq8():
    kpz, knn, g = 1.15 * 1.7875, 20.0, GRAVITY
    e = vertical_error_projection(5.0, g, 0.75, kpz, knn)
    assert knn * kpz * e == pytest.approx(-(5.0 + 0.75 * g))


# -- Subsystem 2 and the step -----------------------------------------------------------------

def test_phase_latch_follows_lines_24_to_29():
    latch = PhaseLatch(n_solid=5, d_align=0.005)
    seq = [((1, 0.02), False),   # one leg, misaligned: Mode 1
           ((1, 0.001), True),   # aligned: engage
           ((2, 0.05), True),    # latched: stays
           ((0, 0.0), False),    # airborne: reset
           ((2, 0.0), True)]
    for (n, d), want in seq:
        assert latch.update(n, d) is want
    for _ in range(4):
        assert latch.update(3, 0.0) is True      # c_solid 1..4
    assert latch.update(4, 0.0) is False         # c_solid = 5 resets
    assert PhaseLatch(enabled=False).update(1, 0.0) is False


def _step(z, switches, sf, thrust=0.0):
    return z.step(switches, sf, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 1.0, INERTIA,
                  thrust, 0.0, 0.0, 1.7, 1.7, -17.7, GRAVITY, 1.15, 16.43)


def test_anchoring_modes_and_reverse_idle_hinge():
    z = ZmpAnchoring(NOMINAL, DEFAULTS)
    one = (True, False, False, False)
    # x = h tan 0.9 ≈ 0.32 m with F_z = 4 g cos 0.9 ≈ 24 N (a touchdown's force spike)
    sf_out = (-4 * GRAVITY * math.sin(0.9), 0.0, 4 * GRAVITY * math.cos(0.9))
    # first contact with valid estimates (F_z >= ZMP_FZ_START, twice): the filter starts there,
    # outside the polygon -> Mode 1 (Search & Align) with a nose-up restoring torque
    _step(z, one, sf_out)
    assert not z.started and z.mode == MODE_SEARCH_ALIGN and not z.latch.snap
    tx, ty, e_pz, hold_vz, fixed = _step(z, one, sf_out)
    assert z.mode == MODE_SEARCH_ALIGN and not z.latch.snap and fixed is None and not hold_vz
    assert z.x_zmp == z.x_raw == pytest.approx(H * math.tan(0.9)) and z.d_norm > 0.05
    assert ty < 0.0 and tx == pytest.approx(0.0, abs=1e-9)
    assert e_pz < 0.0
    for _ in range(1500):                       # stays in Mode 1 while the ZMP is outside
        _step(z, one, sf_out)
    assert z.mode == MODE_SEARCH_ALIGN
    _step(z, (False,) * 4, (0.0, 0.0, 0.0))     # a bounce (N_legs = 0, no force): it stops
    assert not z.latch.snap and z.mode == MODE_SEARCH_ALIGN and not z.started
    # level and centred with two legs (valid twice): aligned -> latch -> snap, hinge on legs 1, 2
    z2 = ZmpAnchoring(NOMINAL, DEFAULTS)
    for _ in range(2):
        tx, ty, e_pz, hold_vz, fixed = _step(z2, (True, True, False, False), (0.0, 0.0, GRAVITY))
    assert z2.mode == MODE_SNAP and hold_vz and (tx, ty) == (0.0, 0.0)
    f_idle = -NOMINAL.k_b_rev * DEFAULTS["OMEGA_ANTI_SLIP"] ** 2
    assert fixed[0] == pytest.approx(f_idle) and fixed[1] == pytest.approx(f_idle)
    assert np.isnan(fixed[2]) and np.isnan(fixed[3])
    # full contact for 5 cycles: perch, latch released, no hinge
    for _ in range(5):
        out = _step(z2, (True, True, True, False), (0.0, 0.0, GRAVITY))
    assert z2.mode == MODE_PERCH and out[4] is None and not z2.latch.snap
    # the vacuum magnitudes of lines 35/39/42 through line 46
    a_dn = 17.7
    assert z2.a_vac == pytest.approx(a_dn * DEFAULTS["C_MAX"])


@pytest.mark.parametrize("kernel", [True, False])
def test_the_zmp_filter_starts_at_the_first_valid_estimate(kernel):
    """Alg. 1's initial unlocked state: below ZMP_FZ_START the ZMP is unknown (no torque, no
    alignment, so no latch); the first estimate with F_z >= ZMP_FZ_START is the filter's start
    (not (0, 0)); N_legs = 0 stops it and the next touchdown starts it afresh."""
    from autopilot.control.zmp import ZmpAnchoringReference
    z = (ZmpAnchoring if kernel else ZmpAnchoringReference)(NOMINAL, DEFAULTS)
    one = (False, False, True, False)           # leg 3, at (-l, 0)
    fz0 = DEFAULTS["ZMP_FZ_START"]
    weak = (0.0, 0.0, 0.5 * fz0)                # F_z = m̂ a_z = half the threshold
    for _ in range(3):
        tx, ty, _, hold_vz, fixed = _step(z, one, weak)
        assert z.mode == MODE_SEARCH_ALIGN and not z.latch.snap and not z.started
        assert (tx, ty, z.d_norm, z.x_zmp) == (0.0, 0.0, 0.0, 0.0) and fixed is None
    # loaded at the foot: the raw ZMP is at x = -h tan 0.8 ≈ -0.26 m, past the vertex
    k = 1.2 * fz0 / (GRAVITY * math.cos(0.8))   # F_z = 1.2 ZMP_FZ_START
    sf = (k * GRAVITY * math.sin(0.8), 0.0, k * GRAVITY * math.cos(0.8))
    _step(z, one, sf)
    assert not z.started and z.mode == MODE_SEARCH_ALIGN       # one valid estimate: not yet
    _step(z, one, sf)
    assert z.started and z.x_zmp == z.x_raw == pytest.approx(-H * math.tan(0.8))
    assert z.vx_zmp == 0.0 and z.d_norm > DEFAULTS["D_ALIGN"]
    assert z.mode == MODE_SEARCH_ALIGN and not z.latch.snap
    _step(z, (False,) * 4, sf)                   # the switch flickers, the force stays: runs on
    assert z.started and z.x_zmp != 0.0
    _step(z, (False,) * 4, weak)                 # airborne: stopped
    assert not z.started and z.x_zmp == 0.0
    # back down, centred (level): starts at the centre, aligned -> Mode 2 (snap)
    for _ in range(2):
        _step(z, one, (0.0, 0.0, 1.2 * fz0))
    assert z.started and z.x_zmp == pytest.approx(0.0) and z.mode == MODE_SNAP


def test_anchoring_without_latch_never_hinges():
    z = ZmpAnchoring(NOMINAL, DEFAULTS, phase_latch=False)
    for _ in range(10):
        out = _step(z, (True, True, False, False), (0.0, 0.0, GRAVITY))
        assert out[4] is None and z.mode == MODE_SEARCH_ALIGN


_v3 = st.tuples(*[st.floats(-3.0, 3.0)] * 3)
_zmp_cycle_inputs = st.tuples(
    st.tuples(*[st.booleans()] * 4), st.tuples(st.floats(-20, 20), st.floats(-20, 20), st.floats(-5, 40)),
    _v3, _v3, _v3, st.floats(0.6, 1.6), st.floats(0.0, 25.0), st.floats(-0.5, 0.5),
    st.floats(-0.5, 0.5), st.floats(5.0, 40.0))


@settings(max_examples=150, deadline=None)
@given(st.lists(_zmp_cycle_inputs, min_size=1, max_size=60), st.booleans(),
       st.sampled_from([0.127, 0.01]))
def test_kernel_computes_the_reference_anchoring(seq, latch, td_h):
    """`ZmpAnchoring` (the kernel `_zmp_cycle`) against `ZmpAnchoringReference` over random
    contact-phase sequences (switch patterns, IMU, commands), with and without the latch and
    with a FHAN fast enough to leave the support polygon: the same torques, e_pz, hold, hinge
    and telemetry, bit for bit."""
    from autopilot.control.zmp import ZmpAnchoring, ZmpAnchoringReference

    prm = {**DEFAULTS, "ZMP_TD_H": td_h}
    ker = ZmpAnchoring(NOMINAL, prm, phase_latch=latch)
    ref = ZmpAnchoringReference(NOMINAL, prm, phase_latch=latch)
    inertia = (NOMINAL.ixx, NOMINAL.iyy, NOMINAL.izz)
    for sw, f, g, v, w, m, ft, tx, ty, knn in seq:
        args = (sw, f, g, v, w, m, inertia, ft, tx, ty, 1.7, 1.7, -17.7, 9.81, 1.15 * 1.7875, knn)
        a, b = ker.step(*args), ref.step(*args)
        assert a[:4] == b[:4]
        assert (a[4] is None) == (b[4] is None)
        if a[4] is not None:
            np.testing.assert_array_equal(a[4], b[4])
        for name in ("x_raw", "y_raw", "f_z", "x_zmp", "y_zmp", "vx_zmp", "vy_zmp", "d_x", "d_y",
                     "d_norm", "s_raw", "g_zmp", "e_x", "e_y", "mode", "n_legs", "a_vac"):
            assert getattr(ker, name) == getattr(ref, name), name
        assert ker.latch.snap == ref.latch.snap and ker.latch.c_solid == ref.latch.c_solid
        assert ker.started == ref.started and ker.n_valid == ref.n_valid
