"""The vehicle step's compiled kernels (sitl/step_kernels.py) against their readable twins on
random inputs: the same operations in the same order, so the results are bit-identical
(numba without fastmath keeps IEEE semantics: no reassociation, no fused multiply-add). The
closed-form ground-effect heights are checked against an independent march along the ray and
against PyBullet's ray cast in the project's world."""
import math
from dataclasses import replace

import numpy as np
import pybullet
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from landing_contract.airframe import GRAVITY, NOMINAL, Airframe, command_from_speed
from landing_contract.linalg import quat_to_matrix
from landing_contract.scenario import defaults, merge
from sitl import ground_effect, step_kernels as sk
from sitl.aero import RotorAero, RotorAeroParams, induced_velocity
from sitl.esc import Esc, EscParams
from sitl.plant import VEHICLE_GROUP, VehicleModel, body_state_reference, rotor_wrench_reference

AF = Airframe()
FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
speeds = st.lists(st.floats(-700.0, 900.0), min_size=4, max_size=4)


@FAST
@given(cmds=st.lists(speeds, min_size=1, max_size=40), seed=st.integers(0, 2 ** 32 - 1),
       delay=st.booleans(), slew=st.booleans(), filt=st.booleans(), noise=st.booleans(),
       tolerances=st.booleans(), dt=st.sampled_from([1e-3, 5e-4, 2e-3]))
def test_esc_kernel_is_its_reference(cmds, seed, delay, slew, filt, noise, tolerances, dt):
    p = EscParams(delay=delay, slew=slew, filter=filt, noise=noise, tolerances=tolerances)
    fast, ref = (Esc(p, AF, np.random.default_rng(seed)) for _ in range(2))
    for c in cmds:
        a, b = fast.step(np.array(c), dt), ref.step_reference(np.array(c), dt)
        assert a.tobytes() == b.tobytes()
        assert fast.omega_dot.tobytes() == ref.omega_dot.tobytes()
    assert fast.hist.tobytes() == ref.hist.tobytes()


def test_esc_draws_in_blocks_are_the_per_step_stream():
    esc = Esc(EscParams(tolerances=False), AF, np.random.default_rng(4))
    rng = np.random.default_rng(4)
    esc.step(np.zeros(4), 1e-3)
    first = esc.normals[:4].copy()
    assert first.tobytes() == rng.standard_normal(4).tobytes()
    for _ in range(Esc.DRAW_BLOCK):                      # across a block boundary
        esc.step(np.zeros(4), 1e-3)
    rng = np.random.default_rng(4)
    stream = rng.standard_normal(4 * (Esc.DRAW_BLOCK + 1))
    assert esc.normals[:4].tobytes() == stream[4 * Esc.DRAW_BLOCK:].tobytes()


vec3 = st.lists(st.floats(-15.0, 15.0), min_size=3, max_size=3)


@FAST
@given(steps=st.lists(st.tuples(speeds, st.lists(st.floats(-3e4, 3e4), min_size=4, max_size=4),
                                vec3, vec3, st.one_of(st.none(), st.lists(st.floats(1.0, 1.4),
                                                                          min_size=4, max_size=4))),
                      min_size=1, max_size=8),
       bemt=st.booleans(), flapping=st.booleans(), drag=st.booleans(), gyro=st.booleans())
def test_aero_kernel_is_its_reference(steps, bemt, flapping, drag, gyro):
    p = replace(RotorAeroParams(), bemt=bemt, flapping=flapping, drag=drag, gyroscopic=gyro)
    fast, ref = RotorAero(p, AF), RotorAero(p, AF)
    for om, od, v, w, ge in steps:
        args = (np.array(om), np.array(od), np.array(v), np.array(w),
                None if ge is None else np.array(ge))
        a, b = fast.wrench_compiled(*args), ref.wrench(*args)
        for f in ("thrust", "yaw_torque", "v_ind", "force_body", "torque_body"):
            assert getattr(a, f).tobytes() == getattr(b, f).tobytes(), f
    assert fast.rec["v_prev"].tobytes() == ref.rec["v_prev"].tobytes()


@settings(max_examples=300, deadline=None)
@given(omega=st.floats(0.0, 900.0), vc=st.floats(-25.0, 25.0), vx=st.floats(0.0, 15.0),
       reverse=st.booleans(), guess=st.one_of(st.none(), st.floats(-40.0, 40.0)))
def test_newton_raphson_kernel_is_its_reference(omega, vc, vx, reverse, guess):
    aero = RotorAero(RotorAeroParams(), AF)
    bc = aero.bc_rev if reverse else aero.bc_fwd
    want = induced_velocity(omega, vc, vx, bc, aero.p, guess)
    got = sk.induced_velocity(omega, vc, vx, bc.k1, bc.k2, aero.rec, math.nan if guess is None else guess)
    assert got == want


@settings(max_examples=300, deadline=None)
@given(h=st.lists(st.one_of(st.floats(-1.0, 10.0), st.just(math.inf)), min_size=4, max_size=4),
       v_ind=st.lists(st.floats(-20.0, 20.0), min_size=4, max_size=4), v_xy=st.floats(0.0, 20.0),
       floor=st.floats(0.26, 2.0))
def test_ground_effect_ratio_kernel_is_its_reference(h, v_ind, v_xy, floor):
    out = np.empty(4)
    sk.ge_ratio(np.array(h), 0.165, np.array(v_ind), v_xy, floor, out)
    assert out.tobytes() == ground_effect.thrust_ratio(np.array(h), 0.165, np.array(v_ind), v_xy,
                                                       floor).tobytes()


@pytest.fixture(scope="module")
def model():
    m = VehicleModel(merge(defaults(), {"world": {"incline_deg": 25.0}, "seed": 2}))
    yield m
    m.close()


def _pose(centre, q):
    q = np.asarray(q, float)
    n = float(np.linalg.norm(q))
    R = quat_to_matrix(q / n) if n > 1e-3 else np.eye(3)
    return np.asarray(centre, float), R


poses = st.tuples(st.lists(st.floats(-2.5, 2.5), min_size=2, max_size=2), st.floats(-1.0, 3.5),
                  st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4), st.booleans())


def _first_solid(hub, down, g, length: float, step: float = 1e-3) -> float:
    """An independent oracle: march along the ray and return the first sampled distance at
    which the point is inside the platform box or below the ground (inf: none)."""
    t = np.arange(0.0, length + step, step)
    pts = hub + t[:, None] * down
    o = pts - g["center"]
    local = np.stack([o @ g["t1"], o @ g["t2"], o @ g["n"]], axis=1)
    solid = np.all(np.abs(local) <= g["half"], axis=1) | (pts[:, 2] <= 0.0)
    return float(t[np.argmax(solid)]) if solid.any() else math.inf


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(pose=poses)
def test_plane_heights_kernel_is_its_reference_and_the_geometry(model, pose):
    xy, z, q, level = pose
    if level:                                     # near level, the attitudes of a landing
        q = [1.0, 0.2 * q[1], 0.2 * q[2], q[3]]
    c, R = _pose(model.world.top_center + np.array([xy[0], xy[1], z]), q)
    hubs = c + model._hubs_b @ R.T
    down = -R[:, 2]
    out = np.empty(8)
    sk.plane_heights(np.ascontiguousarray(hubs), np.ascontiguousarray(down), model.geometry, out)
    g = model.geometry[0]
    h, known = ground_effect.plane_heights(hubs, down, g)
    assert out[:4].tobytes() == h.tobytes() and np.array_equal(out[4:] > 0.5, known)
    for i in np.flatnonzero(known):
        # the first solid sample lies within one march step after the closed-form hit (a
        # convex box is entered once, so no thinner crossing can come before it)
        first = _first_solid(hubs[i], down, g, model.ge.max_range)
        if math.isinf(h[i]):
            assert math.isinf(first) or first > model.ge.max_range - 1e-3
        else:
            assert h[i] - 1e-9 <= first <= h[i] + 1e-3 + 1e-9


def test_plane_heights_match_the_ray_cast_to_rounding_in_a_typical_descent(model):
    """The ray cast, the reference, agrees in the attitudes of a landing (at grazing incidence
    Bullet's convex cast against the box is off by millimetres to decimetres, the closed form
    is exact: see the test above)."""
    rng = np.random.default_rng(0)
    diffs, unknown = [], 0
    for _ in range(300):
        c, R = _pose(model.world.top_center + rng.uniform([-1, -1, 0.6], [1, 1, 3]),
                     [1.0, *rng.normal(0, 0.1, 3)])
        hubs, down = c + model._hubs_b @ R.T, -R[:, 2]
        h, known = ground_effect.plane_heights(hubs, down, model.geometry[0])
        ray = ground_effect.rotor_heights(model.world.cid, hubs, down, model.ge.max_range,
                                          collision_filter_mask=~VEHICLE_GROUP)
        unknown += int(np.sum(~known))
        diffs += [abs(a - b) for a, b, k in zip(h, ray, known) if k and math.isfinite(a)]
    assert unknown < 12 and len(diffs) > 1100 and max(diffs) < 1e-9


@settings(max_examples=100, deadline=None)
@given(q=st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4).filter(
    lambda q: sum(x * x for x in q) > 1e-4))
def test_quaternion_to_matrix_kernel_is_the_shared_helper(q):
    q = np.array(q) / np.linalg.norm(q)
    R = np.empty((3, 3))
    sk.quat_to_matrix(q, R)
    assert R.tobytes() == quat_to_matrix(q).tobytes()


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(pose=poses, v=vec3, w=vec3, prev=st.booleans())
def test_body_state_kernel_is_its_reference_and_the_worlds_pose(model, pose, v, w, prev):
    xy, z, q, _ = pose
    c, R = _pose(model.world.top_center + np.array([xy[0], xy[1], z]), q)
    wld = model.world
    wld.set_pose(c, R, v=np.array(v))
    pybullet.resetBaseVelocity(wld.body, linearVelocity=v, angularVelocity=w, physicsClientId=wld.cid)
    raw = np.empty(13)
    wld.read_state(raw)
    before = model.state.vec if prev else np.empty(0)
    got = np.empty(sk.STATE_SIZE)
    unknown = sk.body_state(raw, before, 1e-3, True, model.geometry, got)
    want, unknown_ref = body_state_reference(raw, before, 1e-3, True, model.geometry)
    assert got.tobytes() == want.tobytes() and unknown == unknown_ref
    sl = sk.STATE_SLICES
    p, Rw = wld.pose()
    vw, wb = wld.velocities(Rw)
    np.testing.assert_allclose(got[sl["p"]], p, atol=1e-12)
    np.testing.assert_allclose(got[sl["R"]].reshape(3, 3), Rw, atol=1e-12)
    np.testing.assert_allclose(got[sl["v"]], vw, atol=1e-12)
    np.testing.assert_allclose(got[sl["w"]], wb, atol=1e-12)
    if not prev:
        np.testing.assert_allclose(got[sl["f_b"]], Rw.T @ [0.0, 0.0, GRAVITY], atol=1e-12)


def _descent(effects=None, seed=1):
    m = VehicleModel(merge(defaults(), {"world": {"incline_deg": 10.0},
                                        "plant": {"effects": effects or {}}, "seed": seed}))
    w = m.world
    w.set_pose(w.top_center + np.array([0.2, 0.0, 0.5]), np.eye(3), v=np.array([0.3, 0.1, -0.8]))
    m.state = m._snapshot(0.0, None)
    return m


@pytest.mark.parametrize("effects", [{}, {"esc": False, "ground_effect": False, "bemt": False}])
def test_plant_step_is_its_reference_through_a_touchdown(effects):
    fast, ref = _descent(effects), _descent(effects)
    omega = math.sqrt(NOMINAL.mass * GRAVITY / 4 / NOMINAL.k_b)
    touched = False
    for k in range(700):
        u = (command_from_speed(np.full(4, 0.97 * omega) + [5, -5, 3, -3], NOMINAL) if k < 400
             else np.full(4, -0.6))
        fast.step(u, True)
        ref.step_reference(u, True)
        assert fast.state.vec.tobytes() == ref.state.vec.tobytes(), k
        assert fast.thrust.tobytes() == ref.thrust.tobytes() and fast.omega.tobytes() == ref.omega.tobytes()
        touched |= fast.state.contacts.on_platform != 0
    assert touched
    fast.close(), ref.close()


def test_one_wrench_at_the_com_is_the_forces_at_their_points():
    """The combined wrench moves the CoM as PyBullet's own sum of the forces at the hubs does (to
    rounding), and turns the body by the torque those forces make about the CoM: one step of
    I ω̇ = τ (the increment `World.apply_wrench` adds before the solve)."""
    a, b = _descent(), _descent()
    s = a.state
    thrust, fb, tb = np.array([2.0, 3.5, 1.0, 2.5]), np.array([0.3, -0.2, 0.1]), np.array([0.02, -0.01, 0.05])
    F, T = rotor_wrench_reference(thrust, fb, tb, s, a._hubs_b)
    w0 = np.asarray(pybullet.getBaseVelocity(a.world.body, physicsClientId=a.world.cid)[1])
    a.world.apply_wrench(F, T, s.vec[sk.STATE_SLICES["com"]].tolist(), s.R)
    wb, c = b.world, b.world.cid
    hubs = s.p + b._hubs_b @ s.R.T
    for i in range(4):
        pybullet.applyExternalForce(wb.body, -1, (s.R[:, 2] * thrust[i]).tolist(), hubs[i].tolist(),
                                    pybullet.WORLD_FRAME, physicsClientId=c)
    pybullet.applyExternalForce(wb.body, -1, (s.R @ fb).tolist(), s.p.tolist(), pybullet.WORLD_FRAME,
                                physicsClientId=c)
    for m in (a, b):
        m.world.step()
    ra, rb = np.empty(13), np.empty(13)
    a.world.read_state(ra), b.world.read_state(rb)
    np.testing.assert_allclose(ra[0:3], rb[0:3], rtol=0, atol=1e-12)     # the CoM's motion
    np.testing.assert_allclose(ra[7:10], rb[7:10], rtol=0, atol=1e-12)
    # the hubs' moments and τ_b about the CoM, in one step of a free body (ω × Iω adds ~1e-8 here)
    I_w = s.R @ a.world.plant.inertia @ s.R.T
    np.testing.assert_allclose(ra[10:13] - w0, np.linalg.solve(I_w, T) * a.dt, rtol=1e-4, atol=1e-9)
    assert np.abs(ra[10:13]).max() > 1e-4          # the torques acted
    a.close(), b.close()


hostile = st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                             st.sampled_from([math.inf, -math.inf, math.nan, 1e308, -1e308])),
                   min_size=4, max_size=4)


@FAST
@given(cmds=st.lists(hostile, min_size=1, max_size=6), seed=st.integers(0, 1000))
def test_esc_kernel_is_its_reference_on_hostile_commands(cmds, seed):
    fast, ref = (Esc(EscParams(), AF, np.random.default_rng(seed)) for _ in range(2))
    for c in cmds:
        np.testing.assert_array_equal(fast.step(np.array(c), 1e-3), ref.step_reference(np.array(c), 1e-3))


def test_plant_step_is_its_reference_on_hostile_commands():
    """Infinite and huge commands saturate the same way in both (a NaN command propagates
    into the world in both: the HIL decoder is where it must be refused)."""
    fast, ref = _descent(), _descent()
    for u in ([math.inf, -math.inf, 1e308, -5.0], [-1e308, 2.0, math.inf, 0.0]):
        for _ in range(5):
            fast.step(np.array(u), True)
            ref.step_reference(np.array(u), True)
            assert fast.state.vec.tobytes() == ref.state.vec.tobytes()
    assert np.all(np.isfinite(fast.state.vec[sk.STATE_SLICES["p"]]))
    fast.close(), ref.close()


def test_the_esc_kernel_refuses_to_read_past_its_draws():
    esc = Esc(EscParams(), AF, np.random.default_rng(0))
    esc.step(np.zeros(4), 1e-3)
    esc.rec["draw_i"] = esc.normals.size - 2             # as if prepare() had been skipped
    with pytest.raises(IndexError, match="Esc.prepare"):
        sk.esc_step(np.zeros(4), esc.rec, esc.hist, esc.ar, esc.ring, esc.normals, 1e-3, np.empty(8))
