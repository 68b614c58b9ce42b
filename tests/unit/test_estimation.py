"""Parameter estimation (§2.3.5) on synthetic flights whose true mass and inertia are known."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.control.estimation import (ParameterEstimator, ParameterEstimatorReference,
                                          StateFilter, _quat_R, complementary_step, learning_fade)
from landing_contract.airframe import NOMINAL as AF

DT = 1e-3
G = 9.81


def synthetic_takeoff(est, m_true=1.08, I_true=(0.0121, 0.0099, 0.0216), t_end=12.0,
                      t_takeoff=0.5, delay_steps=7, seed=1, landing_at=None, accel_sigma=0.40,
                      gyro_sigma=0.015, record=False, com=(0.0, 0.0), saturated=False,
                      speed=0.0):
    """A hover-and-manoeuvre flight: thrust and torque commands, a rigid body obeying Euler's
    equations with I_true, commands reaching it `delay_steps` cycles late (ESC + IMU delay), and
    IMU readings with Table 1 noise. Specific force on the thrust axis = u1(delayed)/m_true.
    `com` = (c_x, c_y): a CoM offset, the thrust then also acts about it, τ += (-c_y, c_x) u1
    (Eq. A16), and the torque command carries the trim that cancels it; `saturated`, `speed`: the estimator's gate inputs, constant over the flight."""
    rng = np.random.default_rng(seed)
    I_true = np.asarray(I_true)
    w = np.zeros(3)
    R = np.eye(3)
    hist = []
    pipe = [(0.0, np.zeros(3))] * (delay_steps + 1)
    log = []
    for k in range(int(t_end / DT)):
        t = k * DT
        airborne = t >= t_takeoff
        u1 = m_true * G * ((1.0 + 0.15 * np.sin(2 * np.pi * 0.7 * t)) if airborne else 0.5)
        tau = np.array([0.02 * np.sin(2 * np.pi * 1.3 * t) + 0.01 * np.sin(2 * np.pi * 4.1 * t),
                        0.02 * np.cos(2 * np.pi * 1.1 * t) + 0.01 * np.sin(2 * np.pi * 3.3 * t),
                        0.0]) if airborne else np.zeros(3)
        if airborne:                           # trimmed: the command cancels the CoM's torque
            tau = tau - np.array([-com[1], com[0], 0.0]) * u1
        pipe = pipe[1:] + [(u1, tau)]
        u1_act, tau_act = pipe[0]
        if airborne:
            lever = np.array([-com[1], com[0], 0.0]) * u1_act
            w = w + DT * (tau_act + lever - np.cross(w, I_true * w)) / I_true
            f = np.array([0.0, 0.0, u1_act / m_true])
        else:
            f = np.array([0.0, 0.0, G])        # resting on the ground: the contact carries it
        f = f + rng.normal(0.0, accel_sigma, 3)
        gyro = w + rng.normal(0.0, gyro_sigma, 3)
        landing = landing_at is not None and t >= landing_at
        est.update(t, DT, u1, tau, f, gyro, R, airborne, landing, saturated, speed)
        if record:
            log.append((t, est.mass, est.learning_gain, *np.diag(est.inertia)))
    return np.array(log) if record else None


def test_mass_converges_within_3_percent_of_the_true_mass():
    est = ParameterEstimator(AF)
    synthetic_takeoff(est, m_true=1.08)
    assert est.mass == pytest.approx(1.08, rel=0.03)
    assert est.locked


def test_inertia_ekf_converges_and_izz_follows_the_mass_ratio():
    est = ParameterEstimator(AF)
    I_true = (0.0121, 0.0099, 0.0216)
    synthetic_takeoff(est, I_true=I_true)
    I = est.inertia
    assert I[0, 0] == pytest.approx(I_true[0], rel=0.05)
    assert I[1, 1] == pytest.approx(I_true[1], rel=0.05)
    assert I[2, 2] == pytest.approx(AF.izz * est.mass / AF.mass, rel=1e-12)
    assert np.count_nonzero(I - np.diag(np.diag(I))) == 0


def test_fade_is_one_after_takeoff_and_zero_later_and_locks():
    est = ParameterEstimator(AF)
    log = synthetic_takeoff(est, t_end=12.0, t_takeoff=0.5, record=True)
    t, lam = log[:, 0], log[:, 2]
    assert np.all(lam[t < 0.5] == 0.0)                       # no learning on the ground
    assert lam[np.searchsorted(t, 0.51)] > 0.99
    w = est.params["EST_WIN"]
    assert lam[np.searchsorted(t, 0.5 + w)] == pytest.approx(0.5, abs=0.01)
    assert lam[-1] == 0.0 and est.locked
    locked_from = np.argmax((lam == 0.0) & (t > 0.5))
    frozen = log[locked_from:, [1, 3, 4, 5]]
    assert np.all(frozen == frozen[0])                       # nothing moves once locked
    assert learning_fade(0.0, w, est.params["EST_FADE_TAU"]) > 0.9999


def test_landing_freezes_the_estimates():
    est = ParameterEstimator(AF)
    # landing is flagged mid-window; afterwards the data claim a 2 kg vehicle: must be ignored
    log = synthetic_takeoff(est, t_end=4.0, landing_at=2.0, record=True)
    after = log[log[:, 0] >= 2.0]
    assert np.all(after[:, 1] == after[0, 1])
    assert np.all(after[:, 2] == 0.0)
    m_frozen = est.mass
    for k in range(2000):
        est.update(4.0 + k * DT, DT, 2.0 * G, np.zeros(3), np.array([0, 0, G / 2]), np.zeros(3),
                   np.eye(3), True, False)                   # landing cleared: still locked
    assert est.mass == m_frozen and est.learning_gain == 0.0


def test_zero_leakage_barrier_confines_an_implausible_mass():
    est = ParameterEstimator(AF)
    synthetic_takeoff(est, m_true=2.0)                       # far outside the ±25 % envelope
    edge = AF.mass * (1 + est.params["EST_M_ENV"])
    assert edge < est.mass < edge + 0.05


def test_barrier_is_silent_inside_the_envelope():
    # with m_true inside the envelope the estimate is unbiased: no leakage towards m_base
    est_a = ParameterEstimator(AF, {"EST_M_BAR_S": 0.0})
    est_b = ParameterEstimator(AF)
    synthetic_takeoff(est_a, m_true=1.2, seed=4)
    synthetic_takeoff(est_b, m_true=1.2, seed=4)
    assert est_a.mass == est_b.mass


def test_parameter_keys():
    ParameterEstimator(AF, {"MRAC_GAMMA": 1.0, "EST_WIN": 3.0})   # foreign keys are ignored
    with pytest.raises(KeyError):
        ParameterEstimator(AF, {"EST_WINDOW": 3.0})


def test_inertia_ekf_learns_the_thrust_lever_arm_of_a_com_offset():
    """A 0.1 m CoM offset puts ~1 N m of thrust torque on pitch (Eq. A16), as large as the
    commands: the lever-arm state takes it, 1/I stays right (the 2-state EKF ran to its
    envelope), and a torque-free hover holds the rate at zero."""
    est = ParameterEstimator(AF)
    I_true = (0.0121, 0.0099, 0.0216)
    com = (0.1, -0.03)
    synthetic_takeoff(est, I_true=I_true, com=com, t_end=6.0)
    I = est.inertia
    assert I[0, 0] == pytest.approx(I_true[0], rel=0.1)
    assert I[1, 1] == pytest.approx(I_true[1], rel=0.1)
    assert est._b == pytest.approx([-com[1], com[0]], abs=0.01)
    two_state = ParameterEstimator(AF, {"EST_B_SIG0": 0.0})     # b held at 0: the old EKF
    synthetic_takeoff(two_state, I_true=I_true, com=com, t_end=6.0)
    edge = AF.inertia[1, 1] * (1 + two_state.params["EST_I_ENV"])
    assert two_state.inertia[1, 1] == pytest.approx(edge, rel=1e-6)


def test_learning_pauses_while_saturated_or_fast():
    """The gates of §2.3.5's reading: no mass or inertia learning while the allocation
    saturates or above EST_V_MAX (the commanded thrust is then not what acts)."""
    for kw in ({"saturated": True}, {"speed": 1.5}):
        est = ParameterEstimator(AF)
        synthetic_takeoff(est, m_true=1.2, t_end=3.0, **kw)
        assert est.mass == pytest.approx(AF.mass, rel=1e-9)
        np.testing.assert_allclose(np.diag(est.inertia)[:2], np.diag(AF.inertia)[:2], rtol=1e-9)


def _state_filter_run(params=None, seconds=4.0, seed=3):
    """A manoeuvring body (sinusoidal translation, constant body rates) seen through the
    estimator's Table 1 noise (p 0.02 m, v 0.05 m/s, attitude 0.005 rad, rates 0.15 rad/s) and an
    IMU (0.40 m/s², 0.015 rad/s). Returns the filtered and raw errors after 1 s."""
    rng = np.random.default_rng(seed)
    sf = StateFilter(params)
    w_b = np.array([0.3, -0.2, 0.1])
    q = np.array([1.0, 0.0, 0.0, 0.0])
    errs, raw = [], []
    for k in range(int(seconds / DT)):
        t = k * DT
        p = np.array([np.sin(t), 0.5 * np.cos(2 * t), 0.2 * t])
        v = np.array([np.cos(t), -np.sin(2 * t), 0.2])
        a = np.array([-np.sin(t), -2 * np.cos(2 * t), 0.0])
        R = np.array(_quat_R(*q))
        f = R.T @ (a + np.array([0.0, 0.0, G]))
        dq = rng.normal(0.0, 0.005, 3)                      # small-angle attitude noise
        qm = q + 0.5 * np.array([-q[1:] @ dq, *(q[0] * dq + np.cross(q[1:], dq))])
        qm /= np.linalg.norm(qm)
        out = sf.update(p + rng.normal(0, 0.02, 3), v + rng.normal(0, 0.05, 3), qm,
                        w_b + rng.normal(0, 0.15, 3), f + rng.normal(0, 0.40, 3),
                        w_b + rng.normal(0, 0.015, 3), DT)
        if t >= 1.0:
            Rf = out[2]
            dR = Rf.T @ R
            ang = np.array([dR[2, 1] - dR[1, 2], dR[0, 2] - dR[2, 0], dR[1, 0] - dR[0, 1]]) / 2
            errs.append(np.r_[out[0] - p, out[1] - v, ang, out[3] - w_b])
        th = np.linalg.norm(w_b) * DT                        # exact body-rate rotation
        ax = w_b / np.linalg.norm(w_b)
        q = np.array([q[0] * np.cos(th / 2) - q[1:] @ ax * np.sin(th / 2),
                      *(q[0] * ax * np.sin(th / 2) + q[1:] * np.cos(th / 2)
                        + np.cross(q[1:], ax) * np.sin(th / 2))])
        q /= np.linalg.norm(q)
    return np.array(errs)


def test_state_filter_removes_most_of_the_estimator_noise_without_bias():
    e = _state_filter_run()
    rms = np.sqrt(np.mean(e ** 2, axis=0))
    bias = np.abs(e.mean(axis=0))
    assert np.all(rms[0:3] < 0.004) and np.all(bias[0:3] < 0.002)     # 0.02 m raw
    assert np.all(rms[3:6] < 0.012) and np.all(bias[3:6] < 0.004)     # 0.05 m/s raw
    assert np.all(rms[6:9] < 0.0015)                                  # 0.005 rad raw
    assert np.all(rms[9:12] < 0.02)                                   # 0.15 rad/s raw


def test_state_filter_off_passes_the_estimate_through():
    sf = StateFilter({"SF_ON": 0.0})
    q = np.array([0.9, 0.1, -0.2, 0.3])
    q /= np.linalg.norm(q)
    p, v, R, w = sf.update((1, 2, 3), (4, 5, 6), q, (0.1, 0.2, 0.3), (0, 0, G), (0, 0, 0), DT)
    assert p.tolist() == [1, 2, 3] and v.tolist() == [4, 5, 6] and w.tolist() == [0.1, 0.2, 0.3]
    np.testing.assert_allclose(R, _quat_R(*q), atol=1e-15)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([0.0, 0.003, 0.007, 0.0125]),
       st.booleans(), st.sampled_from([0.2, 0.6, 4.0]), st.floats(0.0, 0.3))
def test_kernel_computes_the_reference_estimator(seed, delay, jitter, window, p_pause):
    """`ParameterEstimator` (the kernel `_estimator_cycle`) against `ParameterEstimatorReference`
    on random command/IMU streams with step jitter (the delay line rebuilt), pauses on the
    ground, saturation and speed gates, a landing: the same estimates every cycle."""
    rng = np.random.default_rng(seed)
    prm = {"EST_ACT_DLY": delay, "EST_WIN": window, "EST_FADE_TAU": 0.05, "EST_T_ON": 0.02}
    ker, ref = ParameterEstimator(AF, prm), ParameterEstimatorReference(AF, prm)
    t, n = 0.0, 1500
    land_at = rng.integers(n // 2, 2 * n)
    for k in range(n):
        dt = DT * (1.0 + (rng.uniform(-0.3, 0.3) if jitter else 0.0))
        t += dt
        c = np.linalg.qr(rng.normal(size=(3, 3)))[0] if rng.uniform() < 0.1 else np.eye(3)
        args = (t, dt, rng.uniform(5, 15), rng.normal(0, 0.05, 3), rng.normal(0, 1, 3) + (0, 0, 9.8),
                rng.normal(0, 0.3, 3), c, k > 20 and rng.uniform() > p_pause, k >= land_at,
                rng.uniform() < p_pause, abs(rng.normal(0, 0.3)))
        ker.update(*args)
        ref.update(*args)
        assert ker.locked == ref.locked and ker.learning_gain == ref.learning_gain
        assert ker.mass == ref.mass and ker.mass_raw == ref.mass_raw, k
        assert ker.inertia_diag == ref.inertia_diag, k
        np.testing.assert_array_equal(ker.inertia, ref.inertia)
    assert ker._b == ref._b


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 200))
def test_state_filter_kernel_computes_the_readable_step(seed, n):
    """`StateFilter` (the kernel `_complementary_step`) against `complementary_step` over random
    estimator/IMU streams (attitudes all round, the estimate on either hemisphere of q): equal
    to 1e-12 (the readable version sums the quaternion products in another order)."""
    rng = np.random.default_rng(seed)
    sf = StateFilter(dt=DT)
    p = v = q = None
    for _ in range(n):
        qm = rng.normal(size=4)
        qm /= np.linalg.norm(qm)
        pm, vm, wm = rng.normal(0, 2, 3), rng.normal(0, 2, 3), rng.normal(0, 1, 3)
        f, g = rng.normal(0, 3, 3) + (0, 0, 9.81), rng.normal(0, 1, 3)
        P, V, R, _ = sf.update_lists(pm.tolist(), vm.tolist(), qm.tolist(), wm.tolist(),
                                     f.tolist(), g.tolist(), DT)
        if p is None:                               # the filter starts on the first estimate
            p, v, q = pm, vm, qm
        K = sf._K
        p, v, q, R_ref = complementary_step(p, v, q, pm, vm, qm, g, f, DT, K, sf._k_att, sf.g)
        np.testing.assert_allclose(P, p, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(V, v, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(R, R_ref, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(sf.q, q, rtol=1e-12, atol=1e-12)
