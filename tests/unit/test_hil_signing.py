"""MAVLink 2 signing on the HIL link (issue 18, item 3): with the stack's key (SITL_SIGNING_KEY)
both ends sign every frame and take only correctly signed ones from their pinned peer; an
unsigned or wrongly signed frame from the peer's own address is dropped and counted. Real
sockets on the instance's HIL ports, the real HilClient and Vehicle."""
import math
import time

import numpy as np
import pytest

from autopilot.hil import HilClient
from landing_contract import hil, hil_codec
from landing_contract.mavlink import incline_landing as d
from landing_contract.mavudp import SIGNING_KEY_ENV, MavUdp, local
from landing_contract.ports import Ports, free_instance, release_instance

KEY = bytes(range(7, 39))                 # 32 raw bytes: the key itself (mavudp.load_key)


@pytest.fixture
def keyed(tmp_path, monkeypatch):
    f = tmp_path / "key"
    f.write_bytes(KEY)
    monkeypatch.setenv(SIGNING_KEY_ENV, str(f))
    n = free_instance(84)
    yield n
    release_instance(n)


def _peer(port: int, comp: int, key: bytes | None) -> MavUdp:
    """The other end, bound where the pinned peer lives, signing with `key` (None: unsigned)."""
    link = MavUdp.bind(port, hil.SYSTEM, comp)
    if key is not None:
        link.sign(key, hil.SIGNING_LINK_ID)
    return link


def _sample(mav, t_us: int) -> bytes:
    s = hil.SensorSample(t_us, np.array([0.0, 0.0, 9.81]), np.zeros(3), np.array([0.0, 0.0, 1.0]),
                         np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3), np.zeros(3), 0)
    return hil_codec.encode_sensor_step(mav, s)


def _poll_until(client: HilClient, done, timeout: float = 5.0) -> list:
    got, end = [], time.monotonic() + timeout
    while not done(got) and time.monotonic() < end:
        client.link.wait(0.05)
        got += client.poll()
    return got


def test_the_autopilot_takes_only_the_vehicles_signed_samples(keyed):
    client = HilClient(Ports(keyed))
    assert client.link.key is not None
    try:
        for key in (None, b"another key"):             # from the vehicle's own address
            fake = _peer(Ports(keyed).hil, hil.COMP_VEHICLE, key)
            n = client.link.dropped["signature"]
            fake.send_raw(_sample(fake.mav, 1000), local(client.link.port))
            fake.send([hil.reset_message(0)], local(client.link.port))
            got = _poll_until(client, lambda g: client.link.dropped["signature"] >= n + 4)
            fake.close()
            assert got == [] and client.link.dropped["signature"] == n + 4     # 3 frames + reset
        vehicle = _peer(Ports(keyed).hil, hil.COMP_VEHICLE, KEY)
        vehicle.send_raw(_sample(vehicle.mav, 2000), local(client.link.port))
        got = _poll_until(client, lambda g: g)
        assert [s.t_us for s in got] == [2000]
        vehicle.close()
    finally:
        client.close()


def test_the_autopilot_signs_its_answers_and_a_resend_is_signed_afresh(keyed):
    client = HilClient(Ports(keyed))
    vehicle = MavUdp.bind(Ports(keyed).hil, hil.SYSTEM, hil.COMP_VEHICLE)
    vehicle.sign(KEY, hil.SIGNING_LINK_ID)
    try:
        frame = client.send_actuators(7000, [0.1, 0.2, 0.3, 0.4], True, True)
        client.resend(frame)
        got, end = [], time.monotonic() + 5.0
        while len(got) < 2 and time.monotonic() < end:
            vehicle.wait(0.05)
            got += hil_codec.receive(vehicle)
        assert [m.time_usec for m, _a, _r in got] == [7000, 7000]     # the resend not a replay
        assert frame[2] == d.MAVLINK_IFLAG_SIGNED and vehicle.dropped["signature"] == 0
    finally:
        client.close()
        vehicle.close()


def test_the_vehicle_takes_only_the_autopilots_signed_commands(keyed):
    from landing_contract.scenario import defaults
    from sitl.vehicle import Vehicle
    v = Vehicle(Ports(keyed), "lockstep", defaults(), paused=False)
    assert v.link.key is not None
    try:
        cmd = d.MAVLink_hil_actuator_controls_message(5, [0.5] * 16, d.MAV_MODE_FLAG_SAFETY_ARMED, 0)
        for key in (None, b"another key"):
            pilot = _peer(Ports(keyed).autopilot_hil, hil.COMP_AUTOPILOT, key)
            n = v.link.dropped["signature"]
            pilot.send([cmd], local(v.ports.hil))
            end = time.monotonic() + 5.0
            got = []
            while v.link.dropped["signature"] == n and time.monotonic() < end:
                v.link.wait(0.05)
                got += v._receive()
            pilot.close()
            assert got == [] and v.link.dropped["signature"] == n + 1 and v.autopilot is None
        pilot = MavUdp.bind(Ports(keyed).autopilot_hil, hil.SYSTEM, hil.COMP_AUTOPILOT)
        pilot.sign(KEY, hil.SIGNING_LINK_ID)
        pilot.send_raw(hil_codec.encode_actuators(pilot.mav, 5, [0.5] * 4, True, False), local(v.ports.hil))
        end, got = time.monotonic() + 5.0, []
        while not got and time.monotonic() < end:
            v.link.wait(0.05)
            got += v._receive()
        pilot.close()
        assert [m.time_usec for m in got] == [5] and math.isclose(got[0].controls[0], 0.5)
    finally:
        v.close()
