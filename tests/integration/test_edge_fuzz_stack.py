"""Hostile traffic against a real real-time stack over real UDP sockets: arbitrary bytes and
valid frames with arbitrary float fields to the GCS link, strangers' frames to both ends of the
HIL link, oversized datagrams. Both processes survive, and the autopilot's telemetry stays
finite. The rates and durations are printed (they are the figures of issue 18's table)."""
import math
import socket
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcs.client import GroundStation
from landing_contract import hil
from landing_contract.mavlink import incline_landing as d
from landing_contract.mavudp import FRAME_MAX, MavUdp, local
from landing_contract.ports import Ports, free_instance, release_instance
from sitl.stack import Stack
from tests.unit.test_edge_fuzz import _finite_fields, _sample_frames, gcs_message, vec3, f32

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def stack():
    n = free_instance(70)
    s = Stack(n, "realtime", "baseline", quiet=True)
    s.start()
    gs = GroundStation(Ports(n))
    gs.wait_heartbeat(30, lambda: None)
    yield s, gs
    gs.close()
    s.stop()
    release_instance(n)


def _alive(s: Stack) -> None:
    dead = s.dead()
    assert dead is None, f"the {dead[0]} died: {dead[2]}"


def test_a_real_stack_survives_hostile_traffic(stack):
    s, gs = stack
    p = s.ports
    attacker = MavUdp.ephemeral(hil.SYSTEM, hil.COMP_VEHICLE)
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sent = {"n": 0, "bytes": 0}

    def send(data: bytes, port: int) -> None:
        try:
            raw.sendto(data, ("127.0.0.1", port))
        except OSError:
            pass
        sent["n"] += 1
        sent["bytes"] += len(data)

    @settings(max_examples=1500, deadline=None, suppress_health_check=list(HealthCheck))
    @given(st.one_of(gcs_message, st.binary(max_size=2 * FRAME_MAX)),
           st.tuples(st.integers(0, 2**63), vec3, vec3, vec3, st.tuples(f32, f32, f32, f32), vec3, vec3,
                     st.integers(0, 255)),
           st.lists(f32, min_size=16, max_size=16))
    def fuzz(gcs_input, sample, controls):
        data = gcs_input if isinstance(gcs_input, bytes) else attacker.pack([gcs_input])
        send(data, p.autopilot_gcs)
        send(_sample_frames(attacker.mav, *sample), p.autopilot_hil)       # a stranger's sample
        send(d.MAVLink_hil_actuator_controls_message(1, controls, 128, 1).pack(attacker.mav), p.hil)
        gs.poll(0.0)

    t0 = time.monotonic()
    fuzz()
    for _ in range(100):                                 # oversized datagrams, 64 KB each
        send(b"\xfd" * 65000, p.autopilot_gcs)
        send(b"\xfd" * 65000, p.hil)
        time.sleep(0.005)
    wall = time.monotonic() - t0
    print(f"\nfuzz: {sent['n']} datagrams ({sent['bytes'] / 1e6:.1f} MB) in {wall:.1f} s,"
          f" {sent['n'] / wall:.0f}/s")
    time.sleep(0.5)
    _alive(s)
    gs.latest.clear()
    end = time.monotonic() + 5.0
    hb = gs.last_heartbeat
    while time.monotonic() < end and ("LOCAL_POSITION_NED" not in gs.latest or gs.last_heartbeat == hb):
        gs.poll(0.05)
    assert gs.last_heartbeat > hb, "no HEARTBEAT after the fuzz"
    pos = gs.latest["LOCAL_POSITION_NED"]
    assert _finite_fields(pos) and all(math.isfinite(getattr(pos, k)) for k in ("x", "y", "z"))
    _alive(s)
    for name in ("autopilot", "vehicle"):                # no NaN reached numpy's arithmetic
        assert "RuntimeWarning" not in s.errfile(name).read_text(), s.errfile(name).read_text()
    raw.close()
    attacker.close()
