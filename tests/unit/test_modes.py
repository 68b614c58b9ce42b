"""The approach reference of NAV_INCLINE_LAND: its speed profile, and the leash that keeps it
from running away from a vehicle that cannot follow (modes.py)."""
from __future__ import annotations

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


@pytest.mark.parametrize("speed", [1.0, 3.0, 6.0])
def test_reference_follows_the_speed_profile_for_a_tracking_vehicle(speed):
    mo, gate = approach(speed)
    fly(mo, gate, speed / m.APPROACH_ACCEL + 0.5, follow=True)
    a = mo._approach
    assert a["v"] == pytest.approx(speed)
    assert a["trim"] == pytest.approx(0.0, abs=1e-4)         # a tracking vehicle needs none
    assert np.linalg.norm(mo.ref.v) == pytest.approx(speed, rel=1e-4)
    # distance covered: the 5 m/s² ramp, then constant speed
    t_ramp = speed / m.APPROACH_ACCEL
    expected = 0.5 * m.APPROACH_ACCEL * t_ramp ** 2 + speed * 0.5
    assert float((mo.ref.p - gate) @ a["dir"]) == pytest.approx(expected, abs=speed * 2 * DT)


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
