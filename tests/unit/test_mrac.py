"""MRAC-NN inner loop (§2.3.3, Eq. 10-19): boundedness against wind-up, analytic checks."""
from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.control.mrac import DEFAULTS, Mrac, MracConfig, dynamic_neural_gain
from autopilot.control.outer import DEFAULTS as OUTER_DEFAULTS
from landing_contract.airframe import NOMINAL

P = {**OUTER_DEFAULTS, **DEFAULTS}
INERTIA = (NOMINAL.ixx, NOMINAL.iyy, NOMINAL.izz)
ZERO = (0.0, 0.0, 0.0)
DT = 1e-3

# A large persistent error, as a rigid arrest on an incline would hold it: 0.5 m of altitude
# error and (0.2, -0.1, 0.05) rad of attitude error that nothing can remove.
E_P = (0.0, 0.0, 0.5)
ETA_REF = (0.2, -0.1, 0.05)
P_REF = (0.0, 0.0, 1.0)


def hold(cfg: MracConfig, seconds: float, boost: bool = True):
    m = Mrac(NOMINAL, P, cfg, dt=DT)
    hist = []
    for k in range(int(round(seconds / DT))):
        m.update(E_P, ZERO, P_REF, ZERO, ZERO, ETA_REF, ZERO, ZERO, ZERO, ZERO, 1.0, INERTIA,
                 1.0, boost)
        if (k + 1) % 1000 == 0:
            hist.append((m.w_norm, m.v_norm, m.c1))
    return m, np.array(hist)


def r_bar_norm() -> float:
    lam_z = P["KP_OUT_Z"] / P["KD_OUT_Z"]
    lam_r = P["KP_IN"] / P["KD_IN"]
    return math.sqrt((lam_z * E_P[2]) ** 2 + sum((lam_r * e) ** 2 for e in ETA_REF))


@pytest.fixture(scope="module")
def held():
    paper, h_paper = hold(MracConfig(), 10.0)            # proposed: dynamic leakage + bound
    plain, h_plain = hold(MracConfig.plain_lewis(), 10.0)
    return paper, h_paper, plain, h_plain


def test_composite_error_of_the_held_case(held):
    paper, *_ = held
    assert paper.r_norm == pytest.approx(r_bar_norm())


def test_c1_follows_eq19_exactly(held):
    """Constant ‖r̄‖: ĉ1(t) = (γ‖r̄‖/σ)(1 - e^{-σt}) with the bound, γ‖r̄‖t without (ETD2 and
    its ETD1 start are exact for constant forcing)."""
    _, h_paper, _, h_plain = held
    g, s, r = P["GAMMA_C1"], P["SIGMA_C1"], r_bar_norm()
    t = np.arange(1, 11)
    np.testing.assert_allclose(h_paper[:, 2], g * r / s * (1 - np.exp(-s * t)), rtol=1e-9)
    np.testing.assert_allclose(h_plain[:, 2], g * r * t, rtol=1e-9)


def test_proposed_stays_bounded_while_plain_lewis_winds_up(held):
    paper, h_paper, plain, h_plain = held
    r = r_bar_norm()
    # Proposed: the steady-state envelope of Eq. 17 per element, |Ŵ_ij| <= |(M̂ r̄)_j| / (κ‖r̄‖)
    # with κ = ĉ1/Z_B; V̂ never exceeds its start (the leakage beats the Hebbian term here).
    kappa = paper.c1 / P["Z_B"]
    m_r = np.array([1.0 * P["KP_OUT_Z"] / P["KD_OUT_Z"] * E_P[2]]
                   + [I * P["KP_IN"] / P["KD_IN"] * e for I, e in zip(INERTIA, ETA_REF)])
    w_env = math.sqrt(30.0) * np.linalg.norm(m_r) / (kappa * r)
    assert np.all(h_paper[:, 0] <= w_env)
    assert np.all(h_paper[:, 1] <= h_paper[0, 1] + 1e-9)
    assert h_paper[-1, 2] <= P["GAMMA_C1"] * r / P["SIGMA_C1"]
    assert np.all(np.diff(h_paper[-5:, 0]) < 0) and np.all(np.diff(h_paper[-5:, 1]) < 0)
    # Plain Lewis (no leakage, no robust bound): everything keeps growing, and faster at the end.
    for col in range(3):
        assert np.all(np.diff(h_plain[:, col]) > 0)
    dw = np.diff(h_plain[:, 0])
    assert dw[-1] > dw[0]                                   # Hebbian feedback: accelerating
    assert h_plain[-1, 0] > 100 * h_paper[-1, 0]
    assert h_plain[-1, 1] > 2 * h_plain[0, 1]
    assert h_plain[-1, 2] > 20 * h_paper[-1, 2]
    print(f"\n‖Ŵ‖, ‖V̂‖, ĉ1 after 10 s  proposed: {h_paper[-1].round(3)}  "
          f"plain Lewis: {h_plain[-1].round(3)}")


@pytest.mark.parametrize("leak_mx", [0.0, 1.0])
def test_eq17_equilibrium_output(leak_mx):
    """Under a held error with V̂ frozen (Γ_V = 0, so Φ is constant) Ŵ settles where Eq. 17's
    forcing meets its leakage: Ŵ = Φ (M̂_x r̄_c)ᵀ / (κ‖r̄_c‖), so the network's output is
    (Ŵᵀ Φ)_j = ΣΦ² (M̂_x r̄_c)_j / (κ‖r̄_c‖), κ = ĉ1/Z_B = γ‖r̄_c‖/(σ_c1 Z_B): it scales with Î on
    the attitude rows (≈ 0.01 kg m²). With NN_LEAK_MX the leakage carries M̂_x's diagonal as
    well and the output is ΣΦ² r̄_j / (κ‖r̄_c‖), free of Î. (η = 0 here, so M̂_x is diagonal.)"""
    p = {**P, "GAMMA_W_SCALE": 1.4, "GAMMA_V": 0.0, "NN_LEAK_MX": leak_mx}
    m = Mrac(NOMINAL, p, MracConfig(), dt=DT)
    for _ in range(20000):
        m.update(E_P, ZERO, P_REF, ZERO, ZERO, ETA_REF, ZERO, ZERO, ZERO, ZERO, 1.0, INERTIA,
                 1.0, False)
    r = np.array(m.r_bar)
    nr = np.linalg.norm(r)
    kappa = P["GAMMA_C1"] * nr / (P["SIGMA_C1"] * P["Z_B"])
    assert m.c1 / P["Z_B"] == pytest.approx(kappa, rel=1e-9)
    weight = np.ones(4) if leak_mx else np.array([1.0, *INERTIA])
    phi2 = float(np.dot(m._phi, m._phi))
    np.testing.assert_allclose(m.nn_out, phi2 * weight * r / (kappa * nr), rtol=1e-6)


def test_static_leakage_is_not_enough():
    """The conventional e-modification (no_rules) still winds up under the held error."""
    _, h = hold(MracConfig(leakage="static"), 6.0)
    assert np.all(np.diff(h[:, 0]) > 0) and h[-1, 1] > h[0, 1]


def test_dynamic_neural_gain_eq12():
    zb, ks, es, kk = P["Z_B"], P["K_SAFE"], P["ETA_S"], P["K_S"]
    assert dynamic_neural_gain(0.0, 0.0, zb, ks, es, kk) == zb
    vals = [dynamic_neural_gain(c, r, zb, ks, es, kk) for c, r in
            [(0, 0.1), (1, 1), (10, 3), (50, 10), (500, 100)]]
    assert all(a < b for a, b in zip(vals, vals[1:]))
    assert vals[-1] == pytest.approx(ks) and vals[-1] <= ks


def test_pd_torque_by_hand():
    """nn=False, K_nn_eff = Z_B: τ_x = I_xx (Z_B K_d + K_z Z_B) Λ e_φ at level attitude."""
    m = Mrac(NOMINAL, P, MracConfig(nn=False, dynamic_gain=False))
    e_phi = 0.1
    u_nn3, tx, ty, tz = m.update(ZERO, ZERO, ZERO, ZERO, ZERO, (e_phi, 0.0, 0.0), ZERO, ZERO,
                                 ZERO, ZERO, 1.0, INERTIA)
    zb, kz, kd, kp = P["Z_B"], P["K_Z"], P["KD_IN"], P["KP_IN"]
    assert tx == pytest.approx(NOMINAL.ixx * (zb * kd + kz * zb) * (kp / kd) * e_phi)
    assert (u_nn3, ty, tz) == (0.0, 0.0, 0.0)
    assert m.w_norm == 0.0 and m.v_norm == 0.0


def t_eul(phi, theta):
    """Eq. A2, written out independently."""
    return np.array([[1, 0, -math.sin(theta)],
                     [0, math.cos(phi), math.cos(theta) * math.sin(phi)],
                     [0, -math.sin(phi), math.cos(theta) * math.cos(phi)]])


def test_kinematic_correction_eq14():
    """Zero error (η = η_ref, η̇ = η̇_ref): τ = Î Ṫ_eul η̇_ref, Ṫ by a central difference."""
    eta = (0.3, -0.2, 0.1)
    eta_d = (0.5, -0.7, 0.9)
    omega = t_eul(*eta[:2]) @ np.array(eta_d)
    m = Mrac(NOMINAL, P, MracConfig(nn=False, dynamic_gain=False))
    _, tx, ty, tz = m.update(ZERO, ZERO, ZERO, ZERO, ZERO, eta, eta_d, ZERO, eta, omega, 1.0,
                             INERTIA)
    h = 1e-6
    e1 = np.array(eta[:2]) + h * np.array(eta_d[:2])
    e0 = np.array(eta[:2]) - h * np.array(eta_d[:2])
    tdot = (t_eul(*e1) - t_eul(*e0)) / (2 * h)
    want = np.array(INERTIA) * (tdot @ np.array(eta_d))
    np.testing.assert_allclose([tx, ty, tz], want, rtol=1e-6, atol=1e-10)
    assert m.r_norm == pytest.approx(0.0, abs=1e-12)


def test_yaw_error_wraps():
    m = Mrac(NOMINAL, P, MracConfig(nn=False, dynamic_gain=False))
    m.update(ZERO, ZERO, ZERO, ZERO, ZERO, (0.0, 0.0, math.pi - 0.01), ZERO, ZERO,
             (0.0, 0.0, -math.pi + 0.01), ZERO, 1.0, INERTIA)
    assert m.r_norm == pytest.approx(P["KP_IN"] / P["KD_IN"] * 0.02)


def test_weights_layout_and_reset():
    m, _ = hold(MracConfig(), 0.5)
    W = m.W
    assert W.shape == (30, 6) and not W[:, :2].any() and W[:, 2:].any()
    assert m.V.shape == (30, 30)
    v0 = Mrac(NOMINAL, P).V.copy()
    m.reset()
    np.testing.assert_array_equal(m.V, v0)          # seeded initial V̂
    assert m.c1 == 0.0 and m.w_norm == 0.0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_compiled_cycle_matches_the_equations_restated_in_numpy(seed):
    """Eq. 10 (Φ = tanh(V̂ᵀ X_nn)), Eq. 17-18 (two ETD2 steps of the rank-one Hebbian forcing with
    the dynamic leakage κ = ĉ1/Z_B) and Eq. 19, in plain numpy against `_mrac_cycle`."""
    from autopilot.control.filters import etd1_coefficients, etd2_coefficients

    rng = np.random.default_rng(seed)
    m = Mrac(NOMINAL, P, MracConfig(), dt=DT, seed=seed)
    lam = np.array(m.lam)
    gw = np.array(m.gamma_w)
    Wf = np.zeros((30, 6))                                  # Ŵ with its x, y columns
    V = m.V.copy()
    c1, f_prev, forcing_prev = 0.0, None, None
    m_hat, I = 1.3, np.array(INERTIA)
    for k in range(3):
        e_p, e_v = rng.normal(0, 0.2, 3), rng.normal(0, 0.3, 3)
        p_ref, v_ref, a_ref = rng.normal(0, 1, 3), rng.normal(0, 1, 3), rng.normal(0, 1, 3)
        eta_ref, eta_d, eta_dd = rng.normal(0, 0.1, 3), rng.normal(0, 0.2, 3), rng.normal(0, 1, 3)
        eta, omega = np.zeros(3), rng.normal(0, 0.2, 3)    # η = 0: T_eul = I, η̇ = ω
        m.update(e_p.tolist(), e_v.tolist(), p_ref.tolist(), v_ref.tolist(), a_ref.tolist(),
                 tuple(eta_ref), tuple(eta_d), tuple(eta_dd), tuple(eta), tuple(omega), m_hat,
                 INERTIA, 1.0, False)
        e_eta, ed_eta = eta_ref - eta, eta_d - omega
        X = np.concatenate([e_p, e_eta, e_v, ed_eta, p_ref, eta_ref, v_ref, eta_d, a_ref, eta_dd])
        r = np.concatenate([e_v, ed_eta]) + lam * np.concatenate([e_p, e_eta])
        r[:2] = 0.0                                         # P = diag(0, 0, 1, 1, 1, 1)
        nr = np.linalg.norm(r)
        phi = np.tanh(V.T @ X)                              # Eq. 10
        np.testing.assert_allclose(m._PH[0], phi, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(m.nn_out, (Wf.T @ phi)[2:], rtol=1e-12, atol=1e-15)
        kappa = c1 / P["Z_B"]
        Mr = np.concatenate([[0.0, 0.0, m_hat * r[2]], I * r[3:]])
        fW = np.outer(phi, gw * Mr)                         # Eq. 17's forcing Φ (Γ_W M̂_x r̄_c)ᵀ
        fV = P["GAMMA_V"] * nr * np.outer(X, phi)           # Eq. 18's forcing
        aW, aV = -kappa * nr * gw, -kappa * nr * P["GAMMA_V"]
        if forcing_prev is None:                            # ETD1 start
            (EW, cW), (EV, cV) = etd1_coefficients(aW, DT), etd1_coefficients(aV, DT)
            Wf, V = EW * Wf + cW * fW, EV * V + cV * fV
        else:
            (EW, nW, pW), (EV, nV, pV) = etd2_coefficients(aW, DT), etd2_coefficients(aV, DT)
            Wf = EW * Wf + nW * fW + pW * forcing_prev[0]
            V = EV * V + nV * fV + pV * forcing_prev[1]
        forcing_prev = (fW, fV)
        f = P["GAMMA_C1"] * nr                              # Eq. 19
        if f_prev is None:
            E, c = etd1_coefficients(-P["SIGMA_C1"], DT)
            c1 = E * c1 + c * f
        else:
            E, cn, cp = etd2_coefficients(-P["SIGMA_C1"], DT)
            c1 = E * c1 + cn * f + cp * f_prev
        f_prev = f
        np.testing.assert_allclose(m.W, Wf, rtol=1e-12, atol=1e-18)
        np.testing.assert_allclose(m.V, V, rtol=1e-12, atol=1e-18)
        assert m.c1 == pytest.approx(c1, rel=1e-13)
        assert m.w_norm == pytest.approx(np.linalg.norm(Wf), rel=1e-12)


@pytest.mark.parametrize("a", [0.0, -1e-9, -0.05, -99.0, -100.0, -101.0, -3000.0, 40.0])
def test_compiled_etd_coefficients_are_the_filters_ones(a):
    from autopilot.control.filters import etd1_coefficients, etd2_coefficients
    from autopilot.control.mrac import etd1_scalar, etd2_scalar

    np.testing.assert_allclose(etd2_scalar(a, DT), etd2_coefficients(a, DT), rtol=1e-15, atol=0)
    np.testing.assert_allclose(etd1_scalar(a, DT), etd1_coefficients(a, DT), rtol=1e-15, atol=0)


def test_the_outer_loops_out_array_is_the_mracs_ref_layout():
    """`Mrac.cycle` reads the outer loop's `out` as its `ref`: the slots must agree."""
    from autopilot.control import mrac, outer

    assert [outer._O_EP, outer._O_EV, outer._O_PREF, outer._O_VREF, outer._O_AREF, outer._O_ETAR,
            outer._O_ETAD, outer._O_ETADD] == [mrac.R_EP, mrac.R_EV, mrac.R_PREF, mrac.R_VREF,
                                               mrac.R_AREF, mrac.R_ETAR, mrac.R_ETAD, mrac.R_ETADD]
    assert outer._O_ETADD + 3 == mrac.N_REF


def test_the_kernels_read_the_state_filters_estimate_layout():
    """The outer loop's, the MRAC's and the anchoring's kernels read `StateFilter.est`: their
    slots must agree."""
    from autopilot.control import estimation, mrac, outer

    assert (outer._E_P, outer._E_V, outer._E_ETA, outer.N_EST) == (
        estimation.E_P, estimation.E_V, estimation.E_ETA, estimation.N_EST)
    assert (mrac._E_ETA, mrac._E_OMEGA, mrac.N_EST) == (
        estimation.E_ETA, estimation.E_OMEGA, estimation.N_EST)
    from autopilot.control import zmp

    assert (zmp._E_V, zmp._E_OMEGA, zmp.N_EST) == (estimation.E_V, estimation.E_OMEGA,
                                                   estimation.N_EST)
