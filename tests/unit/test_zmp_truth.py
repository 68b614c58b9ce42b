"""Ground-truth ZMP (Eq. A20–A22) against statics, the CoM's projection along gravity, and
the centre of pressure of a known contact force on a rigid body in arbitrary motion."""
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from sitl.zmp_truth import F_Z_FLOOR, true_zmp

G = 9.81
L = H = 0.24

floats = lambda lo, hi: st.floats(lo, hi, allow_nan=False, allow_infinity=False)
vec3 = lambda lo, hi: st.tuples(floats(lo, hi), floats(lo, hi), floats(lo, hi)).map(np.array)


def _inertia(seed):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(3, 3)) * 0.002
    return np.diag([0.011, 0.011, 0.020]) + a @ a.T          # symmetric positive definite


@settings(max_examples=100, deadline=None)
@given(mass=floats(0.9, 1.1), cx=floats(-0.12, 0.12), cy=floats(-0.12, 0.12),
       cz=floats(-0.06, 0.0), seed=st.integers(0, 10 ** 6))
def test_resting_still_on_flat_ground_the_zmp_is_under_the_com(mass, cx, cy, cz, seed):
    z = true_zmp(mass, _inertia(seed), np.array([cx, cy, cz]), np.zeros(3), np.zeros(3),
                 np.array([0.0, 0.0, G]), np.zeros(4), L, H)
    assert z.x == pytest.approx(cx, abs=1e-12) and z.y == pytest.approx(cy, abs=1e-12)
    assert z.f_grf[2] == pytest.approx(mass * G)


@settings(max_examples=100, deadline=None)
@given(roll=floats(-0.8, 0.8), pitch=floats(-0.8, 0.8), c=vec3(-0.12, 0.12))
def test_resting_on_an_incline_the_zmp_is_the_com_projected_along_gravity(roll, pitch, c):
    # motors off, body tilted by (roll, pitch), at rest: specific force +g along world z
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    up_b = np.array([-sp, sr * cp, cr * cp])                 # R_eᵇ e3 for Z-Y-X angles
    z = true_zmp(1.0, _inertia(0), c, np.zeros(3), np.zeros(3), G * up_b, np.zeros(4), L, H)
    # the ground carries the weight along the vertical through the CoM: where that line
    # meets the leg plane z = −H is the ZMP (the tipping criterion of a body at rest)
    t = (c[2] + H) / up_b[2]
    expected = c - t * up_b
    assert z.x == pytest.approx(expected[0], abs=1e-9)
    assert z.y == pytest.approx(expected[1], abs=1e-9)


@settings(max_examples=200, deadline=None)
@given(px=floats(-0.3, 0.3), py=floats(-0.3, 0.3), fgrf=vec3(-5.0, 5.0), fz=floats(1.0, 60.0),
       thrust=vec3(-3.0, 8.0), t4=floats(-3.0, 8.0), c=vec3(-0.12, 0.12),
       w=vec3(-5.0, 5.0), seed=st.integers(0, 10 ** 6))
def test_zmp_is_the_centre_of_pressure_of_a_point_contact_in_any_motion(
        px, py, fgrf, fz, thrust, t4, c, w, seed):
    """Build a consistent rigid-body state from Newton–Euler with one contact force at a known
    point of the leg plane, then recover that point."""
    mass, inertia = 1.03, _inertia(seed)
    f = np.array([*thrust, t4])
    hubs = np.array([[L, 0, 0], [0, -L, 0], [-L, 0, 0], [0, L, 0]], float)
    contact = np.array([px, py, -H])
    grf = np.array([fgrf[0], fgrf[1], fz])
    forces = [(hubs[i], np.array([0.0, 0.0, f[i]])) for i in range(4)] + [(contact, grf)]
    a_c = sum(fv for _, fv in forces) / mass                 # proper acceleration of the CoM
    moment_c = sum(np.cross(r - c, fv) for r, fv in forces)  # about the true CoM
    w_dot = np.linalg.solve(inertia, moment_c - np.cross(w, inertia @ w))
    a_o = a_c - np.cross(w_dot, c) - np.cross(w, np.cross(w, c))
    z = true_zmp(mass, inertia, c, w, w_dot, a_o, f, L, H)
    assert z.x == pytest.approx(px, abs=1e-9) and z.y == pytest.approx(py, abs=1e-9)
    np.testing.assert_allclose(z.f_grf, grf, atol=1e-9)


def test_denominator_floor_in_free_fall():
    z = true_zmp(1.0, _inertia(1), np.array([0.05, 0.0, 0.0]), np.zeros(3), np.zeros(3),
                 np.array([0.0, 0.0, 0.0]), np.zeros(4), L, H)   # free fall: no reaction at all
    assert z.f_grf[2] == 0.0 and math.isfinite(z.x) and math.isfinite(z.y)
    z = true_zmp(1.0, _inertia(1), np.zeros(3), np.zeros(3), np.array([0.0, 1.0, 0.0]),
                 np.zeros(3), np.zeros(4), L, H)
    assert z.x == pytest.approx(-z.tau_o[1] / F_Z_FLOOR)


def test_the_leg_plane_is_where_the_feet_touch():
    from landing_contract.airframe import NOMINAL
    from sitl.zmp_truth import contact_plane_depth
    assert contact_plane_depth(NOMINAL) == pytest.approx(NOMINAL.h_com + NOMINAL.leg_radius)
    assert contact_plane_depth(NOMINAL.with_overrides(h_com=0.3, leg_radius=0.02)) == pytest.approx(0.32)


@pytest.mark.parametrize("incline", [0.0, 20.0, 30.0])
def test_true_zmp_of_a_resting_vehicle_is_the_centre_of_pressure_bullet_reports(incline):
    """At rest, the ZMP is the centre of pressure of the contact normal forces on the surface
    the feet touch (the friction forces lie in that plane and have no moment about it)."""
    import pybullet as pb

    from landing_contract.scenario import PLANT_EFFECTS, defaults, merge
    from sitl.plant import VehicleModel
    co = [0.05, -0.03, -0.03]
    m = VehicleModel(merge(defaults(), {"world": {"incline_deg": incline}, "plant": {
        "effects": {k: False for k in PLANT_EFFECTS}, "com_offset": co}}))
    m.place_on_platform()
    for _ in range(500):
        m.step(np.zeros(4), False)
    m.sense()
    s, w = m.state, m.world
    cps = pb.getContactPoints(bodyA=w.body, bodyB=w.platform, physicsClientId=w.cid)
    f = np.array([c[9] for c in cps])
    on_surface = np.array([c[6] for c in cps])                     # contact points on the platform
    cop = s.R.T @ (f @ on_surface / f.sum() - s.p)                  # body axes, from O
    assert cop[2] == pytest.approx(-0.25, abs=2e-4)                 # the plane the feet touch
    assert m.zmp.x == pytest.approx(cop[0], abs=2e-4) and m.zmp.y == pytest.approx(cop[1], abs=2e-4)
    m.close()
