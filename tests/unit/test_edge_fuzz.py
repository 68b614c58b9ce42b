"""Hostile input at every MAVLink edge, in-process against the real handler objects over real
loopback sockets: arbitrary bytes, and valid frames whose float fields are arbitrary (NaN,
±inf, huge). Each handler survives, and what it sends and applies stays finite."""
import math
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from autopilot.control import load_variants
from autopilot.gcs_link import GcsLink, ParamTable
from autopilot.hil import RESET, HilClient, mag_health
from autopilot.modes import Modes
from landing_contract import hil
from landing_contract.controllers import PARAMS
from landing_contract.mavlink import incline_landing as d
from landing_contract.mavudp import FRAME_MAX, MavUdp, local
from landing_contract.ports import Ports, free_instance, release_instance

FUZZ = settings(max_examples=300, deadline=None, suppress_health_check=list(HealthCheck))
f32 = st.one_of(st.floats(width=32), st.sampled_from([math.nan, math.inf, -math.inf, 3.4e38, -3.4e38,
                                                       1e9, -1e9, 0.0]))
u8, u16, i32 = st.integers(0, 255), st.integers(0, 65535), st.integers(-2**31, 2**31 - 1)
COMMANDS = [d.MAV_CMD_COMPONENT_ARM_DISARM, d.MAV_CMD_NAV_TAKEOFF, d.MAV_CMD_NAV_LAND,
            d.MAV_CMD_NAV_INCLINE_LAND, d.MAV_CMD_MISSION_START, d.MAV_CMD_DO_CHANGE_SPEED,
            d.MAV_CMD_DO_SET_MODE, d.MAV_CMD_REQUEST_MESSAGE, d.MAV_CMD_SET_MESSAGE_INTERVAL]
NAMES = ["CTRL_VARIANT", *sorted(PARAMS)[:20], "NOPE"]


#: fields whose NaN is MAVLink's own "unknown" (common.xml), not a value
NAN_MEANS_UNKNOWN = {("ALTITUDE", "altitude_terrain")}


def _finite_fields(m) -> bool:
    for name in m.get_fieldnames():
        if (m.get_type(), name) in NAN_MEANS_UNKNOWN:
            continue
        v = getattr(m, name)
        for x in (v if isinstance(v, list) else [v]):
            if isinstance(x, float) and not math.isfinite(x):
                return False
    return True


def _drain(link: MavUdp, timeout: float = 0.02) -> list:
    out = []
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        link.wait(0.005)
        out += [m for m, _a, _r in link.recv()]
    return out


@pytest.fixture(scope="module")
def instance():
    n = free_instance(80)
    yield n
    release_instance(n)


# -- the GCS link -------------------------------------------------------------------------------
gcs_message = st.one_of(
    st.builds(d.MAVLink_command_long_message, st.just(1), st.just(1),
              st.one_of(st.sampled_from(COMMANDS), u16), u8, f32, f32, f32, f32, f32, f32, f32),
    st.builds(d.MAVLink_command_int_message, st.just(1), st.just(1), u8,
              st.one_of(st.sampled_from(COMMANDS), u16), u8, u8, f32, f32, f32, f32, i32, i32, f32),
    st.builds(d.MAVLink_param_set_message, st.just(1), st.just(1),
              st.one_of(st.sampled_from(NAMES).map(str.encode), st.binary(max_size=16)), f32, u8),
    st.builds(d.MAVLink_param_request_read_message, st.just(1), st.just(1),
              st.sampled_from(NAMES).map(str.encode), st.integers(-32768, 32767)),
    st.builds(d.MAVLink_mission_count_message, st.just(1), st.just(1), st.integers(0, 5), st.integers(0, 3)),
    st.builds(d.MAVLink_mission_item_int_message, st.just(1), st.just(1), st.integers(0, 4),
              st.sampled_from([d.MAV_FRAME_LOCAL_NED, d.MAV_FRAME_MISSION, 3]),
              st.one_of(st.sampled_from(COMMANDS + [d.MAV_CMD_NAV_WAYPOINT]), u16), u8, u8,
              f32, f32, f32, f32, i32, i32, f32, st.integers(0, 3)),
    st.builds(d.MAVLink_mission_request_int_message, st.just(1), st.just(1), u16, u8),
    st.builds(d.MAVLink_mission_request_list_message, st.just(1), st.just(1), u8),
    st.builds(d.MAVLink_mission_clear_all_message, st.just(1), st.just(1), u8),
)


@pytest.fixture(scope="module")
def gcs_end(instance):
    registry = load_variants()
    box = {"ctl": registry["baseline"]()}

    def switch(n):
        box["ctl"] = registry[n]()
    params = ParamTable(sorted(registry), lambda: box["ctl"], switch)
    link = GcsLink(Ports(instance), Modes(), params)
    link.on_arm = lambda: None
    ground = MavUdp.ephemeral(255, d.MAV_COMP_ID_MISSIONPLANNER)
    link.peers = {local(ground.port)}
    yield link, ground, box
    link.close()
    ground.close()


@FUZZ
@given(st.lists(st.one_of(gcs_message, st.binary(max_size=2 * FRAME_MAX)), min_size=1, max_size=6))
def test_the_gcs_link_survives_anything_and_stays_finite(gcs_end, inputs):
    link, ground, box = gcs_end
    for x in inputs:
        data = x if isinstance(x, bytes) else ground.pack([x])
        ground.send_raw(data, local(link.link.port))
    end = time.monotonic() + 0.05
    while time.monotonic() < end and link.link.wait(0.005):
        link.poll()                                   # never raises
    # the flight it would now fly, and the telemetry it would send, are finite
    p, v = np.array([0.1, -0.2, 0.3]), np.zeros(3)
    link.state = {"t": 1.0, "p": p, "v": v, "q": np.array([1.0, 0, 0, 0]), "w": np.zeros(3)}
    for k in range(3):
        ref = link.modes.update(1.0 + k * 1e-3, p, v, 0)
        assert np.isfinite(ref.p).all() and np.isfinite(ref.v).all() and np.isfinite(ref.a).all()
    link.stream(link.state["t"])
    link._next = {k: 0.0 for k in link._next}
    for m in _drain(ground):
        assert _finite_fields(m), m
    assert all(math.isfinite(v) for v in box["ctl"].params.values())
    link.modes.arm(False, p)


def test_named_probes_are_denied_with_an_ack(gcs_end):
    """The issue's probes: COMMAND_LONG 300 with NaN, 176 with inf, PARAM_SET CTRL_VARIANT NaN."""
    link, ground, box = gcs_end
    dest = local(link.link.port)
    time.sleep(0.1)
    while link.link.wait(0.05):              # what the fuzz above may have left in the socket
        link.poll()
    _drain(ground, 0.1)
    before = link.edge.rejected
    for cmd, p in ((300, [math.nan] + [0.0] * 6), (176, [1.0, math.inf] + [0.0] * 5)):
        ground.send([d.MAVLink_command_long_message(1, 1, cmd, 0, *p)], dest)
        link.link.wait(0.5)
        link.poll()
        acks = [m for m in _drain(ground, 0.2) if m.get_type() == "COMMAND_ACK"]
        assert acks and acks[-1].command == cmd and acks[-1].result == d.MAV_RESULT_DENIED
    ground.send([d.MAVLink_param_set_message(1, 1, b"CTRL_VARIANT", math.nan, 9)], dest)
    link.link.wait(0.5)
    link.poll()
    got = _drain(ground, 0.2)
    assert any(m.get_type() == "STATUSTEXT" for m in got)
    assert box["ctl"].name == "baseline" and link.edge.rejected == before + 3


def test_an_oversized_datagram_is_dropped_before_parsing(gcs_end):
    link, ground, _ = gcs_end
    n = link.link.dropped["oversize"]
    ground.send_raw(b"\xfd" * 60000, local(link.link.port))
    link.link.wait(0.5)
    link.poll()
    assert link.link.dropped["oversize"] == n + 1


# -- the HIL link, the autopilot's end ----------------------------------------------------------
vec3 = st.tuples(f32, f32, f32)


def _sample_frames(mav, t_us, a, g, p, q, v, w, sw, mag=(0.0, 0.0, 0.0)):
    """The vehicle's three frames with arbitrary fields (not via SensorSample: its NED
    conversion would already turn inf into NaN)."""
    return b"".join(m.pack(mav) for m in (
        d.MAVLink_hil_sensor_message(t_us, *a, *g, *mag, 0.0, 0.0, 0.0, 0.0,
                                     hil.SENSOR_FIELDS, 0),
        d.MAVLink_odometry_message(t_us, d.MAV_FRAME_LOCAL_NED, d.MAV_FRAME_BODY_FRD, *p, list(q), *v,
                                   *w, [math.nan] * 21, [math.nan] * 21, 0, d.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100),
        d.MAVLink_landing_gear_switches_message(t_us, sw)))


@pytest.fixture(scope="module")
def hil_end(instance):
    client = HilClient(Ports(instance))
    vehicle = MavUdp.bind(Ports(instance).hil, hil.SYSTEM, hil.COMP_VEHICLE)
    stranger = MavUdp.ephemeral(hil.SYSTEM, hil.COMP_VEHICLE)
    yield client, vehicle, stranger
    client.close()
    vehicle.close()
    stranger.close()


@FUZZ
@given(st.lists(st.one_of(
    st.tuples(st.integers(0, 2**63), vec3, vec3, vec3, st.tuples(f32, f32, f32, f32), vec3, vec3,
              st.integers(0, 255), vec3),
    st.binary(max_size=4 * FRAME_MAX)), min_size=1, max_size=5))
def test_the_hil_client_flies_only_finite_samples_and_answers_finitely(hil_end, inputs):
    client, vehicle, _ = hil_end
    for x in inputs:
        data = x if isinstance(x, bytes) else _sample_frames(vehicle.mav, *x)
        vehicle.send_raw(data, local(client.link.port))
    got = []
    end = time.monotonic() + 0.05
    while time.monotonic() < end and client.link.wait(0.005):
        got += client.poll()
    for s in got:
        if s is RESET:
            continue
        for name in ("accel", "gyro", "p", "q", "v", "w"):
            assert np.isfinite(getattr(s, name)).all()
        present, healthy = mag_health(s.mag)         # any magnetometer reading: judged, no crash
        assert present and (not healthy or all(math.isfinite(c) for c in s.mag))
        client.send_actuators(s.t_us, [math.nan, 2.0, 0.1, -0.1], True, True)   # held instead
    for m in _drain(vehicle):
        if m.get_type() == "HIL_ACTUATOR_CONTROLS":
            assert all(math.isfinite(c) and abs(c) <= 1.0 for c in m.controls)


def test_a_stranger_on_the_hil_link_is_not_heard(hil_end):
    """Pinned peer: a valid sample and a reset from another address are dropped, counted."""
    client, vehicle, stranger = hil_end
    time.sleep(0.1)
    while client.link.wait(0.05):            # what the fuzz above may have left in the socket
        client.poll()
    q = (1.0, 0.0, 0.0, 0.0)
    n = client.link.dropped["stranger"]
    stranger.send_raw(_sample_frames(stranger.mav, 5, (0, 0, -9.8), (0, 0, 0), (0, 0, 0), q, (0, 0, 0),
                                     (0, 0, 0), 0), local(client.link.port))
    stranger.send([hil.reset_message(0)], local(client.link.port))
    got, end = [], time.monotonic() + 5.0
    while client.link.dropped["stranger"] < n + 2 and time.monotonic() < end:
        client.link.wait(0.1)
        got += client.poll()
    assert got == [] and client.link.dropped["stranger"] == n + 2
    # the same from the vehicle's address, but with another system id: dropped too
    wrong = d.MAVLink(None, srcSystem=7, srcComponent=hil.COMP_VEHICLE)
    ids = client.link.dropped["ids"]
    vehicle.send_raw(hil.reset_message(0).pack(wrong), local(client.link.port))
    end = time.monotonic() + 5.0
    while client.link.dropped["ids"] == ids and time.monotonic() < end:
        client.link.wait(0.1)
        got += client.poll()
    assert got == [] and client.link.dropped["ids"] == ids + 1
    vehicle.send([hil.reset_message(0)], local(client.link.port))
    end = time.monotonic() + 5.0
    while not got and time.monotonic() < end:
        client.link.wait(0.1)
        got += client.poll()
    assert got == [RESET]


# -- the HIL link, the vehicle's end ------------------------------------------------------------
@pytest.fixture(scope="module")
def vehicle_end(instance):
    from landing_contract.scenario import defaults
    from sitl.vehicle import Vehicle
    n = free_instance(instance + 1)                  # the HIL tests hold this one's ports
    v = Vehicle(Ports(n), "lockstep", defaults(), paused=False)
    pilot = MavUdp.bind(Ports(n).autopilot_hil, hil.SYSTEM, hil.COMP_AUTOPILOT)
    yield v, pilot
    v.close()
    pilot.close()
    release_instance(n)


@FUZZ
@given(st.lists(st.one_of(
    st.tuples(st.integers(0, 2**63), st.lists(f32, min_size=16, max_size=16), u8, st.integers(0, 2**63)),
    st.binary(max_size=4 * FRAME_MAX)), min_size=1, max_size=5))
def test_the_vehicle_applies_only_finite_commands_in_range(vehicle_end, inputs):
    v, pilot = vehicle_end
    v._sent_us = 2**62                                  # any stamp may answer a sample sent
    before = v.command.copy()
    for x in inputs:
        if isinstance(x, bytes):
            data = x
        else:
            t_us, controls, mode, flags = x
            data = d.MAVLink_hil_actuator_controls_message(t_us, controls, mode, flags).pack(pilot.mav)
        pilot.send_raw(data, local(Ports(v.ports.instance).hil))
    end = time.monotonic() + 0.05
    while time.monotonic() < end and v.link.wait(0.005):
        for m in v._receive():
            if m.get_type() == "HIL_ACTUATOR_CONTROLS":
                v._queue(m)
    v.delay.delay = 0.0
    v.t = 2**62 * 1e-6                                   # everything queued is due now
    due = v.delay.pop_due(v.t)
    if due is not None:
        v.command, v.armed = due
    assert np.isfinite(v.command).all() and (np.abs(v.command) <= 1.0).all()
    v.t = v.model.state.t
    v.model.step(v.command, v.armed)
    s = v.model.state
    assert np.isfinite(s.p).all() and np.isfinite(s.v).all() and np.isfinite(s.q).all()
    assert before.shape == v.command.shape


def test_a_nan_command_is_held_and_counted(vehicle_end):
    v, pilot = vehicle_end
    time.sleep(0.1)
    while v.link.wait(0.05):                 # what the fuzz above may have left in the socket
        for m in v._receive():
            pass
    v._sent_us = 10**6
    v.command = np.full(4, 0.3)
    n = v.rejected
    end = time.monotonic() + 5.0
    while v.rejected == n and time.monotonic() < end:
        pilot.send([d.MAVLink_hil_actuator_controls_message(5, [math.nan] * 16, 0, 0)], local(v.ports.hil))
        v.link.wait(0.5)
        for m in v._receive():
            v._queue(m)
    assert v.rejected == n + 1 and (v.command == 0.3).all() and not v.delay._due


def test_arming_after_a_reset_takes_the_reset_worlds_reference(instance):
    """`gcs land --connect` resets the world while paused and arms before any new sample: the
    reference must not be the previous flight's last position (issue 18)."""
    from autopilot.loop import Autopilot
    n = free_instance(instance + 2)
    ap = Autopilot(Ports(n), "lockstep", "baseline")
    try:
        fresh = ap.gcs.state.get("p", np.zeros(3))
        ap.gcs.state = {"t": 30.0, "p": np.array([4.0, 0.5, 1.2]), "v": np.zeros(3),
                        "q": np.array([1.0, 0, 0, 0]), "w": np.zeros(3)}     # after a landing
        ap.reset()                                      # the HIL reset bit arrived
        ap.gcs._command(d.MAV_CMD_COMPONENT_ARM_DISARM, [1.0] + [0.0] * 6, ("127.0.0.1", 9))
        assert ap.modes.s.armed
        assert np.array_equal(ap.modes.home, fresh) and np.array_equal(ap.modes.ref.p, fresh)
    finally:
        ap.close()
        release_instance(n)


json_value = st.recursive(st.none() | st.booleans() | st.integers() | f32 | st.text(max_size=8),
                          lambda c: st.lists(c, max_size=3) | st.dictionaries(st.text(max_size=8), c, max_size=3),
                          max_leaves=8)
reset_body = st.one_of(
    json_value,
    st.fixed_dictionaries({}, optional={
        "world": st.dictionaries(st.sampled_from(["incline_deg", "friction", "platform_size", "nope"]),
                                 json_value, max_size=3),
        "mission": st.dictionaries(st.sampled_from(["altitude", "impact_speed", "hold_s"]), f32, max_size=2),
        "controller": st.fixed_dictionaries({}, optional={"variant": st.text(max_size=9),
                                                          "params": st.dictionaries(st.text(max_size=6), f32)}),
        "seed": st.integers(-2**70, 2**70)}))


@settings(max_examples=150, deadline=None, suppress_health_check=list(HealthCheck))
@given(st.one_of(reset_body.map(lambda v: __import__("json").dumps(v).encode()), st.binary(max_size=64)))
def test_the_vehicles_reset_request_answers_anything(vehicle_end, payload):
    """The bus's reset query (its payload is a scenario): an answer, never an exception, and a
    world that is finite whatever was asked."""
    import queue
    v, _ = vehicle_end
    box: queue.Queue = queue.Queue()
    v.requests.put(("reset", payload, box))
    v._serve_requests()
    ok, reply = box.get_nowait()
    assert ok or reply["error"]
    assert np.isfinite(v.model.state.p).all()
