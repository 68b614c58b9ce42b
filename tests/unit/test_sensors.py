"""Sensors (§3.1.1, Table 1, §2.3.2): limit-switch hysteresis, IMU delay/filter/noise/bias,
estimator-output noise, the magnetometer's field."""
import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from landing_contract.hil import flip
from landing_contract.linalg import quat_to_matrix
from sitl.sensors import (EstimatorNoise, EstimatorNoiseParams, Imu, ImuParams, LimitSwitches,
                          MagParams, Magnetometer)


def test_switch_toggles_exactly_once_each_way_through_the_thresholds():
    sw = LimitSwitches(actuate=0.75, release=0.25)
    rise = np.linspace(0.0, 1.5, 301)
    force = np.concatenate([rise, rise[::-1]])
    force = force + 0.2 * np.sin(np.arange(force.size) * 0.7)   # chatter inside the band
    states = []
    for f in force:
        states.append(sw.update(np.array([f, f, 0.0, 1.0]))[0])
    states = np.array(states)
    changes = np.flatnonzero(np.diff(states.astype(int)))
    assert len(changes) == 2
    on, off = changes + 1
    assert states[on] and force[on] >= 0.75 and force[:on].max() < 0.75
    assert not states[off] and force[off] <= 0.25 and force[on:off].min() > 0.25


def test_switch_does_not_chatter_inside_the_hysteresis_band():
    sw = LimitSwitches()
    seen = {sw.update([0.74, 0.26, 0.5, 0.0]) for _ in range(5)}
    sw.update([1.0, 1.0, 1.0, 1.0])
    seen_on = {sw.update([0.26, 0.74, 0.5, 0.3]) for _ in range(5)}
    assert seen == {(False,) * 4} and seen_on == {(True,) * 4}
    with pytest.raises(ValueError):
        LimitSwitches(actuate=0.2, release=0.3)


def _quiet(**kw):
    """An IMU with only the stage under test (and those named) switched on."""
    return ImuParams(**{"noise": False, "bias": False, "quantize": False, **kw})


def test_imu_transport_delay_is_exactly_2_ms():
    dt = 1e-3
    imu = Imu(_quiet(lpf=False), np.random.default_rng(0))
    g = np.zeros(3)
    out = [imu.sample(np.array([0.0, 0.0, 9.81]), g, dt)[0][2] for _ in range(5)]
    out += [imu.sample(np.array([0.0, 0.0, 20.0]), g, dt)[0][2] for _ in range(5)]
    assert out[5:7] == [9.81, 9.81] and out[7] == 20.0       # step at sample 5 seen at 7


def test_imu_low_pass_is_first_order_at_its_cutoff():
    dt, fc = 1e-3, ImuParams().lpf_hz
    imu = Imu(_quiet(delayed=False), np.random.default_rng(0))
    imu.sample(np.zeros(3), np.zeros(3), dt)                   # settle at zero
    y = np.array([imu.sample(np.zeros(3), np.array([1.0, 0, 0]), dt)[1][0] for _ in range(20)])
    k = np.arange(1, 21)
    np.testing.assert_allclose(y, 1.0 - np.exp(-2 * math.pi * fc * k * dt), rtol=1e-12)


def test_imu_white_noise_and_bias_walk_have_the_table_1_sizes():
    dt = 1e-3
    p = ImuParams(lpf=False, delayed=False)
    imu = Imu(p, np.random.default_rng(1))
    acc, gyro, bias = [], [], []
    for _ in range(20000):
        a, g = imu.sample(np.zeros(3), np.zeros(3), dt)
        acc.append(a - imu.bias[:3])
        gyro.append(g - imu.bias[3:])
        bias.append(imu.bias.copy())
    assert np.std(acc) == pytest.approx(p.acc_sigma, rel=0.03)
    assert np.std(gyro) == pytest.approx(p.gyro_sigma, rel=0.03)
    steps = np.diff(np.array(bias), axis=0)
    assert steps[:, :3].std() == pytest.approx(p.acc_bias_walk * math.sqrt(dt), rel=0.03)
    assert steps[:, 3:].std() == pytest.approx(p.gyro_bias_walk * math.sqrt(dt), rel=0.03)


G0 = 9.80665


def test_imu_default_range_and_resolution_are_16_g_and_2000_deg_s_at_16_bits():
    p = ImuParams()
    assert p.acc_range == pytest.approx(16 * G0) and p.gyro_range == pytest.approx(math.radians(2000))
    imu = Imu(p)
    # 2048 LSB/g and 16.4 LSB per °/s, the data-sheet sensitivities of these full scales
    assert 1.0 / (imu._lsb[0] / G0) == pytest.approx(2048.0)
    assert 1.0 / math.degrees(imu._lsb[3]) == pytest.approx(16.384)


def test_imu_saturates_at_full_scale_and_counts_the_clipped_samples():
    dt = 1e-3
    imu = Imu(_quiet(lpf=False, delayed=False, quantize=True), np.random.default_rng(0))
    r_acc, r_gyro = imu.p.acc_range, imu.p.gyro_range
    # a hard touchdown: the 3,385 m/s² of a 6 m/s drop onto 20°, and a 50 rad/s tumble
    for k in range(3):
        a, g = imu.sample(np.array([12.0, -3385.0, 9.81]), np.array([0.1, 0.0, 50.0]), dt)
        assert a[1] == -r_acc and g[2] == r_gyro
        assert abs(a[0] - 12.0) <= imu._lsb[0] / 2 and abs(g[0] - 0.1) <= imu._lsb[3] / 2
    assert imu.counts() == {"acc_clipped": 3, "gyro_clipped": 3}
    imu.sample(np.array([0.0, 0.0, 15.9 * G0]), np.array([0.0, -34.0, 0.0]), dt)   # inside
    imu.sample(np.array([0.0, 0.0, 9.81]), np.array([0.0, 0.0, -40.0]), dt)        # gyro only
    assert imu.counts() == {"acc_clipped": 3, "gyro_clipped": 4}
    imu.reset()
    assert imu.counts() == {"acc_clipped": 0, "gyro_clipped": 0}


def test_imu_clips_before_its_low_pass_as_the_converter_does():
    dt = 1e-3
    imu = Imu(_quiet(delayed=False), np.random.default_rng(0))
    imu.sample(np.zeros(3), np.zeros(3), dt)
    peak = max(imu.sample(np.array([0.0, 0.0, 1e4]), np.zeros(3), dt)[0][2] for _ in range(3))
    alpha = -math.expm1(-2 * math.pi * imu.p.lpf_hz * dt)
    # the filter sees the saturated value: three steps of a first-order lag towards 16 g
    assert peak == pytest.approx(imu.p.acc_range * (1 - (1 - alpha) ** 3), rel=1e-12)


@settings(max_examples=50, deadline=None)
@given(seed=st.integers(0, 2 ** 32 - 1), scale=st.floats(0.01, 300.0))
def test_imu_output_is_whole_lsbs_within_half_an_lsb_of_the_unquantised_reading(seed, scale):
    dt, rng = 1e-3, np.random.default_rng(seed)
    fine = Imu(ImuParams(quantize=False), np.random.default_rng(seed))
    coarse = Imu(ImuParams(), np.random.default_rng(seed))
    lsb = coarse._lsb
    for _ in range(20):
        f, w = scale * rng.standard_normal(3), 0.1 * scale * rng.standard_normal(3)
        a0, g0 = fine.sample(f, w, dt)
        a1, g1 = coarse.sample(f, w, dt)
        x0, x1 = np.concatenate((a0, g0)), np.concatenate((a1, g1))
        np.testing.assert_allclose(x1 / lsb, np.round(x1 / lsb), atol=1e-6)
        assert np.all(np.abs(x1 - x0) <= lsb / 2 * (1 + 1e-9))
        assert np.all(np.abs(x1) <= coarse._range + lsb / 2)


def test_imu_range_and_resolution_come_from_the_scenario():
    from landing_contract.scenario import defaults, merge
    from sitl.plant import VehicleModel
    m = VehicleModel(merge(defaults(), {"plant": {"params": {"imu": {
        "acc_range": 8 * G0, "gyro_range": math.radians(500.0), "bits": 12}}}}))
    assert (m.imu.p.acc_range, m.imu.p.gyro_range, m.imu.p.bits) == (8 * G0, math.radians(500.0), 12)
    assert m.imu._lsb[0] == pytest.approx(16 * G0 / 4096)
    m.close()
    with pytest.raises(ValueError, match="plant.params.imu.acc_rang"):
        VehicleModel(merge(defaults(), {"plant": {"params": {"imu": {"acc_rang": 1.0}}}}))


def test_imu_is_deterministic_from_the_seed():
    run = lambda seed: np.array([np.concatenate(Imu(ImuParams(), np.random.default_rng(seed))
                                                .sample(np.ones(3), np.ones(3), 1e-3))
                                 for _ in range(3)])
    np.testing.assert_array_equal(run(4), run(4))
    assert not np.array_equal(run(4), run(5))


def _angle_between(q1, q2):
    return 2 * math.acos(min(1.0, abs(float(np.dot(q1, q2)))))


def test_estimator_noise_sizes_and_attitude_as_a_small_rotation():
    p = EstimatorNoiseParams()
    est = EstimatorNoise(p, np.random.default_rng(2))
    q0 = np.array([math.cos(0.4), 0.0, math.sin(0.4), 0.0])     # pitched 46°
    pos, vel, rate, ang = [], [], [], []
    for _ in range(20000):
        pp, vv, qq, ww = est.sample(np.array([1.0, 2.0, 3.0]), np.zeros(3), q0, np.zeros(3))
        assert abs(np.linalg.norm(qq) - 1.0) < 1e-12
        pos.append(pp - [1.0, 2.0, 3.0])
        vel.append(vv)
        rate.append(ww)
        ang.append(_angle_between(q0, qq))
    assert np.std(pos) == pytest.approx(p.position_sigma, rel=0.03)
    assert np.std(vel) == pytest.approx(p.velocity_sigma, rel=0.03)
    assert np.std(rate) == pytest.approx(p.rate_sigma, rel=0.03)
    # rotation vector ~ N(0, σ² I): mean squared angle 3σ²
    assert math.sqrt(np.mean(np.square(ang))) == pytest.approx(math.sqrt(3) * p.attitude_sigma,
                                                               rel=0.03)


def test_estimator_noise_off_passes_the_truth_through():
    est = EstimatorNoise(EstimatorNoiseParams(noise=False), np.random.default_rng(0))
    q = np.array([0.5, 0.5, 0.5, 0.5])
    p, v, qq, w = est.sample([1.0, 2.0, 3.0], [0.1, 0.2, 0.3], q, [0.0, 1.0, 0.0])
    np.testing.assert_array_equal(p, [1, 2, 3])
    np.testing.assert_array_equal(qq, q)
    np.testing.assert_array_equal(w, [0, 1, 0])


def test_a_hard_touchdown_reads_at_most_full_scale_and_is_counted():
    """A 6 m/s unpowered drop onto 20°: the contact impulse is thousands of m/s² of true
    specific force for a step, which a ±16 g accelerometer reports as 16 g."""
    from landing_contract.scenario import PLANT_EFFECTS, defaults, merge
    from sitl.plant import VehicleModel
    effects = {k: False for k in PLANT_EFFECTS} | {"imu": True}
    m = VehicleModel(merge(defaults(), {"world": {"incline_deg": 20.0}, "plant": {"effects": effects}}))
    w = m.world
    w.set_pose(w.top_center + w.normal * 0.3, w.platform_R, np.array([0.0, 0.0, -6.0]))
    m.state = m._snapshot(0.0, None)
    peak_true = peak_read = 0.0
    for _ in range(300):
        s = m.sense()
        peak_read = max(peak_read, float(np.abs(s.accel).max()))
        m.step(np.zeros(4), False)
        f_true = m.state.R.T @ (m.state.a + np.array([0.0, 0.0, 9.81]))
        peak_true = max(peak_true, float(np.abs(f_true).max()))
    assert peak_true > 20 * G0
    assert peak_read <= m.imu.p.acc_range * (1 + 1e-12)
    assert m.imu.counts()["acc_clipped"] >= 1
    m.close()


def test_magnetometer_rotates_the_earth_field_into_the_body_by_hand():
    """Dip 60°, declination 0, 0.5 G: NED (0.25, 0, 0.433). Level, nose north: FLU (0.25, 0,
    -0.433). Yawed 90° left (nose west): north lies to the right, body y (left) reads -0.25;
    on the wire (FRD) that is +0.25 right and +0.433 down, as PX4 expects north of the equator."""
    mag = Magnetometer(MagParams(inclination_deg=60.0, declination_deg=0.0, strength_gauss=0.5,
                                 noise=False))
    down = 0.5 * math.sin(math.radians(60.0))
    assert mag.sample(np.eye(3)) == pytest.approx((0.25, 0.0, -down), abs=1e-12)
    c = math.sqrt(0.5)
    west = mag.sample(quat_to_matrix((c, 0.0, 0.0, c)))         # +90° about world z (up)
    assert west == pytest.approx((0.0, -0.25, -down), abs=1e-12)
    assert flip(west) == pytest.approx([0.0, 0.25, down], abs=1e-12)
    east = Magnetometer(MagParams(inclination_deg=0.0, declination_deg=90.0, strength_gauss=1.0,
                                  noise=False)).sample(np.eye(3))
    assert east == pytest.approx((0.0, -1.0, 0.0), abs=1e-12)   # a field to the east: -y (west)


def test_magnetometer_noise_is_white_with_its_sigma_and_keeps_the_field_mean():
    p = MagParams()
    mag = Magnetometer(p, np.random.default_rng(4))
    clean = np.array(Magnetometer(replace(p, noise=False)).sample(np.eye(3)))
    m = np.array([mag.sample(np.eye(3)) for _ in range(20000)]) - clean
    assert np.abs(m.mean(axis=0)).max() < 4 * p.sigma / math.sqrt(20000)
    assert m.std(axis=0) == pytest.approx([p.sigma] * 3, rel=0.03)
    assert abs(np.corrcoef(m[1:, 0], m[:-1, 0])[0, 1]) < 0.03                 # white
    assert np.linalg.norm(clean) == pytest.approx(p.strength_gauss)


@pytest.mark.parametrize("bad", [{"strength_gauss": 1e300}, {"sigma": math.nan}, {"inclination_deg": 91.0},
                                 {"declination_deg": math.inf}, {"sigma": "0.1"}])
def test_magnetometer_parameters_out_of_range_are_one_sentence(bad):
    with pytest.raises(ValueError, match=r"plant\.params\.mag\.\w+ must be a number in"):
        MagParams(**bad)
