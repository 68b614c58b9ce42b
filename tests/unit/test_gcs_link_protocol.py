"""The GCS link's protocols over a real UDP socket, driven by pymavlink as a ground station
drives them: PX4 modes, message requests and intervals, missions in global frames, fence and
rally, hostile commands. No physics: the link is fed a state as the loop would feed it."""
from __future__ import annotations

import hashlib
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from autopilot import control
from autopilot.control.base import REGISTRY
from autopilot.gcs_link import GcsLink, ParamTable
from autopilot.modes import Modes
from autopilot.telemetry import MSG_IDS, STREAMS
from landing_contract import geo
from landing_contract.mavlink import incline_landing as d
from landing_contract.ports import Ports, free_instance, release_instance

M = mavutil.mavlink


@pytest.fixture
def link():
    control.load_variants()
    inst = free_instance()
    ports = Ports(inst)
    ctl = REGISTRY["baseline"]()
    gl = GcsLink(ports, Modes(), ParamTable(sorted(REGISTRY), lambda: ctl, lambda v: None))
    gl.state = {"t": 1.0, "p": np.array([0.0, 0.0, 0.25]), "v": np.zeros(3),
                "q": np.array([1.0, 0.0, 0.0, 0.0]), "w": np.zeros(3), "accel": np.zeros(3),
                "gyro": np.zeros(3), "thrust": [0.0] * 4, "u": [0.0] * 4, "armed": False}
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{ports.autopilot_gcs}", source_system=255,
                                     source_component=190, dialect="common")
    yield gl, gcs
    gcs.close()
    gl.close()
    release_instance(inst)


def ask(gl, gcs, send, kind, timeout=2.0, pred=lambda m: True):
    send()
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        gl.poll()
        m = gcs.recv_match(type=kind, blocking=True, timeout=0.01)
        if m is not None and pred(m):
            return m
    raise AssertionError(f"no {kind}")


def command(gl, gcs, cmd, *p):
    p = list(p) + [0.0] * (7 - len(p))
    return ask(gl, gcs, lambda: gcs.mav.command_long_send(1, 1, cmd, 0, *p), "COMMAND_ACK",
               pred=lambda m: m.command == cmd).result


def test_every_streamed_message_can_be_requested_and_its_interval_set(link):
    gl, gcs = link
    for name in (*STREAMS, "AUTOPILOT_VERSION"):
        mid = MSG_IDS[name]
        got = ask(gl, gcs, lambda: gcs.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, mid,
                                                             0, 0, 0, 0, 0, 0), name)
        assert got.get_msgId() == mid
    for name in STREAMS:
        assert command(gl, gcs, M.MAV_CMD_SET_MESSAGE_INTERVAL, MSG_IDS[name], 50_000) == M.MAV_RESULT_ACCEPTED
        assert gl.intervals[name] == pytest.approx(0.05)
    hb = ask(gl, gcs, lambda: gl.tick_wall(), "HEARTBEAT")
    assert hb.autopilot == M.MAV_AUTOPILOT_PX4
    assert command(gl, gcs, M.MAV_CMD_REQUEST_MESSAGE, 99999) == M.MAV_RESULT_DENIED


def test_modes_in_px4s_form_and_refusals(link):
    gl, gcs = link
    custom = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert command(gl, gcs, M.MAV_CMD_DO_SET_MODE, custom, 3, 0) == M.MAV_RESULT_ACCEPTED   # POSCTL
    assert gl.modes.s.mode == "POSCTL"
    assert command(gl, gcs, M.MAV_CMD_DO_SET_MODE, custom, 4, 3) == M.MAV_RESULT_ACCEPTED   # AUTO.LOITER
    assert gl.modes.s.mode == "AUTO.LOITER"
    assert command(gl, gcs, M.MAV_CMD_DO_SET_MODE, custom, 6, 0) == M.MAV_RESULT_DENIED     # OFFBOARD
    assert command(gl, gcs, M.MAV_CMD_DO_SET_MODE, custom, 4, 77) == M.MAV_RESULT_DENIED    # no such
    assert command(gl, gcs, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2) == M.MAV_RESULT_DENIED
    gl.state["q"] = np.array([0.0, 1.0, 0.0, 0.0])                                       # upside down
    assert command(gl, gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_DENIED
    assert not gl.modes.s.armed
    gl.state["q"] = np.array([1.0, 0.0, 0.0, 0.0])
    assert command(gl, gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert command(gl, gcs, M.MAV_CMD_DO_SET_MODE, custom, 4, 2) == M.MAV_RESULT_ACCEPTED   # AUTO.TAKEOFF
    assert gl.modes.s.mode == "AUTO.TAKEOFF"
    assert command(gl, gcs, 31337) == M.MAV_RESULT_UNSUPPORTED


def upload(gl, gcs, items, mission_type=M.MAV_MISSION_TYPE_MISSION):
    """items: (frame, command, p1..p4, x, y, z); returns the final MISSION_ACK's result."""
    gcs.mav.mission_count_send(1, 1, len(items), mission_type)
    end = time.monotonic() + 3.0
    while time.monotonic() < end:
        gl.poll()
        m = gcs.recv_match(type=["MISSION_REQUEST_INT", "MISSION_ACK"], blocking=True, timeout=0.01)
        if m is None:
            continue
        if m.get_type() == "MISSION_ACK":
            return m.type
        frame, cmd, p1, p2, p3, p4, x, y, z = items[m.seq]
        gcs.mav.mission_item_int_send(1, 1, m.seq, frame, cmd, 0, 1, p1, p2, p3, p4, x, y, z, mission_type)
    raise AssertionError("no MISSION_ACK")


def download(gl, gcs, mission_type=M.MAV_MISSION_TYPE_MISSION):
    n = ask(gl, gcs, lambda: gcs.mav.mission_request_list_send(1, 1, mission_type), "MISSION_COUNT").count
    out = []
    for i in range(n):
        out.append(ask(gl, gcs, lambda: gcs.mav.mission_request_int_send(1, 1, i, mission_type),
                       "MISSION_ITEM_INT", pred=lambda m: m.seq == i))
    return out


def test_a_mission_in_global_frames_is_flown_in_local_ned_and_comes_back_as_sent(link):
    gl, gcs = link
    rel, amsl = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_FRAME_GLOBAL_INT
    lat, lon, _ = geo.to_geodetic([10.0, -5.0, 0.0])          # 10 m north, 5 m east (FLU y = -5)
    gl.modes.home = np.array([0.0, 0.0, 0.25])                 # as arming there sets it
    home = ask(gl, gcs, lambda: gcs.mav.command_long_send(1, 1, M.MAV_CMD_GET_HOME_POSITION, 0, 0, 0, 0, 0,
                                                          0, 0, 0), "HOME_POSITION")
    home_amsl = home.altitude * 1e-3
    assert home_amsl == pytest.approx(geo.HOME_ALT + 0.25)
    items = [(rel, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0),
             (rel, M.MAV_CMD_NAV_WAYPOINT, 1, 0, 0, 0, lat, lon, 4.0),
             (amsl, M.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, 0, lat, lon, home_amsl + 6.0),
             (rel, M.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0.0)]
    assert upload(gl, gcs, items) == M.MAV_MISSION_ACCEPTED
    mission = gl.modes.s.mission
    assert [it.command for it in mission] == [i[1] for i in items]
    assert (mission[1].x, mission[1].y, mission[1].z) == pytest.approx((10.0, 5.0, -4.25), abs=0.02)  # NED
    assert mission[2].z == pytest.approx(-6.25, abs=1e-3)
    assert mission[0].z == pytest.approx(-3.0)                 # take-off: relative to home
    back = download(gl, gcs)
    assert [(m.frame, m.command, m.x, m.y) for m in back] == [(i[0], i[1], i[6], i[7]) for i in items]
    assert [m.z for m in back] == pytest.approx([i[8] for i in items])
    assert upload(gl, gcs, [(99, M.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, 0, 0, 0, 0)]) == M.MAV_MISSION_UNSUPPORTED_FRAME


def test_fence_is_refused_and_rally_points_are_kept_apart_from_the_mission(link):
    gl, gcs = link
    rel = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    lat, lon, _ = geo.to_geodetic([20.0, 0.0, 0.0])
    fence = [(M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, 50, 0, 0, 0, lat, lon, 0)]
    assert upload(gl, gcs, fence, M.MAV_MISSION_TYPE_FENCE) == M.MAV_MISSION_UNSUPPORTED
    rally = [(rel, M.MAV_CMD_NAV_RALLY_POINT, 0, 0, 0, 0, lat, lon, 5.0)]
    assert upload(gl, gcs, rally, M.MAV_MISSION_TYPE_RALLY) == M.MAV_MISSION_ACCEPTED
    assert gl.modes.s.mission == [] and len(gl.modes.rally) == 1
    assert gl.modes.rally[0][0] == pytest.approx(20.0, abs=0.02)
    assert [m.command for m in download(gl, gcs, M.MAV_MISSION_TYPE_RALLY)] == [M.MAV_CMD_NAV_RALLY_POINT]
    assert download(gl, gcs) == []


def test_hostile_commands_and_items_are_refused_and_the_link_goes_on(link):
    gl, gcs = link
    nan, inf = float("nan"), float("inf")
    for cmd, p in ((M.MAV_CMD_DO_SET_MODE, (nan, 4, 3)), (M.MAV_CMD_DO_SET_MODE, (1, inf, 3)),
                   (M.MAV_CMD_REQUEST_MESSAGE, (nan,)), (M.MAV_CMD_SET_MESSAGE_INTERVAL, (30, nan)),
                   (M.MAV_CMD_MISSION_START, (1e12,)), (M.MAV_CMD_DO_CHANGE_SPEED, (nan, 1))):
        assert command(gl, gcs, cmd, *p) == M.MAV_RESULT_DENIED
    assert command(gl, gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert command(gl, gcs, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5000.0) == M.MAV_RESULT_DENIED  # AMSL 5 km
    assert command(gl, gcs, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, inf) == M.MAV_RESULT_DENIED
    for p in ((nan, 0, 0, 1, 0, 0, 0), (1.0, 0, 0, 0, 0, 0, 0), (50.0, 0, 0, 1, 0, 0, 0), (1.0, 0, 0, 1, 0, 0, inf)):
        assert command(gl, gcs, d.MAV_CMD_NAV_INCLINE_LAND, *p) == M.MAV_RESULT_DENIED
    assert np.all(np.isfinite(gl.modes.ref.p))
    local = M.MAV_FRAME_LOCAL_NED
    assert upload(gl, gcs, [(local, M.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, 0, 0, 0, nan)]) == M.MAV_MISSION_INVALID_PARAM7
    assert upload(gl, gcs, [(local, d.MAV_CMD_NAV_INCLINE_LAND, nan, 0, 0, 1, 0, 0, 0)]) == M.MAV_MISSION_INVALID_PARAM1
    assert upload(gl, gcs, [(local, d.MAV_CMD_NAV_INCLINE_LAND, 1, 0, 0, 3, 0, 0, 0)]) == M.MAV_MISSION_INVALID_PARAM2
    assert gl.modes.s.mission == []
    assert command(gl, gcs, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HEARTBEAT) == M.MAV_RESULT_ACCEPTED


def test_offboard_needs_a_setpoint_stream_and_refuses_what_it_cannot_fly(link):
    gl, gcs = link
    custom = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert command(gl, gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert command(gl, gcs, M.MAV_CMD_DO_SET_MODE, custom, 6, 0) == M.MAV_RESULT_DENIED     # no stream
    vel_only = 0b0000_1100_0000_0111 | 0b1_1100_0000         # position, accel, yaw ignored
    nan = float("nan")
    hostile = [(M.MAV_FRAME_BODY_NED, vel_only, 0, 0, 0, 1, 0, 0),      # a frame not flown
               (M.MAV_FRAME_LOCAL_NED, 0, 1, 2, 3, 0, 0, 0),              # acceleration used
               (M.MAV_FRAME_LOCAL_NED, vel_only, 0, 0, 0, nan, 0, 0)]     # NaN velocity
    for frame, mask, x, y, z, vx, vy, vz in hostile:
        gcs.mav.set_position_target_local_ned_send(0, 1, 1, frame, mask, x, y, z, vx, vy, vz, 0, 0, 0, 0, 0)
    end = time.monotonic() + 2
    while gl.setpoints_refused < 3 and time.monotonic() < end:
        gl.poll()
    assert gl.setpoints_refused == 3 and gl.modes.setpoint is None
    pos_only = 0b0000_1101_1111_1000                          # velocity, accel, yaw ignored
    gcs.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, pos_only, 1.0, 2.0, -3.0,
                                               0, 0, 0, 0, 0, 0, 0, 0)
    assert command(gl, gcs, M.MAV_CMD_DO_SET_MODE, custom, 6, 0) == M.MAV_RESULT_ACCEPTED
    assert gl.modes.s.mode == "OFFBOARD"
    assert gl.modes.setpoint.p.tolist() == [1.0, -2.0, 3.0]    # NED -> the world's z up


def test_protocol_version_answers_519_and_request_message_300(link):
    """MAV_CMD_REQUEST_PROTOCOL_VERSION: ACCEPTED, then PROTOCOL_VERSION (MAVLink 2, 1 understood,
    the dialect XML's and pymavlink's hashes); MAV_CMD_REQUEST_MESSAGE 300 the same message."""
    from autopilot import px4
    gl, gcs = link
    gcs.mav = d.MAVLink(gcs, srcSystem=255, srcComponent=190)   # pymavlink's common lacks 300
    gcs.mav.robust_parsing = True
    assert command(gl, gcs, M.MAV_CMD_REQUEST_PROTOCOL_VERSION, 1) == M.MAV_RESULT_ACCEPTED
    for send in (lambda: gcs.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_PROTOCOL_VERSION, 0, 1,
                                                   0, 0, 0, 0, 0, 0),
                 lambda: gcs.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 300,
                                                   0, 0, 0, 0, 0, 0)):
        pv = ask(gl, gcs, send, "PROTOCOL_VERSION")
        assert (pv.version, pv.min_version, pv.max_version) == (200, 100, 200)
        assert list(pv.spec_version_hash) == px4.SPEC_HASH and list(pv.library_version_hash) == px4.LIBRARY_HASH
    xml = (Path(d.__file__).with_name("incline_landing.xml")).read_bytes()
    assert px4.SPEC_HASH == list(hashlib.sha256(xml).digest()[:8])
