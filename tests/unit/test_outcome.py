"""Eq. 30 by hand, and the judge's verdicts on synthetic truth."""
import pytest

from landing_contract.outcome import J_FAIL, Judge, Outcome, Rules, penalty

LEVEL = (1.0, 0.0, 0.0, 0.0)


def test_penalty_eq30_worked_by_hand():
    assert penalty(Outcome(done=True, success=True, drift=0.2, t_stab=1.5)) == pytest.approx(500 * 0.2 + 100 * 1.5)
    assert penalty(Outcome(done=True, success=True, drift=12.0, t_stab=45.0)) == pytest.approx(5000 + 3000)
    assert penalty(Outcome(done=True, success=True, drift=-0.5, t_stab=-1.0)) == pytest.approx(250.0)
    assert penalty(Outcome(done=True, success=False)) == J_FAIL == 20000


def fly(judge, t0, t1, **kw):
    o = None
    t = t0
    while t < t1 - 1e-12:
        args = dict(p=(0, 0, 1), q=LEVEL, v=(0, 0, 0), w=(0, 0, 0), on_platform=0, on_ground=False)
        args.update(kw)
        o = judge.feed(t, **args)
        t = round(t + 0.001, 6)
    return o


def test_settles_after_impact_with_stabilisation_time_and_drift():
    j = Judge(Rules(settle_hold_s=0.5))
    fly(j, 0.0, 1.0, on_ground=True)                   # on the ground before take-off
    fly(j, 1.0, 2.0, v=(0, 0, 1))                      # airborne
    fly(j, 2.0, 2.3, on_platform=0b1111, v=(0.1, 0, 0), p=(0, 0, 1))   # sliding
    o = fly(j, 2.3, 3.0, on_platform=0b1111, p=(0.03, 0.04, 1))
    assert o.done and o.success and o.reason == "settled"
    assert o.t_impact == pytest.approx(2.0) and o.t_stab == pytest.approx(0.3, abs=2e-3)
    assert o.drift == pytest.approx(0.05)


def test_tilt_over_120_degrees_is_failure():
    j = Judge()
    fly(j, 0.0, 0.5)
    fly(j, 0.5, 0.6, on_platform=1)
    # 125° about x: q = (cos 62.5°, sin 62.5°, 0, 0), q_x² = 0.787 > 0.75
    import math
    o = fly(j, 0.6, 0.7, on_platform=1, q=(math.cos(math.radians(62.5)), math.sin(math.radians(62.5)), 0, 0))
    assert o.done and not o.success and o.reason == "tilt"


def test_separation_from_platform_is_failure():
    j = Judge(Rules(separation_s=0.2))
    fly(j, 0.0, 0.5)
    fly(j, 0.5, 0.6, on_platform=1, v=(1, 0, 0))
    o = fly(j, 0.6, 1.0, v=(1, 0, 0))
    assert o.done and o.reason == "separation"
    j2 = Judge()
    fly(j2, 0.0, 0.5)
    fly(j2, 0.5, 0.6, on_platform=1, v=(1, 0, 0))
    assert fly(j2, 0.6, 0.7, on_ground=True, v=(1, 0, 0)).reason == "separation"


def test_no_stabilisation_within_horizon_is_failure():
    j = Judge(Rules(horizon_s=1.0))
    fly(j, 0.0, 0.5)
    o = fly(j, 0.5, 1.6, on_platform=1, v=(0.5, 0, 0))
    assert o.done and o.reason == "unsettled" and not o.success


def climb(judge, t1, rate):
    """From the ground at (4, 0, 0.25) straight up at `rate` m/s until t1 or the verdict."""
    t, o = 0.0, None
    while t < t1 - 1e-12 and not judge.out.done:
        o = judge.feed(t, (4.0, 0.0, 0.25 + rate * t), LEVEL, (0, 0, rate), (0, 0, 0), 0,
                       t < 0.1)
        t = round(t + 0.001, 6)
    return o


def test_a_vehicle_that_climbs_away_is_a_flyaway_past_max_range():
    o = climb(Judge(Rules(max_range_m=50.0)), 60.0, 2.0)
    assert o.done and not o.success and o.reason == "flyaway"
    assert o.t_end == pytest.approx(25.0, abs=2e-3)              # 50 m at 2 m/s
    assert penalty(o) == J_FAIL
    o = climb(Judge(Rules(max_range_m=50.0)), 20.0, 2.0)          # 40 m up: still flying
    assert not o.done


def test_zmp_error_against_fhan_filtered_truth():
    from landing_contract.fhan import TrackingDifferentiator
    from gcs.score import FHAN_H, FHAN_R, zmp_error

    ts = [round(k * 1e-3, 6) for k in range(1000)]
    # the truth steps from (0.05, -0.02) to (0.10, 0.04) m at 0.3 s; its filter starts at rest
    # on the first loaded sample, as the estimator's does (Alg. 1)
    truth = {t: ((0.05, -0.02) if t < 0.3 else (0.10, 0.04)) + (1,) for t in ts}
    td = TrackingDifferentiator(FHAN_R, FHAN_H, 1e-3, n=2)
    td.reset([0.05, -0.02])
    perfect = {t: tuple(td.step(list(truth[t][:2]))[0]) for t in ts}
    assert perfect[0.3][0] == pytest.approx(0.05, abs=1e-3)        # the filter lags the step
    rmse, worst = zmp_error(truth, perfect, 0.0, 1.0)
    assert rmse == pytest.approx(0.0, abs=1e-12) and worst == pytest.approx(0.0, abs=1e-12)
    off = {t: (x + 0.03, y - 0.04) for t, (x, y) in perfect.items()}      # a 5 cm constant error
    rmse, worst = zmp_error(truth, off, 0.0, 1.0)
    assert rmse == pytest.approx(0.05) and worst == pytest.approx(0.05)


def test_zmp_error_counts_only_the_loaded_samples_of_a_rebound():
    """A touchdown, a 40 ms rebound on which the platform carries no load (Eq. A22's F_grf,z
    near 0: the truth's ZMP runs to kilometres, as logged at 30°, 2 m/s, seed 5), and a second
    touchdown at another ZMP. The estimate is 5 cm off wherever the truth is loaded and at
    (0, 0) during the rebound: the error is the 5 cm, and the truth's filter restarts at the
    second touchdown's ZMP."""
    from gcs.score import zmp_error

    ts = [round(k * 1e-3, 6) for k in range(600)]
    truth, estimate = {}, {}
    for t in ts:
        if 0.2 <= t < 0.24:
            truth[t] = (1.4e4, -1.5e4, 0)
            estimate[t] = (0.0, 0.0)
        else:
            x, y = (-0.2, 0.0) if t < 0.2 else (0.1, -0.1)
            truth[t] = (x, y, 1)
            estimate[t] = (x, y + 0.05)
    rmse, worst = zmp_error(truth, estimate, 0.0, 1.0)
    assert rmse == pytest.approx(0.05) and worst == pytest.approx(0.05)
    # the same flight counted on every sample Bullet lists a contact for: tens of metres
    rmse, worst = zmp_error({t: (x, y, 1) for t, (x, y, _) in truth.items()}, estimate, 0.0, 1.0)
    assert worst > 10.0


def test_hold_figures_of_a_hover_with_a_known_offset():
    """A 2 s climb (a moving reference), a 6 s hold at a fixed reference, then an approach:
    the hold is found from the reference alone; the vehicle sits 3 cm east and 4 cm low of it
    over the hold's last 4 s (after a 20 cm arrival error before that, which must not count)."""
    from gcs.score import HOLD_SETTLED_S, hold_figures

    ts = [round(k * 1e-3, 6) for k in range(10001)]
    control, truth = [], {}
    for t in ts:
        ref = [0.0, 0.0, t] if t < 2.0 else ([0.0, 0.0, 2.0] if t <= 8.0 else [t - 8.0, 0.0, 2.0])
        control.append((t, ref, 1.515 if t >= 1.0 else 1.4))
        err = [0.2, 0.0, 0.0] if t < 8.0 - HOLD_SETTLED_S else [0.03, 0.0, -0.04]
        truth[t] = [r + e for r, e in zip(ref, err)]
    (t0, t1), rms, mass_error = hold_figures(control, truth, 1.5)
    assert t0 == pytest.approx(2.0, abs=2e-3) and t1 == pytest.approx(8.0, abs=2e-3)
    assert rms == pytest.approx(0.05, rel=1e-9)
    assert mass_error == pytest.approx(0.01)
    assert hold_figures(control[:1], truth, 1.5) == (None, None, None)
