"""Control allocation (§2.3.4, App. B.3) against the paper's matrix, rotor physics and an
independent bounded least-squares solver (scipy.optimize.lsq_linear, used only here)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.optimize import lsq_linear

from autopilot.control.allocation import (
    Allocator, allocate, beta_act, wrench_from_thrust, yaw_coefficients,
)
from landing_contract.airframe import NOMINAL as AF, thrust_from_speed

SIGNS = st.lists(st.sampled_from([-1.0, 1.0]), min_size=4, max_size=4).map(np.array)
ALLOC = Allocator(AF)
ALLOC_QP = Allocator(AF, analytic_bounding=False)   # every infeasible demand goes to OSQP


def test_beta_act_all_forward_is_eq_a17():
    l, c = AF.arm, AF.k_tau / AF.k_b
    expected = np.array([[1, 1, 1, 1], [0, -l, 0, l], [-l, 0, l, 0], [-c, c, -c, c]], float)
    np.testing.assert_allclose(beta_act(np.ones(4), AF), expected, rtol=1e-15)


@pytest.mark.parametrize("omega", [300.0, -300.0])
def test_yaw_row_matches_rotor_physics_in_both_directions(omega):
    # A rotor turning with angular velocity s_nom·Ω about +z feels an aerodynamic drag torque
    # opposing that rotation; the motor's reaction on the airframe is its opposite:
    # τ_z = -s_nom·sgn(Ω)·k_τ(dir)·Ω². Thrust is Eq. 2. Reversing flips both.
    for i, s_nom in enumerate(AF.spin):
        k_tau = AF.k_tau if omega > 0 else AF.k_tau_rev
        tau_phys = -s_nom * math.copysign(1.0, omega) * k_tau * omega**2
        F = float(thrust_from_speed(omega, AF))
        coeff = yaw_coefficients(np.full(4, math.copysign(1.0, omega)), AF)[i]
        assert coeff * F == pytest.approx(tau_phys, rel=1e-12)


@settings(max_examples=200, deadline=None)
@given(st.floats(-20, 40), st.floats(-3, 3), st.floats(-3, 3), st.floats(-0.5, 0.5), SIGNS)
def test_closed_form_inverse_equals_dense_solve(T, tx, ty, tz, s):
    al = Allocator(AF, signs="measured")
    F, _ = al._inverse(T, tx, ty, tz, [int(v) for v in s])
    np.testing.assert_allclose(F, np.linalg.solve(beta_act(s, AF), [T, tx, ty, tz]),
                               rtol=1e-9, atol=1e-9)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(AF.f_min, AF.f_max), min_size=4, max_size=4), SIGNS)
def test_forward_of_inverse_reproduces_feasible_demands(F_true, s_pred):
    # Any F within the limits gives a feasible U; whatever sign prediction is passed, the
    # allocation must find the self-consistent F and reproduce U.
    F_true = np.array(F_true)
    U = wrench_from_thrust(F_true, AF)
    out = ALLOC.allocate(U, s_pred)
    assert not out.used_qp and not out.saturated
    np.testing.assert_allclose(wrench_from_thrust(out.thrust, AF), U, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(out.thrust, F_true, atol=1e-8)     # the map is one-to-one
    assert np.all(out.thrust >= AF.f_min) and np.all(out.thrust <= AF.f_max)


def _weighted_problem(al, signs, U):
    B = beta_act(np.array(signs, float), AF)
    wh = np.sqrt(al.w)
    return wh[:, None] * B, wh * U


def _cost(A, b, F):
    return float(np.sum((A @ F - b) ** 2))


@settings(max_examples=150, deadline=None)
@given(st.floats(-30, 60), st.floats(-4, 4), st.floats(-4, 4), st.floats(-0.6, 0.6), SIGNS,
       st.sampled_from(["bounded", "qp"]))
def test_infeasible_demands_get_the_closest_feasible_wrench(T, tx, ty, tz, s_pred, path):
    al = ALLOC if path == "bounded" else ALLOC_QP
    U = np.array([T, tx, ty, tz])
    F0, s0 = al._inverse(T, tx, ty, tz, [int(v) for v in s_pred])
    assume(min(F0) < AF.f_min or max(F0) > AF.f_max)               # infeasible within limits
    out = al.allocate(U, s_pred)
    F = out.thrust
    assert np.all(F >= AF.f_min) and np.all(F <= AF.f_max)          # every rotor bound, exactly
    assert out.saturated
    if path == "qp":
        assert out.used_qp
    A, b = _weighted_problem(al, out.signs, U)
    lo, hi = out.bounds                      # [f_min, f_max], or 0 on a sign-confined rotor
    assert np.all((lo == AF.f_min) | (lo == 0.0)) and np.all((hi == AF.f_max) | (hi == 0.0))
    ref = lsq_linear(A, b, bounds=(lo, hi), method="bvls", tol=1e-14)
    assert _cost(A, b, F) <= _cost(A, b, ref.x) * (1 + 1e-7) + 1e-10
    np.testing.assert_allclose(F, ref.x, atol=1e-5)
    # the pattern is self-consistent, so the residual is the nominal model's true wrench error
    np.testing.assert_allclose(out.residual, wrench_from_thrust(F, AF) - U, atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(st.floats(-20, 30), st.floats(-2, 2), st.floats(-2, 2), st.floats(-0.3, 0.3),
       st.lists(st.booleans(), min_size=4, max_size=4), st.sampled_from(["bounded", "qp"]))
def test_grounded_rotor_bypass_keeps_held_values_exactly(T, tx, ty, tz, grounded, path):
    assume(any(grounded) and not all(grounded))
    al = ALLOC if path == "bounded" else ALLOC_QP
    f_idle = float(thrust_from_speed(-174.1, AF))                   # Ω_anti_slip reverse idle
    fixed = np.where(grounded, f_idle, np.nan)
    U = np.array([T, tx, ty, tz])
    out = al.allocate(U, np.ones(4), fixed)
    held = np.array(grounded)
    assert np.all(out.thrust[held] == f_idle)                       # bit-exact
    free = ~held
    assert np.all(out.thrust[free] >= AF.f_min) and np.all(out.thrust[free] <= AF.f_max)
    # the free rotors are the bounded weighted LS optimum with the held wrench moved to the RHS
    A, b = _weighted_problem(al, out.signs, U)
    rhs = b - A[:, held] @ out.thrust[held]
    lo, hi = out.bounds[0][free], out.bounds[1][free]
    ref = lsq_linear(A[:, free], rhs, bounds=(lo, hi), method="bvls", tol=1e-14)
    np.testing.assert_allclose(out.thrust[free], ref.x, atol=1e-5)
    np.testing.assert_allclose(out.residual, wrench_from_thrust(out.thrust, AF) - U, atol=1e-12)


def test_all_rotors_held():
    fixed = np.array([-0.5, -0.6, -0.7, -0.8])
    out = ALLOC.allocate(np.array([10.0, 0.0, 0.0, 0.0]), np.ones(4), fixed)
    np.testing.assert_array_equal(out.thrust, fixed)


def test_pure_yaw_demand_uses_reverse_rotors_consistently():
    out = ALLOC.allocate(np.array([0.0, 0.0, 0.0, 0.1]), np.ones(4))
    assert out.signs == (-1, 1, -1, 1)
    np.testing.assert_allclose(wrench_from_thrust(out.thrust, AF), [0, 0, 0, 0.1], atol=1e-12)


def test_osqp_is_set_up_once_per_sign_pattern():
    al = Allocator(AF, analytic_bounding=False)
    rng = np.random.default_rng(0)
    for _ in range(50):
        U = np.array([40.0 + rng.uniform(0, 5), rng.uniform(-3, 3), rng.uniform(-3, 3), 0.0])
        al.allocate(U, np.ones(4))
    assert al.qp_calls >= 50
    assert len(al._solvers) <= 2


def test_module_allocate_reuses_one_allocator_and_survives_nan():
    a = allocate(np.array([9.81, 0, 0, 0]), np.ones(4), AF)
    np.testing.assert_allclose(a.thrust, 9.81 / 4)
    b = allocate(np.array([np.nan, 0, 0, 0]), np.ones(4), AF)
    assert np.all(np.isfinite(b.thrust))


@settings(max_examples=150, deadline=None)
@given(st.floats(0.0, 40.0), st.floats(-3, 3), st.floats(-3, 3), st.floats(-0.3, 0.3),
       st.floats(0.0, 2.0))
def test_forward_idle_lower_bound_is_respected(T, tx, ty, tz, f_low):
    """`f_low` (the airborne forward idle, proposed's F_IDLE) replaces f_min for the free rotors:
    no reverse thrust in flight, and a feasible demand is still met exactly."""
    out = ALLOC.allocate(np.array([T, tx, ty, tz]), np.ones(4), f_low=f_low)
    assert np.all(out.thrust >= f_low - 1e-9) and np.all(out.thrust <= AF.f_max + 1e-9)
    F = ALLOC.allocate(np.array([T, tx, ty, tz]), np.ones(4)).thrust
    if np.all(F >= f_low + 1e-6):                      # inside the narrower box: same answer
        np.testing.assert_allclose(out.thrust, F, atol=1e-6)


def test_weights_put_roll_and_pitch_before_a_saturated_collective():
    """ALLOC_W_RP (proposed, airborne): with u1 beyond 4 f_max the roll torque is still met;
    with equal weights it is traded away against the collective."""
    U = np.array([4 * AF.f_max + 5.0, 1.0, 0.0, 0.0])
    rp_first = Allocator(AF, weights=(1.0, 100.0, 100.0, 1.0)).allocate(U, np.ones(4), f_low=0.3)
    equal = Allocator(AF).allocate(U, np.ones(4), f_low=0.3)
    assert wrench_from_thrust(rp_first.thrust, AF)[1] > 0.95      # (yaw, weight 1, gives way)
    assert wrench_from_thrust(equal.thrust, AF)[1] < 0.1           # all four at f_max


@given(st.integers(1, 4), st.integers(0, 2**32 - 1))
@settings(max_examples=200, deadline=None)
def test_small_spd_solve_matches_numpy(n, seed):
    """The unrolled eliminations of the bounded step solve N x = g for any SPD N (n <= 4)."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n))
    N = A @ A.T + n * np.eye(n)
    g = rng.normal(size=n)
    x = Allocator._spd_solve(N.tolist(), g.tolist())
    np.testing.assert_allclose(x, np.linalg.solve(N, g), rtol=1e-9, atol=1e-12)


@settings(max_examples=150, deadline=None)
@given(st.floats(-10.0, 30.0), st.floats(-3, 3), st.floats(-3, 3), st.floats(-0.3, 0.3),
       st.tuples(*[st.sampled_from([-1, 1])] * 4))
def test_per_rotor_direction_bounds_give_the_bounded_optimum(T, tx, ty, tz, d):
    """Per-rotor bounds (proposed's F_REV_HYST: each rotor confined to one spin direction,
    forward [idle, f_max] or reverse [f_min, -idle]): every bound holds, the yaw row uses the
    confined directions, and F is the weighted least-squares optimum over that box."""
    idle = 0.2
    lo = np.array([idle if di > 0 else AF.f_min for di in d])
    hi = np.array([AF.f_max if di > 0 else -idle for di in d])
    U = np.array([T, tx, ty, tz])
    out = ALLOC.allocate(U, d, f_low=lo, f_high=hi)
    F = out.thrust
    assert np.all(F >= lo - 1e-9) and np.all(F <= hi + 1e-9)
    assert out.signs == tuple(d)
    A, b = _weighted_problem(ALLOC, d, U)
    ref = lsq_linear(A, b, bounds=(lo, hi), method="bvls", tol=1e-14)
    assert _cost(A, b, F) <= _cost(A, b, ref.x) * (1 + 1e-7) + 1e-10
    np.testing.assert_allclose(out.residual, wrench_from_thrust(F, AF) - U, atol=1e-9)


def test_inverse_is_the_unbounded_analytic_stage():
    U = np.array([2.0, 0.5, -1.5, 0.05])                 # wants reverse thrust somewhere
    F = ALLOC.inverse(U)
    np.testing.assert_allclose(wrench_from_thrust(np.array(F), AF), U, atol=1e-9)
    assert min(F) < 0.0


_held = st.one_of(st.none(), st.lists(st.one_of(st.just(math.nan), st.floats(AF.f_min, AF.f_max)),
                                      min_size=4, max_size=4).map(np.array))
_dirs = st.tuples(*[st.sampled_from([-1, 1])] * 4)


@settings(max_examples=400, deadline=None)
@given(st.floats(-15.0, 40.0), st.floats(-4, 4), st.floats(-4, 4), st.floats(-0.5, 0.5),
       st.tuples(*[st.sampled_from([-1, 1])] * 4), _held,
       st.sampled_from(["range", "idle", "land", "dirs"]), _dirs, st.booleans())
def test_kernel_stages_compute_the_reference_allocation(T, tx, ty, tz, s, fixed, bounds, d,
                                                        weighted):
    """`allocate_lists` (the kernel `_allocate_cycle`, OSQP through `_allocate`) against
    `_allocate` (the readable stages) on random demands, sign predictions, held rotors and each
    kind of bound proposed uses: the same thrusts, QP use and saturation, bit for bit."""
    w = (1.0, 100.0, 100.0, 1.0) if weighted else (1.0, 0.1, 0.1, 0.01)
    ker, ref = Allocator(AF, weights=w), Allocator(AF, weights=w)
    if bounds == "dirs":
        args = ([0.2 if di > 0 else -3.3 for di in d], [AF.f_max if di > 0 else -0.2 for di in d])
    else:
        args = ({"range": None, "idle": 0.2, "land": -3.3}[bounds],)
    U = (T, tx, ty, tz)
    F, qp, sat = ker.allocate_lists(U, list(s), fixed, *args)
    F_r, qp_r, sat_r, *_ = ref._allocate(U, list(s), fixed, *args)
    assert F == F_r and qp == qp_r and sat == sat_r
