"""The plant against analytic physics: free fall, hover thrust, the friction angle."""
import math

import numpy as np
import pytest

from landing_contract.airframe import GRAVITY, NOMINAL, speed_from_thrust, thrust_from_speed
from landing_contract.scenario import defaults
from sitl.world import SURFACES, Plant, World


def world(**over) -> World:
    return World({**defaults()["world"], **over}, Plant.nominal(NOMINAL))


def test_free_fall_matches_half_g_t_squared():
    w = world()
    p0 = np.array([0.0, 0.0, 20.0])
    w.set_pose(p0, np.eye(3))
    n = 1500
    for _ in range(n):
        w.step()
    p, _ = w.pose()
    t = n * w.dt
    fallen = p0[2] - p[2]
    assert fallen == pytest.approx(0.5 * GRAVITY * t * t, rel=0.01)
    w.close()


def test_free_fall_with_com_offset_does_not_rotate():
    w = World(defaults()["world"], Plant(NOMINAL, 1.0, NOMINAL.inertia.copy(), np.array([0.08, -0.05, -0.03])))
    w.set_pose(np.array([0.0, 0.0, 20.0]), np.eye(3))
    for _ in range(500):
        w.step()
    _, R = w.pose()
    v, omega = w.velocities(R)
    assert np.allclose(R, np.eye(3), atol=1e-9) and np.allclose(omega, 0.0, atol=1e-9)
    assert v[2] == pytest.approx(-GRAVITY * 0.5, rel=0.01)
    w.close()


def test_eq2_hover_thrust_is_mg_over_4_per_rotor():
    # Eq. 2 by hand: F = k_b Ω², so hover needs Ω = sqrt(m g / (4 k_b)) on every rotor
    omega = math.sqrt(NOMINAL.mass * GRAVITY / (4 * NOMINAL.k_b))
    assert speed_from_thrust(NOMINAL.mass * GRAVITY / 4, NOMINAL) == pytest.approx(omega)
    assert thrust_from_speed(-omega, NOMINAL) == pytest.approx(-NOMINAL.k_b_rev * omega ** 2)
    w = world()
    w.set_pose(np.array([0.0, 0.0, 10.0]), np.eye(3))
    thrust = thrust_from_speed(np.full(4, omega), NOMINAL)
    assert np.allclose(thrust, NOMINAL.mass * GRAVITY / 4)
    for _ in range(1000):
        p, R = w.pose()
        w.apply_rotor_wrench(thrust, np.zeros(4), R, p)
        w.step()
    p, R = w.pose()
    v, _ = w.velocities(R)
    assert abs(p[2] - 10.0) < 1e-6 and np.linalg.norm(v) < 1e-6
    w.close()


@pytest.mark.parametrize("friction", ["high", "low"])
@pytest.mark.parametrize("side", [-1, +1])
def test_unpowered_vehicle_sticks_below_and_slides_above_friction_angle(friction, side):
    mu_s = SURFACES[friction]["mu_s"]
    angle = math.degrees(math.atan(mu_s)) + side * 2.0      # 2° either side of atan(μ_s)
    w = world(incline_deg=angle, friction=friction)
    w.place_on_platform()
    p0, _ = w.pose()
    for _ in range(1000):
        w.step()
    p, R = w.pose()
    moved = float(np.linalg.norm(p - p0))
    c = w.contacts(R, p)
    assert c.on_platform, "the vehicle must stay on the platform surface"
    if side < 0:
        assert moved < 2e-3, f"tan α < μ_s at {angle:.1f}°: must stick, moved {moved:.4f} m"
    else:
        # sliding from rest: s = ½ g (sin α − μ cos α) t² is small near the friction angle
        assert moved > 0.02, f"tan α > μ_s at {angle:.1f}°: must slide, moved {moved:.4f} m"
    w.close()


def test_resting_leg_forces_carry_the_weight_normal_component():
    w = world(incline_deg=20.0)
    w.place_on_platform()
    for _ in range(500):
        w.step()
    p, R = w.pose()
    c = w.contacts(R, p)
    assert c.f_n.sum() == pytest.approx(NOMINAL.mass * GRAVITY * math.cos(math.radians(20.0)), rel=0.02)
    w.close()


@pytest.mark.parametrize("incline", [0.0, 10.0, 35.0, 60.0, 75.0])
def test_default_platform_stands_clear_of_the_ground(incline):
    """The default platform height keeps the whole tilted platform above the ground (a fixed
    height sank the downhill half of a steep platform into it): Bullet's AABB of the platform
    box starts PLATFORM_CLEARANCE above z = 0 (0.5 m centre height at gentle inclines)."""
    import pybullet as pb

    from landing_contract.scenario import PLATFORM_CLEARANCE
    w = world(incline_deg=incline)
    lo, _hi = pb.getAABB(w.platform, physicsClientId=w.cid)
    assert lo[2] >= PLATFORM_CLEARANCE - 0.01 or w.platform_center[2] == pytest.approx(0.5)
    assert lo[2] > 0.0
    # an explicit height is used as given
    assert world(incline_deg=incline, platform_height=0.4).platform_center[2] == pytest.approx(0.4)


def test_a_moment_the_feet_can_hold_does_not_move_a_resting_vehicle():
    """Reverse thrust on a vehicle whose CoM is off its geometric centre pitches it onto its
    feet, which hold it; Bullet's friction rows, which do not see an applied external torque,
    let such a moment slip the feet every step (a steady 0.025 m/s creep) unless the moment
    enters as an angular-velocity increment before the solve."""
    w = World({**defaults()["world"], "incline_deg": 10.0},
              Plant(NOMINAL, 1.0, NOMINAL.inertia.copy(), np.array([0.08, -0.05, -0.03])))
    w.place_on_platform()
    for _ in range(300):
        w.step()
    p0, _ = w.pose()
    for _ in range(2000):
        p, R = w.pose()
        w.apply_rotor_wrench(np.full(4, -3.3), np.array([0.01, -0.01, 0.01, -0.012]), R, p)
        w.step()
    p, R = w.pose()
    assert np.linalg.norm(p - p0) < 1e-4 and np.linalg.norm(w.velocities(R)[1]) < 1e-3
    w.close()


def test_rotor_wrench_turns_a_free_body_as_euler_equations_say():
    """Constant body-frame wrench on a free body with a CoM offset and a full inertia: the
    body rates after 0.1 s against an accurate integration of I ω̇ = M − ω × I ω."""
    from scipy.integrate import solve_ivp
    inertia = NOMINAL.inertia.copy()
    inertia[0, 1] = inertia[1, 0] = 8e-4
    c = np.array([0.07, -0.04, -0.03])
    w = World(defaults()["world"], Plant(NOMINAL, 1.03, inertia, c))
    w.set_pose(np.array([0.0, 0.0, 50.0]), np.eye(3))
    thrust, yaw = np.array([2.5, 2.6, 2.4, 2.55]), np.array([0.01, -0.012, 0.01, -0.011])
    f_b, tau_b = np.array([0.05, -0.02, 0.01]), np.array([0.002, -0.001, 0.0005])
    for _ in range(100):
        p, R = w.pose()
        w.apply_rotor_wrench(thrust, yaw, R, p, force_b=f_b, torque_b=tau_b)
        w.step()
    _, R = w.pose()
    omega = w.velocities(R)[1]
    w.close()
    hubs = NOMINAL.rotor_positions()
    m = sum(np.cross(hubs[i] - c, [0.0, 0.0, thrust[i]]) for i in range(4))
    m = m + np.array([0.0, 0.0, yaw.sum()]) + tau_b + np.cross(-c, f_b)
    inv = np.linalg.inv(inertia)
    ref = solve_ivp(lambda t, x: inv @ (m - np.cross(x, inertia @ x)), (0.0, 0.1), np.zeros(3),
                    rtol=1e-11, atol=1e-12).y[:, -1]
    assert np.abs(omega - ref).max() < 2e-3 * np.abs(ref).max()
