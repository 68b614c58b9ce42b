"""The autopilot as PX4 presents it: custom-mode encoding (PX4's px4_custom_mode.h numbers),
AUTOPILOT_VERSION's capabilities, the geodetic conversion of global-frame missions, the battery
model, the arming checks and auto-disarm, the magnetometer's health (SYS_STATUS 3D_MAG)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from autopilot import px4, safety
from autopilot.hil import mag_health
from autopilot.modes import Modes
from autopilot.telemetry import Battery
from landing_contract import geo
from landing_contract.airframe import NOMINAL
from landing_contract.mavlink import incline_landing as d

# px4_custom_mode.h: main modes and AUTO sub modes, as PX4 defines them
PX4_H = {"POSCTL": (3, 0), "AUTO.TAKEOFF": (4, 2), "AUTO.LOITER": (4, 3), "AUTO.MISSION": (4, 4),
         "AUTO.RTL": (4, 5), "AUTO.LAND": (4, 6), "OFFBOARD": (6, 0)}


@pytest.mark.parametrize("name", px4.FLOWN)
def test_every_flown_mode_has_px4s_numbers_both_ways(name):
    main, sub = PX4_H[name]
    assert px4.encode(name) == (main << 16) | (sub << 24)
    assert px4.decode(main, sub) == name
    assert px4.decode_custom(px4.encode(name)) == name


def test_mavproxys_mode_196608_is_posctl_and_unknown_numbers_are_no_mode():
    assert px4.decode_custom(196608) == "POSCTL"
    assert px4.decode(4, 99) is None and px4.decode(42, 0) is None


def test_capabilities_claim_only_what_is_served():
    caps = px4.autopilot_version().capabilities
    for bit in (d.MAV_PROTOCOL_CAPABILITY_MISSION_INT, d.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
                d.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT, d.MAV_PROTOCOL_CAPABILITY_MAVLINK2):
        assert caps & bit
    for bit in (d.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET, d.MAV_PROTOCOL_CAPABILITY_FTP,
                d.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT, d.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE):
        assert not caps & bit
    # OFFBOARD is flown because SET_POSITION_TARGET_LOCAL_NED is served, and only then
    assert "OFFBOARD" in px4.FLOWN and caps & d.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED


@settings(max_examples=200, deadline=None)
@given(st.floats(-2000, 2000), st.floats(-2000, 2000), st.floats(-100, 500))
def test_geodetic_round_trip_and_distance_against_haversine(x, y, z):
    lat, lon, alt = geo.to_geodetic_deg([x, y, z])
    n, e, dn = geo.to_local(lat, lon, alt)
    assert (n, -e, -dn) == pytest.approx((x, y, z), abs=1e-6)     # flip: FLU world <-> NED
    # the great-circle distance from the origin (haversine, independent) matches the local one
    p1, p2 = math.radians(geo.HOME_LAT), math.radians(lat)
    dl = math.radians(lon - geo.HOME_LON)
    a = math.sin((p2 - p1) / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
    dist = 2 * geo.EARTH_R * math.asin(math.sqrt(a))
    assert dist == pytest.approx(math.hypot(x, y), rel=2e-3, abs=1e-3)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-3.3, 8.3), min_size=4, max_size=4), st.floats(0.05, 1.0))
def test_battery_current_balances_the_rotor_power(thrust, soc):
    b = Battery(soc=soc, consumed_ah=(1 - soc) * 2.2)
    v_oc = b.v_oc()
    b.step(thrust, 1e-3)
    w = [math.sqrt(f / NOMINAL.k_b) if f >= 0 else math.sqrt(-f / NOMINAL.k_b_rev) for f in thrust]
    k = [NOMINAL.k_tau if f >= 0 else NOMINAL.k_tau_rev for f in thrust]
    p = sum(ki * wi ** 3 for ki, wi in zip(k, w)) / b.efficiency      # tau * omega / eta
    assert (v_oc - b.r_int * b.current) * b.current == pytest.approx(p, rel=1e-9, abs=1e-9)
    assert b.soc == pytest.approx(soc - b.current * 1e-3 / 3600 / 2.2, abs=1e-12)


def test_a_hovering_vehicle_drains_its_pack_in_tens_of_minutes():
    b = Battery()
    hover = [NOMINAL.mass * 9.81 / 4] * 4
    t = 0.0
    while b.soc > 0.0 and t < 7200:
        b.step(hover, 1.0)
        t += 1.0
    assert 15 * 60 < t < 60 * 60            # a 3S 2200 mAh pack on a 1 kg quadrotor


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda q: sum(c * c for c in q) > 1e-3))
def test_tilt_is_the_angle_of_the_body_z_axis_from_vertical(q):
    q = np.array(q) / np.linalg.norm(q)
    z_body = Rotation.from_quat([q[1], q[2], q[3], q[0]]).apply([0, 0, 1])
    assert math.cos(math.radians(safety.tilt_deg(q))) == pytest.approx(z_body[2], abs=1e-9)


def state(q=(1.0, 0.0, 0.0, 0.0)):
    return {"t": 1.0, "p": np.zeros(3), "v": np.zeros(3), "q": np.array(q), "w": np.zeros(3)}


def test_arming_is_refused_upside_down_tilted_or_without_an_estimate():
    assert safety.prearm(state())[0]
    ok, why = safety.prearm(state((0.0, 1.0, 0.0, 0.0)))                  # upside down
    assert not ok and "tilted 180" in why
    half = math.radians(35) / 2
    assert not safety.prearm(state((math.cos(half), math.sin(half), 0, 0)))[0]
    assert not safety.prearm({})[0]
    s = state()
    s["v"] = np.array([math.nan, 0, 0])
    assert "not finite" in safety.prearm(s)[1]


def test_auto_disarm_two_seconds_after_a_land_and_at_a_tip_over_not_on_the_incline():
    """Landed (NAV_LAND) for COM_DISARM_LAND; tilted past PX4's 60° in flight, past 85° (on its
    side) in an incline landing, for the failure detector's trigger time."""
    mo = Modes()
    mo.arm(True, np.zeros(3))
    mo.landing = "land"
    mo.s.landed_state = d.MAV_LANDED_STATE_ON_GROUND
    w = safety.AutoDisarm()
    assert w.update(10.0, state(), mo) is None
    assert w.update(10.0 + safety.DISARM_LAND_S - 0.01, state(), mo) is None
    assert "landed" in w.update(10.0 + safety.DISARM_LAND_S, state(), mo)
    mo.landing = "incline"                      # the incline landing holds the vehicle on the slope
    w = safety.AutoDisarm()
    assert w.update(10.0, state(), mo) is None and w.update(20.0, state(), mo) is None
    flipped = state((0.0, 1.0, 0.0, 0.0))
    assert w.update(30.0, flipped, mo) is None
    assert "tip-over" in w.update(30.0 + safety.TIPOVER_S, flipped, mo)

    def tilted(deg):
        return state((math.cos(math.radians(deg) / 2), math.sin(math.radians(deg) / 2), 0.0, 0.0))
    mo.arm(True, np.zeros(3))
    for landing, deg, disarms in (("incline", 70, False), ("incline", 90, True), ("", 70, True), ("", 50, False)):
        mo.landing, w = landing, safety.AutoDisarm()
        w.update(40.0, tilted(deg), mo)
        assert (w.update(40.0 + safety.TIPOVER_S, tilted(deg), mo) is not None) == disarms, (landing, deg)


def test_offboard_flies_a_velocity_setpoint_and_holds_when_the_stream_stops():
    from autopilot import offboard
    mo = Modes()
    mo.arm(True, np.zeros(3))
    assert not mo.start_offboard(0.0)[0]                       # no stream yet
    v_ned = (0.5, 0.0, -0.2)                                   # north, up 0.2 m/s
    mo.offboard_setpoint(offboard.Setpoint(0.0, v=np.array([v_ned[0], -v_ned[1], -v_ned[2]])))
    assert mo.start_offboard(0.0) == (True, "") and mo.s.mode == "OFFBOARD"
    p = np.zeros(3)
    for k in range(1, 501):                                    # 0.5 s, setpoints at 50 Hz
        t = k * 1e-3
        if k % 20 == 0:
            mo.offboard_setpoint(offboard.Setpoint(t, v=np.array([0.5, 0.0, 0.2])))
        ref = mo.update(t, p, np.zeros(3), 0)
    assert ref.p == pytest.approx([0.25, 0.0, 0.10], abs=2e-3)   # v t, exactly integrated
    for k in range(501, 1600):                                 # the stream stops at 0.5 s
        ref = mo.update(k * 1e-3, p, np.zeros(3), 0)
    assert mo.s.mode == "AUTO.LOITER" and ("offboard_lost", pytest.approx(1.501, abs=1e-3)) in mo.s.events


def test_the_magnetometer_is_present_when_it_arrives_and_healthy_when_finite_and_earthlike():
    assert mag_health(None) == (False, False)                       # HIL_SENSOR had no mag bits
    assert mag_health((0.21, -0.01, -0.43)) == (True, True)         # Zurich's 0.48 G
    for bad in ((0.0, 0.0, 0.0), (5.0, 0.0, 0.0), (math.nan, 0.2, 0.4), (math.inf, 0.0, 0.0),
                (1e300, 1e300, 0.0)):
        assert mag_health(bad) == (True, False), bad
