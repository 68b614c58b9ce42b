"""The float forms of the vehicle step's contact sorting, LuGre bound, IMU and estimator noise
against their numpy twins (same operations, so bit-identical; the same random streams), and
the friction hand-over to Bullet, which skips unchanged or unread bounds, against setting it
every step."""
import copy
import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from landing_contract.airframe import NOMINAL, command_from_speed
from landing_contract.linalg import cross3, quat_to_matrix
from landing_contract.scenario import defaults, merge
from sitl import step_kernels as sk
from sitl.plant import VehicleModel
from sitl.sensors import (NOISE_BLOCK, EstimatorNoise, EstimatorNoiseParams, Imu, ImuParams, MagParams,
                          Magnetometer)
from sitl.world import Contacts, sort_contacts, sort_contacts_reference

FAST = settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
LEGS = np.asarray(NOMINAL.leg_positions(), dtype=float)
f = st.floats(-1.0, 1.0)
quat = st.tuples(f, f, f, f).filter(lambda q: sum(x * x for x in q) > 1e-3)
point = st.tuples(st.sampled_from([0, 1, 2, 7]), st.integers(0, 3), st.tuples(f, f, f),
                  st.floats(0.0, 50.0), st.floats(0.0, 0.2))


def rotation(q) -> np.ndarray:
    q = np.asarray(q) / math.sqrt(sum(x * x for x in q))
    return quat_to_matrix(tuple(q))


def same(a: Contacts, b: Contacts) -> bool:
    return (a.f_n.tobytes() == b.f_n.tobytes() and a.f_platform.tobytes() == b.f_platform.tobytes()
            and (a.on_platform, a.on_ground, a.body_contact) == (b.on_platform, b.on_ground,
                                                                 b.body_contact))


@FAST
@given(q=quat, p=st.tuples(f, f, f), pts=st.lists(point, max_size=12))
def test_sort_contacts_is_its_reference(q, p, pts):
    R, p = rotation(q), np.array(p) * 5.0
    tol = NOMINAL.leg_radius * 1.5
    rows = []
    for other, leg, off, fn, scale in pts:     # near a foot or anywhere on the airframe
        pos = p + R @ (LEGS[leg] + scale * np.array(off))
        rows.append((0, 0, other, -1, -1, tuple(pos.tolist()), (0, 0, 0), (0, 0, 1), 0.0, fn))
    a = sort_contacts(rows, R, p, LEGS.tolist(), tol, 1, 2)
    b = sort_contacts_reference(rows, R, p, LEGS, tol, 1, 2)
    # the two find the nearest foot by d² and d: a point within rounding of a tie or of the
    # tolerance may fall either way; away from those they sort identically
    ambiguous = any(abs(x[0] - tol) < 1e-12 or abs(x[1] - x[0]) < 1e-12 for x in
                    (np.sort(np.linalg.norm(LEGS - R.T @ (np.asarray(r[5]) - p), axis=1)) for r in rows))
    assert ambiguous or same(a, b)


def model(friction="high") -> VehicleModel:
    return VehicleModel(merge(defaults(), {"world": {"incline_deg": 10.0, "friction": friction},
                                           "seed": 1}))


M = model()


def state_with(R, w, v, f_platform=None):
    """M's state with R, ω (body) and v put into its state vector too (the kernels read it)."""
    s, sl = M.state, sk.STATE_SLICES
    vec = s.vec.copy()
    vec[sl["R"]], vec[sl["w"]], vec[sl["v"]] = np.asarray(R).ravel(), w, v
    c = s.contacts if f_platform is None else replace(s.contacts, f_platform=np.array(f_platform, dtype=float))
    return replace(s, vec=vec, R=vec[sl["R"]].reshape(3, 3), w=vec[sl["w"]], v=vec[sl["v"]], contacts=c)


@FAST
@given(q=quat, w=st.tuples(f, f, f), v=st.tuples(f, f, f),
       fn=st.lists(st.one_of(st.just(0.0), st.floats(-1.0, 30.0)), min_size=4, max_size=4),
       z=st.lists(st.tuples(f, f), min_size=4, max_size=4), scale=st.sampled_from([1e-4, 0.1, 3.0]),
       damping=st.sampled_from([None, 0.25]))
def test_lugre_bound_kernel_is_its_reference(q, w, v, fn, z, scale, damping):
    """`step_kernels.lugre_bound` (what the plant runs) against `_apply_lugre_reference`
    with `LuGre.step_list`: the same operations in the same order, so bit-identical, the
    bristles included."""
    st_ = state_with(rotation(q), np.array(w) * 10 * scale, np.array(v) * scale, fn)
    ref = copy.deepcopy(M.lugre)
    ref.p = replace(ref.p, damping_mass=damping)
    ref.z = np.array(z) * 1e-4
    fast = copy.deepcopy(ref)
    rec = fast.record(M._legs_b, M._t12)
    mu = sk.lugre_bound(st_.vec, st_.contacts.f_platform, fast.z, rec, M.dt)
    kept, M.lugre = M.lugre, ref
    try:
        mu_ref = M._apply_lugre_reference(st_)
    finally:
        M.lugre = kept
    assert mu == mu_ref or (math.isnan(mu) and math.isnan(mu_ref))
    assert fast.bristle.tobytes() == ref.bristle.tobytes()


def test_lazy_friction_hand_over_flies_the_same_as_setting_it_every_step():
    """Drop from 1.5 m over the incline onto it, then rest under reverse thrust: skipping
    the friction while far from any surface changes no bit of the flight."""
    runs = []
    for reach in (None, math.inf):
        m = model()
        if reach is not None:
            m.friction_reach = reach
        w = m.world
        w.set_pose(w.top_center + w.normal * 1.5, w.platform_R)
        m.state = m._snapshot(m.state.t, None)
        omega = math.sqrt(NOMINAL.mass * 9.81 / 4 / NOMINAL.k_b)
        rows, set_every = [], 0
        for k in range(1400):
            u = (command_from_speed(np.full(4, omega * 0.97), NOMINAL) if k < 700
                 else np.full(4, -1.0))
            m.sense()
            mu_before = m.mu_lugre
            m.step(u, True)
            rows.append(np.concatenate([m.state.vec, m.state.contacts.f_platform]))
            set_every += m._mu_set == mu_before           # Bullet holds the last bound
        assert any(r[-4:].sum() > 0 for r in rows)          # it did land
        runs.append((np.array(rows), set_every))
        m.close()
    (lazy, n_lazy), (every, n_every) = runs
    assert n_lazy < n_every == 1400                         # the lazy run skipped some steps
    assert lazy.tobytes() == every.tobytes()


imu_in = st.lists(st.tuples(st.tuples(*[st.floats(-400.0, 400.0)] * 3),
                            st.tuples(*[st.floats(-60.0, 60.0)] * 3)), min_size=1, max_size=60)


@FAST
@given(xs=imu_in, seed=st.integers(0, 2 ** 32 - 1), flags=st.lists(st.booleans(), min_size=6,
       max_size=6), dt=st.sampled_from([1e-3, 5e-4]))
def test_imu_floats_are_the_numpy_twin_on_the_same_stream(xs, seed, flags, dt):
    noise, bias, lpf, delayed, saturate, quantize = flags
    p = ImuParams(noise=noise, bias=bias, lpf=lpf, delayed=delayed, saturate=saturate,
                  quantize=quantize)
    fast, ref = Imu(p, np.random.default_rng(seed)), Imu(p, np.random.default_rng(seed))
    for a, g in xs:
        fa, fg = fast.sample(np.array(a), np.array(g), dt)
        ra, rg = ref.sample_reference(np.array(a), np.array(g), dt)
        assert fa.tobytes() == ra.tobytes() and fg.tobytes() == rg.tobytes()
    assert fast.bias.tobytes() == ref.bias.tobytes() and fast.counts() == ref.counts()


def test_block_drawn_noise_is_one_draw_of_12_per_sample():
    """Drawing 12·NOISE_BLOCK normals at once gives the stream of one standard_normal(12) per
    sample (lockstep runs keep their numbers), across a block boundary."""
    imu, rng = Imu(ImuParams(), np.random.default_rng(7)), np.random.default_rng(7)
    for _ in range(NOISE_BLOCK + 3):
        assert imu._normals() == rng.standard_normal(12).tolist()


@FAST
@given(n=st.integers(1, 30), seed=st.integers(0, 2 ** 32 - 1), q=quat, noise=st.booleans(),
       pvw=st.tuples(*[st.floats(-100.0, 100.0)] * 9))
def test_estimator_floats_are_the_numpy_twin_on_the_same_stream(n, seed, q, noise, pvw):
    par = EstimatorNoiseParams(noise=noise)
    fast = EstimatorNoise(par, np.random.default_rng(seed))
    ref = EstimatorNoise(par, np.random.default_rng(seed))
    qn = np.asarray(q) / math.sqrt(sum(x * x for x in q))
    p, v, w = np.array(pvw[:3]), np.array(pvw[3:6]), np.array(pvw[6:])
    for _ in range(n):
        a, b = fast.sample(p, v, qn, w), ref.sample_reference(p, v, qn, w)
        assert all(x.tobytes() == y.tobytes() for x, y in zip(a, b))


@FAST
@given(n=st.integers(1, 30), seed=st.integers(0, 2 ** 32 - 1), q=quat, noise=st.booleans(),
       dip=st.floats(-90.0, 90.0), dec=st.floats(-180.0, 180.0))
def test_magnetometer_floats_are_the_numpy_twin_on_the_same_stream(n, seed, q, noise, dip, dec):
    par = MagParams(inclination_deg=dip, declination_deg=dec, noise=noise)
    fast = Magnetometer(par, np.random.default_rng(seed))
    ref = Magnetometer(par, np.random.default_rng(seed))
    R = rotation(q)
    for _ in range(n):
        a, b = fast.sample(R), ref.sample_reference(R)
        assert np.array(a).tobytes() == np.array(b).tobytes()


@FAST
@given(q=quat, w=st.tuples(f, f, f), v=st.tuples(f, f, f))
def test_lugre_slip_is_the_contact_point_velocity_in_the_tangent_basis(q, w, v):
    """With no foot loaded the bound is the one a fresh bristle meets at the fastest foot's
    slip: that slip against numpy's v + (R ω) × (R l_i) projected on the platform's t1, t2."""
    R = rotation(q)
    st_ = state_with(R, np.array(w) * 20, np.array(v) * 3, np.zeros(4))
    w_world = R @ st_.w
    slip = [np.linalg.norm([(st_.v + cross3(w_world, R @ leg)) @ t for t in (M._t1, M._t2)])
            for leg in LEGS]
    p = M.lugre.p
    speed = max(slip)
    expect = min(p.mu_s + p.sigma2 * speed, (p.sigma1 + p.sigma2) * speed)
    z = M.lugre.z.copy()
    mu = sk.lugre_bound(st_.vec, st_.contacts.f_platform, z, M._lugre_rec, M.dt)
    assert mu == pytest.approx(expect, rel=1e-12, abs=1e-15)
    assert not z.any()                               # unloaded: every bristle relaxed
