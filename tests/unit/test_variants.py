"""The three paper variants (`proposed`, `no_nn`, `no_rules`) flown on a rigid body integrated here.

The plant is the nominal airframe as a 6-DoF rigid body (no simulator): thrust along body z,
rotor torques of Eq. A17 with the yaw reaction -s_i (k_τ/k_b) F_i (k_τ,rev/k_b,rev in reverse)
plus the rotors' spin-up reaction -s_i J_r Ω̇_i of Eq. A12 (J_r = J_prop + J_motor; the rotor
speed follows the commanded thrust at once, Ω̇ by difference), m v̇ = R F e3 - m g e3, I ω̇ = τ - ω × I ω, semi-implicit Euler at 1 ms with the exact quaternion
exponential for the rotation. The controller sees the truth as its estimate and an ideal IMU.
"""
from __future__ import annotations

import math
import time

import numpy as np
import pytest

from autopilot.control import load_variants
from autopilot.control.base import Estimate, Imu, Inputs, Reference
from autopilot.control.proposed import TELEMETRY_KEYS
from landing_contract.airframe import GRAVITY, NOMINAL, speed_from_thrust

VARIANTS = ("proposed", "no_nn", "no_rules")
REGISTRY = load_variants()
DT = 1e-3


def quat_to_R(q):
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def quat_mul(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


class RigidBody:
    """Nominal quadrotor, free flight, semi-implicit Euler with exact rotation increments."""

    def __init__(self, p0, af=NOMINAL):
        self.af = af
        self.p = np.array(p0, dtype=float)
        self.v = np.zeros(3)
        self.q = np.array([1.0, 0.0, 0.0, 0.0])
        self.w = np.zeros(3)
        self.acc = np.zeros(3)
        self.I = af.inertia
        self.spin = np.array(af.spin, dtype=float)
        self.omega = None                     # rotor speeds of the previous step (A12)

    def wrench(self, F, dt=DT):
        af, l = self.af, self.af.arm
        c = np.where(F >= 0.0, af.k_tau / af.k_b, af.k_tau_rev / af.k_b_rev)
        omega = speed_from_thrust(F, af)
        omega_dot = np.zeros(4) if self.omega is None else (omega - self.omega) / dt
        self.omega = omega
        tz = np.sum(-self.spin * (c * F + (af.j_prop + af.j_motor) * omega_dot))
        return F.sum(), np.array([l * (F[3] - F[1]), l * (F[2] - F[0]), tz])

    def step(self, F, dt=DT):
        T, tau = self.wrench(np.asarray(F, dtype=float), dt)
        R = quat_to_R(self.q)
        self.acc = R @ np.array([0.0, 0.0, T / self.af.mass]) - np.array([0.0, 0.0, GRAVITY])
        self.v = self.v + self.acc * dt
        self.p = self.p + self.v * dt
        wd = np.linalg.solve(self.I, tau - np.cross(self.w, self.I @ self.w))
        self.w = self.w + wd * dt
        th = np.linalg.norm(self.w) * dt
        if th > 0.0:
            axis = self.w / np.linalg.norm(self.w)
            self.q = quat_mul(self.q, np.r_[math.cos(th / 2), math.sin(th / 2) * axis])
            self.q /= np.linalg.norm(self.q)

    def inputs(self, t, ref, switches=(False,) * 4):
        R = quat_to_R(self.q)
        sf = R.T @ (self.acc + np.array([0.0, 0.0, GRAVITY]))
        return Inputs(est=Estimate(t=t, p=self.p.copy(), v=self.v.copy(), q=self.q.copy(),
                                   omega=self.w.copy(), R=R),
                      imu=Imu(specific_force=sf, gyro=self.w.copy()), switches=switches, ref=ref,
                      armed=True, dt=DT)


def fly(name, p0, ref, seconds):
    ctl = REGISTRY[name]()
    body = RigidBody(p0)
    cost = []
    finite = True
    for k in range(int(round(seconds / DT))):
        x = body.inputs(k * DT, ref)
        t0 = time.perf_counter()
        out = ctl.update(x)
        cost.append(time.perf_counter() - t0)
        finite &= bool(np.all(np.isfinite(out.thrust))) and all(
            math.isfinite(v) for v in out.telemetry.values())
        body.step(out.thrust)
    return body, out, np.array(cost) * 1e6, finite


@pytest.mark.parametrize("name", VARIANTS)
def test_hover_converges_from_half_a_metre(name):
    """0.5 m off on every axis and 0.3 rad off in yaw; 10 s later within 2 cm, 2 cm/s and
    0.01 rad (the cascades' attitude TD, TD_ATT_R = 50 rad/s², takes ~1 s longer than with
    200: 2.2 cm/s left after 8 s)."""
    ref = Reference(p=np.array([0.0, 0.0, 1.0]), yaw=0.3)
    body, out, cost, finite = fly(name, (0.5, -0.5, 1.5), ref, 10.0)
    assert finite, "NaN or inf in thrust or telemetry"
    assert np.linalg.norm(body.p - ref.p) < 0.02
    assert np.linalg.norm(body.v) < 0.02
    R = quat_to_R(body.q)
    assert abs(math.atan2(R[1, 0], R[0, 0]) - 0.3) < 0.01
    assert R[2, 2] > math.cos(0.02)
    np.testing.assert_allclose(out.thrust, NOMINAL.mass * GRAVITY / 4, atol=0.05)
    print(f"\n{name:9s} per-cycle cost over {cost.size} cycles: median {np.median(cost):6.1f} us,"
          f" p99 {np.percentile(cost, 99):6.1f} us")


@pytest.mark.parametrize("name", VARIANTS)
def test_parameters_are_mavlink_ready(name):
    cls = REGISTRY[name]
    for k, v in cls.defaults.items():
        assert len(k) <= 16 and k == k.upper() and k.replace("_", "").isalnum(), k
        assert isinstance(v, float) or isinstance(v, int)
    ctl = cls()
    ctl.set_param("KP_IN", 2.0)                     # derived values follow (Λ = K_d⁻¹ K_p)
    assert ctl.cascade.mrac.lam[3] == pytest.approx(2.0 / cls.defaults["KD_IN"])
    ctl.set_param("LPF_OUT_HZ", 25.0)
    assert ctl.cascade.outer.lpf.fc == 25.0
    with pytest.raises(KeyError):
        ctl.set_param("NOT_A_GAIN", 1.0)
    with pytest.raises(KeyError):
        cls({"NOT_A_GAIN": 1.0})


def test_each_variant_differs_from_proposed_only_in_its_declared_parts():
    """From the declarations (`removes`, `PARTS`) and the parameter tables (`defaults`): the
    variant's `Features` differ from `proposed`'s exactly in the fields its parts map, its
    parameters lack exactly the parts' own and add exactly their replacements', and every other
    parameter (paper or ours, filters included) has `proposed`'s value."""
    from dataclasses import asdict

    from autopilot.control.proposed import PARTS, Features
    prop = REGISTRY["proposed"]
    assert prop.removes == frozenset() and prop.features == Features()
    assert REGISTRY["no_nn"].removes == {"network"}
    assert REGISTRY["no_rules"].removes == {"dynamic_gain", "dynamic_leakage", "phase_latch"}
    base_f = asdict(prop.features)
    for name in ("no_nn", "no_rules"):
        cls = REGISTRY[name]
        parts = [PARTS[r] for r in cls.removes]
        declared = {k: v for part in parts for k, v in part.features.items()}
        f = asdict(cls.features)
        assert {k for k in f if f[k] != base_f[k]} == set(declared), name
        assert all(f[k] == v for k, v in declared.items()), name
        gone = {k for part in parts for k in part.params}
        added = {k for part in parts for k in part.adds}
        assert set(prop.defaults) - set(cls.defaults) == gone, name
        assert set(cls.defaults) - set(prop.defaults) == added, name
        for k in set(cls.defaults) & set(prop.defaults):
            assert cls.defaults[k] == prop.defaults[k], (name, k)
    # what the paper names as kept stays: the TD lock and α_pd, α_mrac (Remark 1) in no_rules,
    # the rules (Eq. 12, the latch) in no_nn
    nr, nn = REGISTRY["no_rules"], REGISTRY["no_nn"]
    assert nr.features.td_lock and nr.features.contact_gain_expansion
    assert {"ALPHA_PD", "ALPHA_MRAC", "GAMMA_W_SCALE", "GAMMA_V"} <= set(nr.defaults)
    assert nn.features.dynamic_gain and nn.features.phase_latch
    assert {"ETA_S", "K_SAFE", "K_S", "D_ALIGN", "OMEGA_ANTI_SLIP", "ALPHA_PD"} <= set(nn.defaults)


def _landing_sequence(seed=3, n=600):
    """Inputs of a landing in open loop: airborne descent, then one leg, two, four, with a
    seeded noisy, tilted IMU (the contact phase's code paths, not a flight)."""
    rng = np.random.default_rng(seed)
    seq = []
    for k in range(n):
        legs = 0 if k < 250 else (1 if k < 330 else (2 if k < 420 else 4))
        th = 0.9 if 0 < legs < 4 else (0.05 if legs == 0 else 0.3)
        q = np.array([math.cos(th / 2), 0.0, math.sin(th / 2), 0.0])
        c, s_ = math.cos(th), math.sin(th)
        R = np.array([[c, 0.0, s_], [0.0, 1.0, 0.0], [-s_, 0.0, c]])
        sf = np.array([-GRAVITY * s_, 0.0, GRAVITY * c]) * (0.4 + 2.0 * (legs > 0)) + rng.normal(0, 0.4, 3)
        seq.append(Inputs(est=Estimate(t=k * DT, p=np.array([0.0, 0.0, max(0.0, 1.0 - k * 4e-3)]),
                                       v=np.array([0.0, 0.0, -1.0 if legs == 0 else -0.1]) + rng.normal(0, 0.05, 3),
                                       q=q, omega=rng.normal(0, 0.1, 3), R=R),
                          imu=Imu(specific_force=sf, gyro=rng.normal(0, 0.1, 3)),
                          switches=tuple(i < legs for i in range(4)),
                          ref=Reference(p=np.zeros(3), v=np.array([0.0, 0.0, -1.0]), landing=True),
                          armed=True, dt=DT))
    return seq


@pytest.mark.parametrize("name, proposed_without, variant_without", [
    # the network at rest in proposed: V̂ = 0 (Φ = 0), no adaptation, ĉ1 = 0
    ("no_nn", {"NN_V_INIT": 0.0, "GAMMA_W_SCALE": 0.0, "GAMMA_V": 0.0, "GAMMA_C1": 0.0}, {}),
    # the rules off in proposed: η_s = 0 and ĉ1 = 0 (Eq. 12 = Z_B, κ = ĉ1/Z_B = 0), the latch
    # never aligned (D_ALIGN < 0); no_rules with the same ĉ1 = 0 and static κ = 0
    ("no_rules", {"ETA_S": 0.0, "GAMMA_C1": 0.0, "D_ALIGN": -1.0},
     {"GAMMA_C1": 0.0, "KAPPA_STATIC": 0.0}),
])
def test_a_variant_is_proposed_with_its_parts_at_rest(name, proposed_without, variant_without):
    """The code paths: `proposed` with the removed parts neutralised by their own parameters
    commands the same rotor thrusts and ZMP modes as the variant, cycle by cycle, through an
    airborne descent and a one-, two- and four-leg contact (so nothing else differs)."""
    a = REGISTRY["proposed"](proposed_without)
    b = REGISTRY[name](variant_without)
    modes = set()
    for x in _landing_sequence():
        oa, ob = a.update(x), b.update(x)
        np.testing.assert_array_equal(oa.thrust, ob.thrust)
        assert oa.telemetry["latch_mode"] == ob.telemetry["latch_mode"]
        modes.add(ob.telemetry["latch_mode"])
    assert {1.0, 3.0} <= modes                   # Mode 1 and the perch were both run
    # and with the parts in force they differ
    c = REGISTRY["proposed"]()
    d = REGISTRY[name]()
    assert any(not np.array_equal(c.update(x).thrust, d.update(x).thrust)
               for x in _landing_sequence())


def resting_inputs(switches):
    """Level on the ground, at rest, landing: the estimate sees the ground hold the weight."""
    return Inputs(est=Estimate(t=0.0, p=np.zeros(3), v=np.zeros(3), q=np.array([1.0, 0, 0, 0]),
                               omega=np.zeros(3), R=np.eye(3)),
                  imu=Imu(specific_force=np.array([0.0, 0.0, GRAVITY]), gyro=np.zeros(3)),
                  switches=switches, ref=Reference(p=np.zeros(3), landing=True), armed=True)


@pytest.mark.parametrize("name", VARIANTS)
def test_touchdown_on_two_legs(name):
    """Two legs down, ZMP centred: the latch snaps (Mode 2) and legs 1-2 hold reverse idle,
    except without the latch (no_rules), which stays in Mode 1; after the outer LPF's rise
    (50 ms) all push down (reverse u1)."""
    ctl = REGISTRY[name]()
    x = resting_inputs((True, True, False, False))
    for k in range(50):
        x.est.t = k * DT
        out = ctl.update(x)
    tel = out.telemetry
    assert set(tel) == set(TELEMETRY_KEYS)
    assert all(isinstance(v, float) and math.isfinite(v) for v in tel.values())
    assert tel["contact"] == 1.0 and tel["n_legs"] == 2.0
    assert tel["u1"] < 0.0
    f_idle = -NOMINAL.k_b_rev * 174.1 ** 2
    if name == "no_rules":
        assert tel["latch_mode"] == 1.0
        assert not np.allclose(out.thrust[:2], f_idle)
    else:
        assert tel["latch_mode"] == 2.0
        np.testing.assert_allclose(out.thrust[:2], f_idle)
    assert np.all(out.thrust >= NOMINAL.f_min - 1e-9) and np.all(out.thrust <= NOMINAL.f_max + 1e-9)


@pytest.mark.parametrize("name", VARIANTS)
def test_disarmed_outputs_zero_thrust(name):
    ctl = REGISTRY[name]()
    x = resting_inputs((False,) * 4)
    x.armed = False
    out = ctl.update(x)
    assert not out.thrust.any()


@pytest.mark.parametrize("name", VARIANTS)
def test_a_late_sample_is_not_a_new_loop_rate(name):
    """Real time: one long step (samples lost while a GCS switches the variant in) keeps the
    flight going on the same cascade; only a sustained new step size rebuilds it. The long step
    (6 ms) is beyond the attitude TD's h (5 ms), which a rebuild at that step cannot take."""
    from dataclasses import replace

    from autopilot.control.proposed import RATE_CHANGE_STEPS
    ctl = REGISTRY[name]()
    body = RigidBody((0.0, 0.0, 1.0))
    ref = Reference(p=np.array([0.0, 0.0, 1.0]), yaw=0.0)
    t = 0.0
    for k in range(300):
        dt = 0.006 if k == 100 else DT
        t += dt
        out = ctl.update(replace(body.inputs(t, ref), dt=dt))
        body.step(out.thrust, dt)
        if k == 99:
            cascade = ctl.cascade
    assert ctl.cascade is cascade and ctl._dt == DT
    assert np.linalg.norm(body.p - ref.p) < 0.01
    for k in range(RATE_CHANGE_STEPS):
        t += 2 * DT
        out = ctl.update(replace(body.inputs(t, ref), dt=2 * DT))
        body.step(out.thrust, 2 * DT)
    assert ctl.cascade is not cascade and ctl._dt == 2 * DT


def test_setting_a_parameter_to_its_float32_image_keeps_it():
    """MAVLink carries parameters as REAL32: a default read back and set again (or written out
    in a scenario) must leave the full-precision value in force; another value is taken as sent."""
    import struct

    from autopilot.gcs_link import ParamTable
    ctl = REGISTRY["proposed"]()
    table = ParamTable(["proposed"], lambda: ctl, lambda v: None)
    f32 = struct.unpack("<f", struct.pack("<f", -3.3))[0]
    assert f32 != -3.3 and ctl.params["F_IDLE_LAND"] == -3.3
    assert table.set("F_IDLE_LAND", f32, armed=False) == (True, "")
    assert ctl.params["F_IDLE_LAND"] == -3.3
    other = struct.unpack("<f", struct.pack("<f", -3.2))[0]
    assert table.set("F_IDLE_LAND", other, armed=False) == (True, "")
    assert ctl.params["F_IDLE_LAND"] == other
    assert table.set("NO_SUCH", 1.0, armed=False)[0] is False


def test_variant_names_without_importing_are_the_registry(tmp_path):
    """What a ground station reads (the `@register` names, no import, no numba in its process)
    is the autopilot's own registry, in the order CTRL_VARIANT numbers it."""
    import subprocess
    import sys

    from autopilot.control import variant_names

    assert variant_names() == sorted(REGISTRY) == ["baseline", "no_nn", "no_rules", "proposed"]
    out = subprocess.run([sys.executable, "-c", "import sys; from autopilot.control import "
                          "variant_names; variant_names(); print('numba' in sys.modules)"],
                         capture_output=True, text=True, timeout=60)
    assert out.stdout.strip() == "False", out.stderr


def test_the_contracts_table_declares_the_variants_and_their_parts():
    """landing_contract/controllers.py (what the ground station checks) against the variants'
    own tables, and its per-part groups against `proposed.PARTS`."""
    from autopilot.control.proposed import PARTS
    from landing_contract import controllers as c
    for name, cls in REGISTRY.items():
        table = c.VARIANTS[name]
        assert set(cls.defaults) == set(table), name
        for k, v in cls.defaults.items():
            assert table[k].default == v and v in table[k].range, (name, k)
    assert set(c.PHASE_LATCH) == set(PARTS["phase_latch"].params)
    assert set(c.DYNAMIC_GAIN) == set(PARTS["dynamic_gain"].params)
    assert set(c.NN) == set(PARTS["network"].params)
    assert set(c.STATIC_LEAKAGE) == set(PARTS["dynamic_leakage"].adds)
    assert set(c.STATE_FILTER) <= set(c.CASCADE) and set(c.STATE_FILTER) <= set(c.VARIANTS["baseline"])
