"""The approach reference of NAV_INCLINE_LAND: its speed profile, and the leash that keeps it
from running away from a vehicle that cannot follow (modes.py)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot import modes as m
from landing_contract.mavlink import incline_landing as d

DT = 0.001


def approach(speed: float, direction_ned=(0.0, 0.0, 1.0), touchdown_ned=(0.0, 0.0, 0.0)):
    """Modes armed and on the approach line at the gate, with the reference there."""
    mo = m.Modes()
    mo.arm(True, np.zeros(3))
    item = m.Item(d.MAV_CMD_NAV_INCLINE_LAND, (speed, *direction_ned), *touchdown_ned)
    mo.incline_land(np.zeros(3), item)
    gate = mo._target.copy()
    mo.ref.p = gate.copy()
    mo._phase = "descend"
    return mo, gate


def fly(mo, gate, seconds, follow: bool):
    """Step the mode for `seconds`; the vehicle either sits at the gate or follows the
    reference exactly. Returns the largest lead of the reference along the line."""
    a_dir = mo._approach["dir"]
    p, v, lead = gate.copy(), np.zeros(3), 0.0
    for k in range(int(seconds / DT)):
        ref = mo.update((k + 1) * DT, p, v, 0)
        lead = max(lead, float((ref.p - p) @ a_dir))
        if follow:
            p, v = ref.p.copy(), ref.v.copy()
    return lead


def ramp_time(speed: float) -> float:
    """Duration of the jerk-limited ramp to `speed` (APPROACH_JERK, APPROACH_ACCEL): two jerk
    phases and, if the speed needs it, one at full acceleration."""
    J, A = m.APPROACH_JERK, m.APPROACH_ACCEL
    return 2.0 * math.sqrt(speed / J) if speed <= A * A / J else speed / A + A / J


@pytest.mark.parametrize("speed", [1.0, 3.0, 6.0])
def test_reference_follows_the_speed_profile_for_a_tracking_vehicle(speed):
    mo, gate = approach(speed)
    a_dir = mo._approach["dir"]
    T = ramp_time(speed)
    p, acc = gate.copy(), []
    for k in range(int((T + 0.5) / DT)):
        ref = mo.update((k + 1) * DT, p, np.zeros(3) if k == 0 else ref.v.copy(), 0)
        p = ref.p.copy()
        acc.append(float(ref.a @ a_dir))
    a = mo._approach
    assert a["v"] == pytest.approx(speed)
    assert a["trim"] == pytest.approx(0.0, abs=1e-4)         # a tracking vehicle needs none
    assert np.linalg.norm(mo.ref.v) == pytest.approx(speed, rel=1e-4)
    # the acceleration ramps in and out: bounded, jerk-limited, zero once at speed
    acc = np.array(acc)
    assert acc.max() <= m.APPROACH_ACCEL + 1e-9 and acc.min() >= 0.0
    assert np.abs(np.diff(acc)).max() <= 2 * m.APPROACH_JERK * DT + 1e-9   # (the last: within
    assert acc[0] <= m.APPROACH_JERK * DT + 1e-9 and acc[-1] == 0.0   # one step's rounding)
    # distance covered: the S-curve's (symmetric about its middle: mean speed v/2), then
    # constant speed
    expected = speed * T / 2 + speed * 0.5
    assert float((mo.ref.p - gate) @ a["dir"]) == pytest.approx(expected, abs=0.01 * speed)


@pytest.mark.parametrize("dist", [0.05, 0.5, 3.0])
def test_a_leg_is_smooth_and_stops_at_its_target(dist):
    """_goto: a trapezoid (GOTO_ACCEL, CRUISE_SPEED) smoothed by a critically damped filter:
    continuous velocity and acceleration, bounded jerk, no overshoot, at rest on the target."""
    mo = m.Modes()
    mo.arm(True, np.zeros(3))
    target = np.array([dist, 0.0, 0.0])
    p = v = np.zeros(3)
    xs, vs, accs = [], [], []
    done = False
    for k in range(int(10.0 / DT)):
        done = mo._goto(p, target, v, m.CRUISE_SPEED, DT)
        r = mo.ref
        p, v = r.p.copy(), r.v.copy()                     # a vehicle that tracks exactly
        xs.append(r.p[0]), vs.append(r.v[0]), accs.append(r.a[0])
        if done:
            break
    assert done and np.array_equal(mo.ref.p, target) and not mo.ref.v.any()
    xs, vs, accs = map(np.array, (xs, vs, accs))
    assert xs.max() <= dist + 1e-12 and vs.min() >= -1e-12           # no overshoot, no reversal
    assert vs.max() <= m.CRUISE_SPEED and np.abs(accs).max() <= m.GOTO_ACCEL * 1.05
    jerk = np.abs(np.diff(accs[:-1])) / DT                              # (the last step snaps)
    assert jerk.max() <= 1.05 * m.GOTO_ACCEL * m.GOTO_OMEGA
    print(f"\n{dist} m: {len(xs) * DT:.2f} s, peak speed {vs.max():.2f} m/s, "
          f"peak |a| {np.abs(accs).max():.2f} m/s², peak jerk {jerk.max():.1f} m/s³")


@pytest.mark.parametrize("speed", [1.0, 3.0, 6.0])
def test_reference_stays_on_its_leash_and_the_trim_does_not_wind_up(speed):
    """A vehicle that does not move at all (the worst case of one that cannot follow)."""
    mo, gate = approach(speed)
    lead = fly(mo, gate, 2.0, follow=False)
    trim = mo._approach["trim"]
    leash = m.APPROACH_LEAD_M + m.APPROACH_LEAD_S * speed
    assert lead <= leash + speed * DT
    assert lead >= leash - speed * DT                         # and it does go that far
    # the trim integrated only while the reference was within half a leash, then froze
    t_half = 0.5 * leash / speed + 0.5 * speed / m.APPROACH_ACCEL
    assert 0.0 <= trim <= m.APPROACH_TRIM_GAIN * speed * t_half
    assert fly(mo, gate, 3.0, follow=False) <= leash + speed * DT
    assert mo._approach["trim"] == trim
    # on the leash the reference waits, and its velocity says so
    assert np.linalg.norm(mo.ref.v) == 0.0 and np.linalg.norm(mo.ref.a) == 0.0


def test_on_the_leash_the_reference_moves_with_the_vehicle():
    """A vehicle that descends at half the requested speed: the reference keeps its lead and
    moves at the vehicle's speed (so a controller that integrates v_ref stays with it)."""
    speed = 4.0
    mo, gate = approach(speed)
    a_dir = mo._approach["dir"]
    p, v = gate.copy(), a_dir * 0.5 * speed
    leash = m.APPROACH_LEAD_M + m.APPROACH_LEAD_S * speed
    for k in range(int(4.0 / DT)):
        ref = mo.update((k + 1) * DT, p, v, 0)
        p = p + v * DT
    assert float((ref.p - p) @ a_dir) == pytest.approx(leash, abs=2 * speed * DT)
    assert ref.v == pytest.approx(v)
