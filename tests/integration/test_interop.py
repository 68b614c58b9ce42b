"""`sitl up` driven by the real client libraries, the way their users drive a PX4 vehicle:
pymavlink in QGC's connect sequence (heartbeat, version, full parameter download, mission
download and upload in a global frame, PX4 mode change, arm, fly the mission, land), MAVSDK
(connect, wait for health, arm, take off, hold, an OFFBOARD position, land), MAVProxy's command line
headless on its stdin (PX4's mode names, mode changes, arm, take off, land). Real time: run under
the heavy lock."""
from __future__ import annotations

import asyncio
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time

import pytest
from pymavlink import mavutil

from landing_contract import geo
from landing_contract.ports import Ports, free_instance, release_instance

from .stacks import sitl_up

pytestmark = pytest.mark.integration
INSTANCE = 43
M = mavutil.mavlink


@pytest.fixture(scope="module")
def stack():
    with sitl_up(INSTANCE, "--controller", "baseline") as s:
        yield s


def recv(conn, kind, timeout=10.0, pred=lambda m: True):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = conn.recv_match(type=kind, blocking=True, timeout=0.1)
        if m is not None and pred(m):
            return m
    raise AssertionError(f"no {kind} within {timeout} s")


def command(conn, cmd, *p, timeout=3.0):
    p = list(p) + [0.0] * (7 - len(p))
    conn.mav.command_long_send(1, 1, cmd, 0, *p)
    return recv(conn, "COMMAND_ACK", timeout, lambda m: m.command == cmd).result


def upload(conn, items, mission_type=M.MAV_MISSION_TYPE_MISSION):
    conn.mav.mission_count_send(1, 1, len(items), mission_type)
    while True:
        m = recv(conn, ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], 5.0)
        if m.get_type() == "MISSION_ACK":
            return m.type
        frame, cmd, p1, p2, p3, p4, x, y, z = items[m.seq]
        conn.mav.mission_item_int_send(1, 1, m.seq, frame, cmd, 0, 1, p1, p2, p3, p4, x, y, z, mission_type)


def download(conn, mission_type=M.MAV_MISSION_TYPE_MISSION):
    conn.mav.mission_request_list_send(1, 1, mission_type)
    n = recv(conn, "MISSION_COUNT", 5.0).count
    out = []
    for i in range(n):
        conn.mav.mission_request_int_send(1, 1, i, mission_type)
        out.append(recv(conn, "MISSION_ITEM_INT", 5.0, lambda m: m.seq == i))
    conn.mav.mission_ack_send(1, 1, M.MAV_MISSION_ACCEPTED, mission_type)
    return out


def test_qgc_connect_sequence_and_a_global_frame_mission_with_pymavlink(stack):
    ports = Ports(INSTANCE)
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{ports.gcs}", source_system=255,
                                      source_component=190, dialect="common")
    try:
        hb = conn.wait_heartbeat(timeout=30)
        assert hb is not None and hb.autopilot == M.MAV_AUTOPILOT_PX4 and hb.type == M.MAV_TYPE_QUADROTOR
        assert conn.flightmode == "POSCTL"                      # pymavlink's PX4 mode names
        conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        assert command(conn, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == M.MAV_RESULT_ACCEPTED
        ver = recv(conn, "AUTOPILOT_VERSION")
        assert ver.capabilities & M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        assert not ver.capabilities & M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
        # full parameter download: every index once
        conn.mav.param_request_list_send(1, 1)
        first = recv(conn, "PARAM_VALUE")
        seen = {first.param_index}
        while len(seen) < first.param_count:
            seen.add(recv(conn, "PARAM_VALUE", 5.0).param_index)
        assert seen == set(range(first.param_count))
        # what QGC shows: the telemetry of a PX4 vehicle
        gps = recv(conn, "GPS_RAW_INT")
        assert gps.fix_type == M.GPS_FIX_TYPE_3D_FIX and abs(gps.lat * 1e-7 - geo.HOME_LAT) < 1e-4
        for kind in ("VFR_HUD", "BATTERY_STATUS", "ALTITUDE", "SYSTEM_TIME", "ATTITUDE_QUATERNION",
                     "SERVO_OUTPUT_RAW", "MISSION_CURRENT", "ESTIMATOR_STATUS"):
            recv(conn, kind)
        ss = recv(conn, "SYS_STATUS")
        assert ss.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
        mag = M.MAV_SYS_STATUS_SENSOR_3D_MAG                    # from the vehicle's magnetometer
        assert ss.onboard_control_sensors_present & ss.onboard_control_sensors_health & mag
        assert ss.voltage_battery > 11000
        # mission: download (empty), upload in GLOBAL_RELATIVE_ALT_INT, download again
        assert download(conn) == []
        home = recv(conn, "HOME_POSITION", 5.0)
        lat, lon, _ = geo.to_geodetic([1.5, 0.0, 0.0])           # 1.5 m north of the origin
        rel = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
        items = [(rel, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, home.latitude, home.longitude, 2.0),
                 (rel, M.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, 0, lat, lon, 2.5),
                 (rel, M.MAV_CMD_NAV_LAND, 0, 0, 0, 0, lat, lon, 0.0)]
        assert upload(conn, items) == M.MAV_MISSION_ACCEPTED
        back = download(conn)
        assert [(m.frame, m.command, m.x, m.y) for m in back] == [(i[0], i[1], i[6], i[7]) for i in items]
        fence = [(M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, 30, 0, 0, 0, lat, lon, 0)]
        assert upload(conn, fence, M.MAV_MISSION_TYPE_FENCE) == M.MAV_MISSION_UNSUPPORTED
        # PX4's mode change as pymavlink (and MAVProxy on it) sends it, arm, fly the mission
        conn.set_mode("LOITER")
        recv(conn, "COMMAND_ACK", pred=lambda m: m.command == M.MAV_CMD_DO_SET_MODE and m.result == 0)
        recv(conn, "HEARTBEAT", pred=lambda m: mavutil.mode_string_v10(m) == "LOITER")
        conn.arducopter_arm()
        recv(conn, "COMMAND_ACK", pred=lambda m: m.command == M.MAV_CMD_COMPONENT_ARM_DISARM and m.result == 0)
        conn.set_mode("MISSION")
        recv(conn, "HEARTBEAT", pred=lambda m: mavutil.mode_string_v10(m) == "MISSION")
        recv(conn, "GLOBAL_POSITION_INT", 20.0, lambda m: m.relative_alt > 1500)
        recv(conn, "MISSION_ITEM_REACHED", 30.0, lambda m: m.seq == 1)
        recv(conn, "EXTENDED_SYS_STATE", 30.0, lambda m: m.landed_state == M.MAV_LANDED_STATE_ON_GROUND)
        end = recv(conn, "GLOBAL_POSITION_INT", 5.0)
        assert abs(end.lat - lat) < 20                          # 20e-7 deg: ~0.2 m of the waypoint
        # PX4's auto-disarm after landing, said in a STATUSTEXT
        recv(conn, "STATUSTEXT", 10.0, lambda m: "disarmed" in m.text)
        recv(conn, "HEARTBEAT", 5.0, lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
    finally:
        conn.close()


def test_mavsdk_waits_for_health_arms_takes_off_holds_flies_offboard_and_lands(stack):
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.info import InfoAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw
    from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

    async def until(what, timeout):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if await what():
                return True
            await asyncio.sleep(0.2)
        raise AssertionError(f"timed out waiting for {what.__name__}")

    async def fly():
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as sdk:
            await sdk.add_any_connection(f"udpin://127.0.0.1:{Ports(INSTANCE).offboard}")
            drone = await sdk.first_autopilot(timeout_s=30)
            assert drone is not None
            tel, act, info = TelemetryAsync(drone), ActionAsync(drone), InfoAsync(drone)
            off = OffboardAsync(drone)

            async def healthy():
                return await tel.health_all_ok()
            await until(healthy, 20)
            version = await asyncio.wait_for(info.get_version(), 10)
            assert version.flight_sw_major == 1
            await act.arm()

            async def armed():
                return await tel.armed()
            await until(armed, 5)
            await act.takeoff()

            async def high():
                return (await tel.position()).relative_altitude_m > 2.0
            await until(high, 20)
            await act.hold()

            async def holding():
                return await tel.flight_mode() == FlightMode.HOLD
            await until(holding, 5)
            # OFFBOARD: a position 1.5 m north, streamed by MAVSDK at 20 Hz as PX4 needs
            start = (await tel.position_velocity_ned()).position
            await off.set_position_ned(PositionNedYaw(start.north_m + 1.5, start.east_m, start.down_m, 0.0))
            await off.start()

            async def north():
                return (await tel.position_velocity_ned()).position.north_m > start.north_m + 1.3
            await until(north, 15)
            assert await tel.flight_mode() == FlightMode.OFFBOARD
            await off.stop()                            # MAVSDK's stop: PX4's hold
            await until(holding, 5)
            await act.land()

            async def disarmed():
                return not await tel.armed()
            await until(disarmed, 30)                   # landed, then PX4's auto-disarm
            assert not await tel.in_air()

    asyncio.run(fly())


class MavProxy:
    """`mavproxy.py` as a user runs it without a GUI: its core and the command modules (mode,
    arm, cmdlong), commands typed on its stdin, its console read line by line."""

    def __init__(self, port: int, cwd) -> None:
        self.p = subprocess.Popen(
            [sys.executable, "-m", "MAVProxy.mavproxy", f"--master=udpin:127.0.0.1:{port}", "--no-state",
             "--default-modules=mode,arm,cmdlong"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=cwd,
            env={**os.environ, "PYTHONUNBUFFERED": "1"}, start_new_session=True)
        self.lines: queue.Queue = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=lambda: [self.lines.put(ln) for ln in self.p.stdout], daemon=True).start()

    def type(self, line: str) -> None:
        self.p.stdin.write(line + "\n")
        self.p.stdin.flush()

    def expect(self, pattern: str, timeout: float = 15.0) -> str:
        """The first console line from now on matching `pattern`."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            try:
                ln = self.lines.get(timeout=0.1)
            except queue.Empty:
                continue
            self.seen.append(ln)
            if re.search(pattern, ln):
                return ln
        raise AssertionError(f"MAVProxy printed no {pattern!r} within {timeout} s; last lines:\n"
                             + "".join(self.seen[-15:]))

    def close(self) -> None:
        if self.p.poll() is None:             # MAVProxy lingers on SIGTERM; it keeps no state here
            os.killpg(self.p.pid, signal.SIGKILL)
            self.p.wait(timeout=10)


@pytest.fixture
def fresh_stack():
    """A stack of its own, the vehicle untouched on the ground (the module's stack has flown
    two tests and may lie where they left it)."""
    n = free_instance(47)
    release_instance(n)
    with sitl_up(n, "--controller", "baseline"):
        yield n


def test_mavproxy_headless_knows_px4_changes_modes_arms_takes_off_and_lands(fresh_stack, tmp_path):
    """MAVProxy 1.8.75's `mode NAME` fails in the client for every PX4 vehicle (pymavlink's
    px4_map holds (base, main, sub) tuples that `set_mode` packs as one float: "required
    argument is not a float"), so the modes go as MAVProxy's own `long DO_SET_MODE 1 main sub`,
    the COMMAND_LONG that `mode` means to send."""
    mp = MavProxy(Ports(fresh_stack).gcs, tmp_path)
    try:
        mp.expect(r"Detected vehicle 1:1", 30)
        mp.expect(r"Mode POSCTL")                                # PX4's names, not Mode(196608)
        mp.type("mode")
        modes = mp.expect(r"Available modes:")
        assert all(m in modes for m in ("LOITER", "LAND", "OFFBOARD", "POSCTL"))
        assert not any("Mode(" in ln for ln in mp.seen)
        mp.type("long DO_SET_MODE 1 4 3")                        # AUTO.LOITER
        mp.expect(r"DO_SET_MODE: ACCEPTED")
        mp.expect(r"Mode LOITER")
        mp.type("arm throttle")
        mp.expect(r"COMPONENT_ARM_DISARM: ACCEPTED")
        mp.expect(r"\bARMED\b")                               # not DISARMED
        mp.type("takeoff 2")
        mp.expect(r"NAV_TAKEOFF: ACCEPTED")
        mp.expect(r"Mode TAKEOFF")
        mp.expect(r"Mode LOITER", 30)                            # PX4: hold at the take-off altitude
        mp.type("long DO_SET_MODE 1 4 6")                        # AUTO.LAND
        mp.expect(r"DO_SET_MODE: ACCEPTED")
        mp.expect(r"Mode LAND")
        mp.expect(r"DISARMED", 40)                               # landed, then PX4's auto-disarm
    finally:
        mp.close()
