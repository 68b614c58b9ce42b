"""`sitl up` in real time: any ground station (here a plain MAVLink client over UDP) sees a
vehicle, commands it with acknowledgements, and `gcs land --connect` flies against it."""
import os
import signal
import subprocess
import sys
import time

import pytest

from gcs.client import GroundStation, LinkError
from gcs.score import read_metadata, score_log
from landing_contract.mavlink import incline_landing as d
from landing_contract.ports import Ports

from .stacks import sitl_up

pytestmark = pytest.mark.integration
INSTANCE = 41


@pytest.fixture(scope="module")
def stack():
    with sitl_up(INSTANCE) as s:
        yield s


def test_sitl_up_prints_the_endpoints(stack):
    _, banner = stack
    text = "".join(banner)
    ports = Ports(INSTANCE)
    assert f"stack {INSTANCE} up" in text
    assert f":{ports.hil}" in text and f":{ports.autopilot_gcs}" in text and f":{ports.gcs}" in text
    assert f"tcp/127.0.0.1:{ports.bus_vehicle}" in text


def wait_for(gs, kind, timeout=5.0, pred=lambda m: True):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        for m in gs.poll(0.05):
            if m.get_type() == kind and pred(m):
                return m
    raise AssertionError(f"no {kind} within {timeout} s")


def test_ground_station_sees_telemetry_and_commands_are_acknowledged(stack):
    gs = GroundStation(Ports(INSTANCE))
    try:
        gs.wait_heartbeat(20)
        hb = gs.heartbeat
        assert hb.get_srcComponent() == 1 and hb.type == d.MAV_TYPE_QUADROTOR
        for kind in ("ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "EXTENDED_SYS_STATE", "SYS_STATUS"):
            wait_for(gs, kind)
        assert wait_for(gs, "EXTENDED_SYS_STATE").landed_state == d.MAV_LANDED_STATE_ON_GROUND
        gs.command(d.MAV_CMD_REQUEST_MESSAGE, d.MAVLINK_MSG_ID_HOME_POSITION)
        home = wait_for(gs, "HOME_POSITION")
        assert abs(home.latitude * 1e-7 - 47.397742) < 1e-4
        with pytest.raises(LinkError, match="refused"):
            gs.command(d.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0)     # not armed yet
        gs.command(d.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert wait_for(gs, "HEARTBEAT", pred=lambda m: m.base_mode & d.MAV_MODE_FLAG_SAFETY_ARMED)
        gs.command(d.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.5)
        wait_for(gs, "LOCAL_POSITION_NED", timeout=15, pred=lambda m: m.z < -1.0)
        assert wait_for(gs, "EXTENDED_SYS_STATE").landed_state in (d.MAV_LANDED_STATE_TAKEOFF, d.MAV_LANDED_STATE_IN_AIR)
        gs.command(d.MAV_CMD_NAV_LAND)
        wait_for(gs, "EXTENDED_SYS_STATE", timeout=20, pred=lambda m: m.landed_state == d.MAV_LANDED_STATE_ON_GROUND)
        gs.command(d.MAV_CMD_COMPONENT_ARM_DISARM, 0)
        # parameters: the controller's gains are MAVLink parameters
        gs.send(d.MAVLink_param_request_list_message(1, 1))
        first = wait_for(gs, "PARAM_VALUE")
        assert first.param_count > 3
        assert gs.set_param("KP_IN", 1.9) == pytest.approx(1.9)     # `proposed`'s K_p,in
        assert gs.set_param("KP_IN", 1.7) == pytest.approx(1.7)     # back to Table 1
    finally:
        gs.close()


def test_gcs_land_connect_flies_against_the_running_stack(stack, tmp_path):
    """The stack runs `proposed`; the flight switches it to `baseline` over the parameter
    protocol. In real time on a 2-core machine the vehicle takes ~90 % of a core and the
    autopilot's cycles are preempted: `proposed`, with little delay margin, then touched down at
    2.3-3.2 m/s when 0.8 were commanded and, with the host busy, failed (2 of 4 suite runs on
    one day); `baseline` touched down at 0.78 m/s. This test is about the connect path."""
    out = subprocess.run([sys.executable, "-m", "gcs.cli", "land", "--connect", "--instance", str(INSTANCE),
                          "--controller", "baseline", "--incline", "8", "--speed", "0.8",
                          "--log-dir", str(tmp_path), "--exit-zero"],
                         capture_output=True, text=True, timeout=180)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "flying baseline" in out.stdout
    assert "SUCCESS" in out.stdout and "log " in out.stdout
    [log] = list(tmp_path.glob("*.mcap"))
    # the real-time flight's log scores as the flight did (it said `failure crash`: the running
    # stack's idle samples from before the reset were in it) and says its clock
    flown = float(out.stdout.split("J = ")[1].split()[0].rstrip(")"))
    s = score_log(log)
    assert s.outcome.success and s.outcome.reason == "settled"
    assert round(s.J, 1) == pytest.approx(flown, abs=0.051)
    assert read_metadata(log)["flight"]["clock"] == "realtime"


def test_a_second_stack_on_the_same_instance_gets_one_clear_sentence(stack):
    out = subprocess.run([sys.executable, "-m", "sitl.vehicle", "--instance", str(INSTANCE)],
                         capture_output=True, text=True, timeout=30)
    assert out.returncode == 2
    err = [ln for ln in out.stderr.splitlines() if ln.strip() and "build time" not in ln]
    assert len(err) == 1 and "in use" in err[0] and "Traceback" not in out.stderr


def test_sitl_down_stops_a_stack_started_elsewhere():
    inst = 44
    p = subprocess.Popen([sys.executable, "-m", "sitl.cli", "up", "--instance", str(inst)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        assert f"stack {inst} up" in p.stdout.readline()
        gs = GroundStation(Ports(inst))
        gs.wait_heartbeat(20)
        gs.close()
        down = subprocess.run([sys.executable, "-m", "sitl.cli", "down", "--instance", str(inst)],
                              capture_output=True, text=True, timeout=30)
        assert down.returncode == 0 and f"stack {inst} stopped" in down.stdout
        assert p.wait(timeout=10) == 0       # `sitl up` notices the stop and ends cleanly
        assert "stopped by `sitl down`" in p.stdout.read()
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    again = subprocess.run([sys.executable, "-m", "sitl.cli", "down", "--instance", str(inst)],
                           capture_output=True, text=True, timeout=30)
    assert again.returncode == 1 and "no stack" in again.stderr


def test_sitl_up_stops_on_sigint_even_when_started_with_it_ignored():
    """A stack started in the background of a shell without job control (a script's `&`, a CI
    runner) inherits SIGINT ignored: Ctrl-C / `kill -INT` still stops it, and its vehicle and
    autopilot close (exit 0) instead of being killed 3 s later without their end-of-stream."""
    inst = 45
    p = subprocess.Popen([sys.executable, "-m", "sitl.cli", "up", "--instance", str(inst), "--clock", "lockstep"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        assert f"stack {inst} up" in p.stdout.readline()
        gs = GroundStation(Ports(inst))
        gs.wait_heartbeat(20)
        gs.close()
        os.killpg(p.pid, signal.SIGINT)
        out, err = p.communicate(timeout=10)
        assert p.returncode == 0, err
        assert "sitl: stopped" in out and "killed" not in err, (out, err)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)


def wait_until_up(module: str, instance: int, p, timeout: float = 30.0) -> None:
    """Until the process runs its loop (its start-up imports PyBullet or loads numba kernels,
    seconds on a busy machine): the vehicle answers its `state` query on the bus; the
    autopilot sends its keepalive HEARTBEATs to the (absent) vehicle's HIL port."""
    import socket

    from landing_contract import bus
    end = time.monotonic() + timeout
    if module == "autopilot":
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", Ports(instance).hil))
        s.settimeout(timeout)
        try:
            s.recvfrom(2048)
        finally:
            s.close()
        return
    session = bus.open_session(Ports(instance), "recorder")
    try:
        while time.monotonic() < end:
            assert p.poll() is None, p.stderr.read()
            if any(r.ok is not None for r in session.get(bus.control_key(instance, "state"), timeout=0.5)):
                return
            time.sleep(0.1)
        raise AssertionError(f"{module} not up within {timeout} s")
    finally:
        session.close()


@pytest.mark.parametrize("module", ["sitl.vehicle", "autopilot"])
def test_a_stack_process_started_with_sigint_ignored_still_stops_on_it(module):
    """`gcs land` started in such a background passes SIGINT-ignored on to its stack's vehicle
    and autopilot (an ignored signal stays ignored across exec): each still closes on SIGINT,
    exit 0, rather than waiting for the SIGKILL that loses its log's end-of-stream."""
    p = subprocess.Popen([sys.executable, "-m", module, "--instance", "46", "--clock", "lockstep"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        wait_until_up(module, 46, p)
        os.killpg(p.pid, signal.SIGINT)
        _, err = p.communicate(timeout=2.5)
        assert p.returncode == 0, err
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
