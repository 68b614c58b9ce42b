"""The composed plant in the real PyBullet world: restitution, LuGre at the friction angle,
ground-truth ZMP, ground effect, switches, and seeded determinism."""
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from landing_contract.airframe import GRAVITY, NOMINAL, command_from_speed
from landing_contract.scenario import PLANT_EFFECTS, defaults, merge
from sitl.link import DelayLine
from sitl.plant import FixedDelay, VehicleModel
from sitl.world import SURFACES

IDEAL = {k: False for k in PLANT_EFFECTS}        # rigid body, Eq. 2, Bullet friction


def model(incline=0.0, friction="high", seed=0, **effects) -> VehicleModel:
    return VehicleModel(merge(defaults(), {"world": {"incline_deg": incline, "friction": friction},
                                           "plant": {"effects": {**IDEAL, **effects}}, "seed": seed}))


@pytest.mark.parametrize("friction", ["high", "low"])
def test_vertical_drop_rebounds_with_restitution_e_res(friction):
    m = model(friction=friction)
    w = m.world
    clearance = 0.002
    w.set_pose(w.top_center + np.array([0, 0, NOMINAL.h_com + NOMINAL.leg_radius + clearance]), np.eye(3),
               v=np.array([0.0, 0.0, -1.0]))
    m.state = m._snapshot(0.0, None)
    v_in, v_out, touched = 0.0, 0.0, False
    for _ in range(300):
        m.step(np.zeros(4), False)
        vz = m.state.v[2]
        if not touched:
            v_in = min(v_in, vz)
            touched = m.state.contacts.on_platform != 0
        else:
            v_out = max(v_out, vz)
    ratio = v_out / -v_in
    assert ratio == pytest.approx(SURFACES[friction]["e_res"], abs=0.04)
    m.close()


@pytest.mark.parametrize("friction", ["high", "low"])
@pytest.mark.parametrize("offset", [-4.0, +2.0])
def test_lugre_holds_below_and_slips_above_the_friction_angle(friction, offset):
    # the settling transient after placement costs a few per cent of μ_s (measured breakaway
    # ≈ 0.93 μ_s in the world, ≈ μ_s in the 1-DOF unit test), hence 4° below, 2° above
    mu_s = SURFACES[friction]["mu_s"]
    side = 1 if offset > 0 else -1
    angle = math.degrees(math.atan(mu_s)) + offset
    m = model(incline=angle, friction=friction, lugre=True)
    m.place_on_platform()
    p0 = m.state.p.copy()
    for _ in range(1500):
        m.step(np.zeros(4), False)
    moved = float(np.linalg.norm(m.state.p - p0))
    if side < 0:
        assert moved < 2e-3, f"{angle:.1f}° < atan(μ_s): LuGre must hold, moved {moved * 1e3:.1f} mm"
    else:
        assert moved > 0.03, f"{angle:.1f}° > atan(μ_s): must slip, moved {moved * 1e3:.1f} mm"
    m.close()


def test_true_zmp_of_a_vehicle_resting_flat_sits_under_the_com():
    co = [0.06, -0.04, -0.03]
    m = VehicleModel(merge(defaults(), {"world": {"incline_deg": 0.0},
                                        "plant": {"effects": IDEAL, "com_offset": co}}))
    m.place_on_platform()
    for _ in range(400):
        m.sense()
        m.step(np.zeros(4), False)
    m.sense()
    assert m.zmp.x == pytest.approx(co[0], abs=3e-3) and m.zmp.y == pytest.approx(co[1], abs=3e-3)
    m.close()


def test_ground_effect_adds_thrust_near_the_platform():
    omega = math.sqrt(NOMINAL.mass * GRAVITY / 4 / NOMINAL.k_b)
    u = command_from_speed(np.full(4, omega), NOMINAL)
    thrust = {}
    for ge in (False, True):
        m = model(ground_effect=ge, bemt=True)
        w = m.world
        w.set_pose(w.top_center + np.array([0, 0, NOMINAL.h_com + 0.05]), np.eye(3))
        m.state = m._snapshot(0.0, None)
        for _ in range(3):
            m.step(u, True)
        thrust[ge] = float(m.thrust.sum())
        m.close()
    assert thrust[True] > 1.02 * thrust[False]


def test_switches_follow_the_leg_normal_forces():
    m = model(incline=0.0)
    m.place_on_platform()
    for _ in range(200):
        m.step(np.zeros(4), False)
    assert m.sense().switches == 0b1111          # resting: ~2.45 N per leg > 0.75 N
    w = m.world
    w.set_pose(m.state.p + np.array([0, 0, 0.5]), np.eye(3))
    m.state = m._snapshot(m.state.t, None)
    m.step(np.zeros(4), False)
    assert m.sense().switches == 0               # lifted off: released


def test_same_seed_same_plant_and_noise_different_seed_different():
    def trace(seed):
        m = VehicleModel(merge(defaults(), {"seed": seed}))
        m.world.set_pose(np.array([0.0, 0.0, 3.0]), np.eye(3))
        m.state = m._snapshot(0.0, None)
        out = []
        for _ in range(100):
            s = m.sense()
            m.step(np.full(4, 0.6), True)
            out.append(np.concatenate([s.accel, s.gyro, s.p, m.state.p]))
        d = m.draw.to_dict()
        m.close()
        return np.array(out), d
    a, da = trace(5)
    b, db = trace(5)
    c, dc = trace(6)
    assert np.array_equal(a, b) and da == db
    assert not np.array_equal(a, c) and da != dc


def test_every_effect_switches_off_alone():
    for name, on in PLANT_EFFECTS.items():
        m = VehicleModel(merge(defaults(), {"plant": {"effects": {name: not on}}}))
        m.world.set_pose(np.array([0.0, 0.0, 2.0]), np.eye(3))
        m.state = m._snapshot(0.0, None)
        for _ in range(20):
            m.sense()
            m.step(np.full(4, 0.6), True)
        assert np.all(np.isfinite(m.state.p)), name
        assert m.effects[name] is (not on)
        m.close()


def test_effect_parameters_come_from_the_scenario():
    m = VehicleModel(merge(defaults(), {"plant": {"params": {"esc": {"eta_brake": 0.5, "cutoff_hz": 50.0},
                                                              "lugre": {"sigma0": 3000.0},
                                                              "aero": {"d_v1": [0.02, 0.02, 0.02]}}}}))
    assert m.esc.p.eta_brake == 0.5 and m.esc.p.cutoff_hz == 50.0 and not m.esc.p.delay
    assert m.lugre.p.sigma0 == 3000.0 and m.lugre.p.mu_s == 0.85
    assert m.aero.p.d_v1 == (0.02, 0.02, 0.02)
    m.close()
    with pytest.raises(ValueError, match="plant.params.esc.eta_brak"):
        VehicleModel(merge(defaults(), {"plant": {"params": {"esc": {"eta_brak": 0.5}}}}))


@settings(max_examples=100, deadline=None)
@given(steps=st.lists(st.tuples(st.integers(0, 3), st.booleans()), min_size=1, max_size=60),
       delay_steps=st.integers(0, 4))
def test_fixed_delay_is_the_links_delay_line_for_a_stream_in_time_order(steps, delay_steps):
    """The estimator's delay (plant.FixedDelay) against link.DelayLine: same values out, also
    when a step pushes twice or pops without pushing."""
    fixed, line = FixedDelay(delay_steps * 1e-3), DelayLine(delay_steps * 1e-3)
    t, k = 0.0, 0
    for dt_steps, push in steps:
        t += dt_steps * 1e-3
        if push:
            k += 1
            fixed.push(t, k), line.push(t, k)
        assert fixed.pop_due(t) == line.pop_due(t)
