"""Contact in the PyBullet world against the laws it must follow: Newton's restitution law
across impact speeds, bounded penetration, the Dantzig LCP actually solving the contacts,
isotropic Coulomb/LuGre friction, and LuGre bristles on loaded feet only (Eq. 4)."""
import math

import numpy as np
import pybullet as pb
import pytest

from landing_contract.airframe import GRAVITY, NOMINAL
from landing_contract.scenario import PLANT_EFFECTS, defaults, merge
from sitl.lugre import LuGreParams
from sitl.plant import VehicleModel
from sitl.world import SURFACES, Plant, World

IDEAL = {k: False for k in PLANT_EFFECTS}        # rigid body, Eq. 2, Bullet friction
FOOT_DEPTH = NOMINAL.h_com + NOMINAL.leg_radius    # body origin above the surface at rest


def world(**over) -> World:
    return World({**defaults()["world"], **over}, Plant.nominal(NOMINAL))


def model(incline=0.0, friction="high", airframe=None, **effects) -> VehicleModel:
    plant = {"effects": {**IDEAL, **effects}}
    if airframe:
        plant["airframe"] = airframe
    return VehicleModel(merge(defaults(), {"world": {"incline_deg": incline, "friction": friction},
                                           "plant": plant, "seed": 0}))


def height(w: World) -> float:
    """Height of the feet above the platform surface along its normal [m] (< 0: inside)."""
    p, _ = w.pose()
    return float((p - w.top_center) @ w.normal) - FOOT_DEPTH


# -- restitution -----------------------------------------------------------------------------
@pytest.mark.parametrize("friction", ["high", "low"])
@pytest.mark.parametrize("v_in", [1.0, 3.0, 6.0])
def test_flat_drop_rebounds_at_e_res_times_the_impact_speed(friction, v_in):
    """Newton's law of restitution, v_out = e_res v_in, at any impact speed; the deepest
    penetration is what one step of travel can make, and the vehicle comes to rest on the
    surface, not in it."""
    w = world(friction=friction)
    gap = 0.002
    w.set_pose(w.top_center + w.normal * (FOOT_DEPTH + gap), w.platform_R, -w.normal * v_in)
    v_n, deepest, touch = [], 0.0, None
    for k in range(2000):
        w.step()
        _, R = w.pose()
        v_n.append(float(w.velocities(R)[0] @ w.normal))
        deepest = min(deepest, height(w))
        if touch is None and pb.getContactPoints(bodyA=w.body, bodyB=w.platform, physicsClientId=w.cid):
            touch = k
    # the rebound speed: the largest normal velocity before the flight (> 40 ms) brings it down
    ratio = max(v_n[touch:touch + 30]) / v_in
    e = SURFACES[friction]["e_res"]
    assert ratio == pytest.approx(e, abs=0.02), f"rebound {ratio:.3f} of the impact speed, e_res {e}"
    assert deepest > -(max(v_in * w.dt - gap, 0.0) + 5e-4)
    assert abs(height(w)) < 5e-4
    w.close()


def test_penetration_is_recovered_without_launching_the_vehicle():
    """Position correction pushes a foot out of the surface slowly, never as a rebound."""
    w = world()
    w.set_pose(w.top_center + w.normal * (FOOT_DEPTH - 0.004), w.platform_R)
    v_max = 0.0
    for _ in range(500):
        w.step()
        _, R = w.pose()
        v_max = max(v_max, float(w.velocities(R)[0] @ w.normal))
    assert abs(height(w)) < 2e-4 and v_max < 0.05
    w.close()


# -- the solver ------------------------------------------------------------------------------
@pytest.mark.parametrize("case", ["rest", "incline", "drop", "slide"])
def test_contacts_are_solved_by_the_dantzig_lcp_not_by_the_fallback(case):
    """Bullet falls back to its sequential-impulse iterations when Dantzig fails, and says so
    only in the solver analytics (an island the iterations touched reports its bodies)."""
    w = world(incline_deg=25.0 if case == "incline" else 0.0)
    pb.setPhysicsEngineParameter(reportSolverAnalytics=1, physicsClientId=w.cid)
    if case == "drop":
        w.set_pose(w.top_center + w.normal * (FOOT_DEPTH + 0.002), w.platform_R, -w.normal * 4.0)
    else:
        w.place_on_platform()
    if case == "slide":
        w.set_pose(w.pose()[0], w.platform_R, np.array([1.5, 1.0, 0.0]))
    contact_steps = fallbacks = 0
    for _ in range(600):
        islands = pb.stepSimulation(physicsClientId=w.cid)
        if pb.getContactPoints(bodyA=w.body, physicsClientId=w.cid):
            contact_steps += 1
            fallbacks += any(i["numBodies"] > 0 for i in islands)
    assert contact_steps > 100 and fallbacks == 0
    w.close()


# -- isotropic friction ----------------------------------------------------------------------
def _slide(friction: str, heading_deg: float, lugre: bool, v0: float = 2.0, steps: int = 130):
    """Give a vehicle resting on the flat platform the velocity v0 along `heading_deg` from the
    platform's x axis; return the speed along it and the sideways speed, per step."""
    # the high class would pitch the vehicle onto its leading feet (μ_s h > l/√2 on the
    # diagonal of the "+" frame): a low CoM keeps the slide a pure friction experiment
    af = {"h_com": 0.05} if friction == "high" else None
    m = model(friction=friction, airframe=af, lugre=lugre)
    m.place_on_platform()
    for _ in range(200):
        m.step(np.zeros(4), False)
    a = math.radians(heading_deg)
    d = m.world.platform_R @ np.array([math.cos(a), math.sin(a), 0.0])
    side = np.cross(m.world.normal, d)
    m.world.set_pose(m.state.p, m.state.R, v0 * d)
    m.state = m._snapshot(m.state.t, None)
    along, across = [], []
    for _ in range(steps):
        m.step(np.zeros(4), False)
        along.append(float(m.state.v @ d))
        across.append(float(m.state.v @ side))
    m.close()
    return np.array(along), np.array(across)


@pytest.mark.parametrize("friction", ["high", "low"])
@pytest.mark.parametrize("lugre", [True, False])
def test_slide_deceleration_is_the_same_along_an_axis_and_on_the_diagonal(friction, lugre):
    decel = {}
    for heading in (0.0, 20.0, 45.0):
        along, _ = _slide(friction, heading, lugre)
        decel[heading] = (along[20] - along[120]) / (100 * 1e-3)
        v_mean = float(along[20:121].mean())
    for heading in (20.0, 45.0):
        assert decel[heading] == pytest.approx(decel[0.0], rel=0.02)
    s = SURFACES[friction]
    p = LuGreParams.for_surface(friction)
    # Coulomb at μ_s (Bullet alone) or Eq. 4's steady sliding λ_n (μ_k + σ2 v) for v ≫ v_s
    expected = GRAVITY * (p.mu_k + p.sigma2 * v_mean if lugre else s["mu_s"])
    assert decel[0.0] == pytest.approx(expected, rel=0.01)


@pytest.mark.parametrize("friction", ["high", "low"])
def test_friction_following_the_slip_does_not_chatter(friction):
    """Friction that takes its direction from the slip could flip with it near rest. Here
    the diagonal slide decelerates monotonically along a straight line, stops, and stays
    stopped."""
    along, across = _slide(friction, 45.0, lugre=True, steps=1600)
    stop = int(np.argmax(along < 1e-4))
    assert 0 < stop < 1400
    assert np.all(np.diff(along[:stop]) < 0.0)                     # never speeds up
    assert np.abs(across).max() < 1e-3 * along[0]                  # never leaves its line
    assert np.abs(along[stop + 10:]).max() < 1e-4                  # at rest after the stop


# -- LuGre on loaded feet --------------------------------------------------------------------
def _drop(incline: float, friction: str, v_in: float, steps: int = 2000):
    """Unpowered vertical drop from just above the platform with LuGre on: per step, the
    position, the platform normal force per foot and the bristle states."""
    m = model(incline=incline, friction=friction, lugre=True)
    w = m.world
    w.set_pose(w.top_center + w.normal * (FOOT_DEPTH + 0.002), w.platform_R, np.array([0.0, 0.0, -v_in]))
    m.state = m._snapshot(0.0, None)
    rows = []
    for _ in range(steps):
        m.step(np.zeros(4), False)
        rows.append((m.state.p.copy(), m.state.contacts.f_platform.copy(), m.lugre.bristle.copy(),
                     m.state.contacts.on_platform))
    t1 = w.platform_R[:, 0]
    m.close()
    return rows, t1


@pytest.mark.parametrize("incline, friction, v_in", [(32.0, "high", 0.5), (13.0, "low", 0.5)])
def test_unpowered_drop_stops_and_then_moves_less_than_the_presliding_distance(incline, friction, v_in):
    """Both inclines lie between atan μ_k and atan μ_s, where a slide at the kinetic limit
    never stops. Bristles that integrated while the feet were off the surface landed the
    vehicle on that limit (0.30 m and 0.34 m/s after 1.5 s at 32°); bristles that start
    afresh at each touchdown hold it, and after the touchdown it moves less than the largest
    bristle deflection μ_s/σ0 (0.17 mm high, 0.12 mm low). (Faster drops can still slide:
    the rebound's flight gives the vehicle a downhill slip that a light re-touch may not
    bring below the Stribeck velocity.)"""
    p = LuGreParams.for_surface(friction)
    assert math.atan(p.mu_k) < math.radians(incline) < math.atan(p.mu_s)
    rows, t1 = _drop(incline, friction, v_in)
    x = np.array([r[0] @ t1 for r in rows])
    first = next(k for k, r in enumerate(rows) if r[3])
    assert abs(x[-1] - x[first]) < 0.01                             # the landing slide, mm
    assert np.ptp(x[500:]) < p.mu_s / p.sigma0                      # then presliding only


def test_only_feet_that_carry_load_have_bristle_deflection():
    """Bullet lists feet it gave no force (resting feet out of the load path, feet inside the
    contact margin after a rebound): their bristles stay relaxed; loaded feet stay within the
    model's bound |ζ| ≤ μ_s/σ0."""
    p = LuGreParams.for_surface("high")
    rows, _ = _drop(20.0, "high", 1.0, steps=800)
    listed_unloaded = 0
    for _, f_n, z, listed in rows:           # each step's bristles come from its own solve
        norms = np.linalg.norm(z, axis=1)
        for i in range(4):
            if f_n[i] <= 0.0:
                assert norms[i] == 0.0
                listed_unloaded += bool(listed >> i & 1)
        assert np.all(norms <= p.mu_s / p.sigma0 * (1 + 1e-9))
    assert listed_unloaded > 0                   # the case the rule is for did occur
