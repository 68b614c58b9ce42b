"""The HIL link round-trips every message type it uses, over a real UDP socket pair."""
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from landing_contract import hil
from landing_contract.linalg import matrix_to_quat, quat_to_matrix
from landing_contract.mavlink import incline_landing as d
from landing_contract.mavudp import MavUdp, local
from sitl.link import DelayLine, SensorPath


def pair():
    a = MavUdp.ephemeral(hil.SYSTEM, hil.COMP_VEHICLE)
    b = MavUdp.ephemeral(hil.SYSTEM, hil.COMP_AUTOPILOT)
    return a, b


def receive(sock: MavUdp, n: int, timeout: float = 2.0):
    got = []
    end = time.monotonic() + timeout
    while len(got) < n and time.monotonic() < end:
        sock.wait(0.05)
        got += [m for m, _, _ in sock.recv()]
    return got


def random_quat(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def test_sensor_sample_round_trips_through_ned_frd_wire():
    rng = np.random.default_rng(3)
    a, b = pair()
    sample = hil.SensorSample(123456, rng.normal(size=3), rng.normal(size=3), rng.normal(size=3),
                              random_quat(rng), rng.normal(size=3), rng.normal(size=3), 0b1011)
    a.send(hil.sensor_messages(sample), local(b.port))
    msgs = receive(b, 3)
    assert sorted(m.get_type() for m in msgs) == ["HIL_SENSOR", "LANDING_GEAR_SWITCHES", "ODOMETRY"]
    imu = next(m for m in msgs if m.get_type() == "HIL_SENSOR")
    assert imu.fields_updated == 0x3F          # accel and gyro, nothing we did not fill
    asm = hil.SensorAssembler()
    out = [asm.add(m) for m in msgs]
    s = next(o for o in out if o is not None)
    assert s.t_us == sample.t_us and s.switches == sample.switches
    for name in ("accel", "gyro", "p", "q", "v", "w"):
        assert np.allclose(getattr(s, name), getattr(sample, name), atol=1e-5), name
    a.close(), b.close()


def test_frd_conversion_of_gravity():
    # at rest, level: the accelerometer reads +g up in FLU, i.e. -g along FRD z (as PX4 expects)
    s = hil.SensorSample(0, np.array([0, 0, 9.81]), np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0]),
                         np.zeros(3), np.zeros(3), 0)
    imu = hil.sensor_messages(s)[0]
    assert imu.zacc == -9.81 and imu.xacc == 0.0


def test_actuator_controls_round_trip_with_armed_and_lockstep_bits():
    a, b = pair()
    cmd = [0.5, -1.0, 0.25, -0.125]
    b.send([hil.actuator_message(42000, cmd, armed=True, lockstep=True)], local(a.port))
    (m,) = receive(a, 1)
    assert m.get_type() == "HIL_ACTUATOR_CONTROLS" and m.time_usec == 42000
    assert list(m.controls[:4]) == cmd and all(c == 0.0 for c in m.controls[4:])
    assert m.mode & d.MAV_MODE_FLAG_SAFETY_ARMED
    assert m.flags & d.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP
    a.close(), b.close()


def test_heartbeat_round_trip():
    a, b = pair()
    a.send([d.MAVLink_heartbeat_message(d.MAV_TYPE_GENERIC, d.MAV_AUTOPILOT_INVALID, 0, 0,
                                        d.MAV_STATE_ACTIVE, 3)], local(b.port))
    (m,) = receive(b, 1)
    assert m.get_type() == "HEARTBEAT" and m.get_srcComponent() == hil.COMP_VEHICLE
    a.close(), b.close()


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda v: sum(x * x for x in v) > 1e-3))
def test_quaternion_matrix_round_trip(v):
    q = np.array(v) / np.linalg.norm(v)
    q = q if q[0] >= 0 else -q
    R = quat_to_matrix(q)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-9)
    assert np.allclose(matrix_to_quat(R), q, atol=1e-9) or abs(q[0]) < 1e-9


def test_delay_line_holds_each_command_exactly_its_delay():
    line = DelayLine(0.002)
    line.push(0.000, "a")
    line.push(0.001, "b")
    assert line.pop_due(0.001) is None
    assert line.pop_due(0.002) == "a"
    assert line.pop_due(0.0025) is None
    assert line.pop_due(0.003) == "b"
    line.push(0.004, "c"), line.push(0.005, "d")
    assert line.pop_due(0.010) == "d" and len(line) == 0      # the newest due one wins


def test_delay_line_jitter_and_loss_are_seeded_per_sample_and_in_range():
    """Jitter: every command is due within [τ_d, τ_d + jitter] of its sample time; loss: the
    fraction lost matches the rate; both depend only on (seed, sample time), not on the order
    the commands arrive in."""
    n, tau, jit, loss = 20000, 0.002, 0.003, 0.1
    ts = [k * 1e-3 for k in range(n)]

    def dues(order, seed=7):
        line = DelayLine(tau, jit, loss, seed)
        for t in order:
            line.push(t, t)
        return line, {v: due for due, _, v, _c in line._due}

    line, a = dues(ts)
    _, b = dues(list(reversed(ts)))
    assert a == b                                           # arrival order does not matter
    extra = np.array([a[t] - t - tau for t in a])
    assert extra.min() >= 0.0 and extra.max() <= jit
    assert abs(extra.mean() - jit / 2) < 0.05 * jit         # uniform: mean jit/2
    assert line.lost + len(a) == n
    assert abs(line.lost / n - loss) < 0.01
    _, c = dues(ts, seed=8)
    assert set(c) != set(a)                                 # another seed, other losses
    # a reordered pair: a later command that comes due first is superseded by the older one
    line = DelayLine(0.002, 0.0)
    line._due = [(0.0040, 2, "newer", False), (0.0045, 1, "older", False)]
    assert line.pop_due(0.005) == "older"


def test_sensor_path_delivers_late_in_order_and_drops_what_was_overtaken():
    """SensorPath: a constant delay delivers every sample exactly that late; with jitter the
    delivered time stamps only increase, each within [delay, delay + jitter] of its sample;
    every sample is delivered, lost or overtaken; its draws are not the actuator line's."""
    n = 20000
    frames = {k * 1000: b"%d" % k for k in range(n)}

    def fly(path):
        got = []                                   # (t_us, delivered at [us])
        for t_us, fr in frames.items():
            for tu, f, repeated in path.deliver(t_us, fr, t_us * 1e-6):
                assert f == frames[tu] and not repeated
                got.append((tu, t_us))
        return got

    direct = SensorPath()
    assert fly(direct) == [(t, t) for t in frames] and direct.delivered == n
    late = fly(SensorPath(0.003))
    assert late == [(t, t + 3000) for t in frames if t + 3000 < n * 1000]
    p = SensorPath(0.003, 0.002, 0.1, seed=7)
    got = fly(p)
    ts = [t for t, _ in got]
    assert all(a < b for a, b in zip(ts, ts[1:]))                      # increasing, no repeats
    late = np.array([d - t for t, d in got])
    assert late.min() >= 3000 and late.max() <= 5000     # at the first step from its due time
    assert p.delivered + p.lost + p.overtaken + len(p.line) == n
    assert abs(p.lost / n - 0.1) < 0.01 and p.overtaken > 0.05 * n
    kept = []
    for salt in (0, 2):                            # the actuator line's draws, the sensor path's
        line = DelayLine(0.002, 0.0, 0.1, seed=7, salt=salt)
        for t in frames:
            line.push(t * 1e-6, t)
        kept.append({v for _d, _n, v, _c in line._due})
    assert kept[0] != kept[1]


def test_delay_line_duplicates_at_the_rate_each_copy_with_its_own_jitter():
    """Duplication: the fraction of commands queued twice matches the rate; both copies carry
    the value, each due within [τ_d, τ_d + jitter]; the draws depend only on (seed, sample time)
    and not on the loss or jitter draws; a rate of 0 draws nothing (the line is as before)."""
    n, tau, jit, dup = 20000, 0.002, 0.003, 0.1
    ts = [k * 1e-3 for k in range(n)]

    def queued(order, **kw):
        line = DelayLine(tau, jit, 0.1, 7, duplication=dup, **kw)
        for t in order:
            line.push(t, t)
        return line, sorted((v, due, c) for due, _, v, c in line._due)

    line, a = queued(ts)
    assert queued(list(reversed(ts)))[1] == a                  # arrival order does not matter
    copies = [(v, due) for v, due, c in a if c]
    assert len(copies) == line.duplicated
    assert abs(line.duplicated / (n - line.lost) - dup) < 0.01
    originals = {v: due for v, due, c in a if not c}
    assert {v for v, _ in copies} <= set(originals)             # a copy of a queued command
    late = np.array([due - v - tau for v, due in copies])
    assert late.min() >= 0.0 and late.max() <= jit
    assert np.mean([originals[v] != due for v, due in copies]) > 0.95   # its own jitter draw
    # duplication does not move the loss and jitter draws: the originals are those of a plain line
    plain = DelayLine(tau, jit, 0.1, 7)
    for t in ts:
        plain.push(t, t)
    assert [(due, v) for due, _, v, _c in plain._due] == sorted((due, v) for v, due in originals.items())
    assert plain.duplicated == 0 and len(plain) == n - plain.lost


def test_sensor_path_repeats_a_duplicated_sample_and_keeps_the_stream_increasing():
    """With duplication the path delivers a sample's later copy again, marked repeated; the
    stamps of first deliveries still only increase; every queued copy is accounted for."""
    n = 20000
    for delay, jitter in ((0.0, 0.0), (0.003, 0.002)):
        p = SensorPath(delay, jitter, 0.05, seed=3, duplication=0.1)
        firsts, repeats = [], []
        for k in range(n):
            for tu, _f, repeated in p.deliver(1000 * k, b"x", k * 1e-3):
                (repeats if repeated else firsts).append(tu)
        assert all(a < b for a, b in zip(firsts, firsts[1:]))
        assert set(repeats) <= set(firsts) and p.repeated == len(repeats) > 0.05 * n
        assert p.delivered == len(firsts)
        assert (p.delivered + p.repeated + p.overtaken + len(p.line)
                == n - p.lost + p.line.duplicated)
        c = p.counts()
        assert c["sensor_duplicated"] == p.line.duplicated and c["sensor_repeated"] == p.repeated
        if jitter == 0.0:                                       # the copy right behind its sample
            assert p.repeated == p.line.duplicated


def test_link_keys_are_validated():
    from landing_contract.scenario import ScenarioError, defaults, merge, validate
    for bad in ({"actuator_loss": 1.0}, {"esc_jitter_ms": -1.0}, {"sensor_loss": -0.1},
                {"sensor_delay_ms": 101.0}, {"sensor_jitter_ms": -2.0},
                {"actuator_duplication": 1.0}, {"sensor_duplication": -0.5}):
        with pytest.raises(ScenarioError, match="link"):
            validate(merge(defaults(), {"link": bad}))


def test_autopilot_decoder_gives_the_assemblers_samples_bit_for_bit():
    """autopilot.hil.SampleDecoder (struct fast path) against pymavlink + SensorAssembler; a
    datagram it does not fully understand (a corrupted CRC here) is left to pymavlink."""
    from autopilot.hil import RESET, SampleDecoder

    rng = np.random.default_rng(5)
    vehicle = MavUdp.ephemeral(hil.SYSTEM, hil.COMP_VEHICLE)
    dec, asm = SampleDecoder(), hil.SensorAssembler()
    for k in range(200):
        s = hil.SensorSample(1000 * k, rng.normal(size=3) * 10, rng.normal(size=3), rng.normal(size=3) * 5,
                             random_quat(rng), rng.normal(size=3), rng.normal(size=3), k % 16)
        data = vehicle.pack(hil.sensor_messages(s))
        frames = dec.frames(data)
        assert frames is not None
        got = []
        dec.add_frames(frames, got)
        mav = d.MAVLink(None)
        want = [asm.add(m) for m in mav.parse_buffer(data)][-1]
        (g,) = got
        for name in ("accel", "gyro", "p", "q", "v", "w"):
            assert getattr(g, name).tobytes() == getattr(want, name).tobytes(), name
        assert (g.t_us, g.switches) == (want.t_us, want.switches)
        assert g.R.tobytes() == quat_to_matrix(want.q).tobytes()
    got = []
    dec.add_frames(dec.frames(vehicle.pack([hil.reset_message(0)])), got)
    assert got == [RESET]
    bad = bytearray(data)
    bad[-1] ^= 0xFF
    assert dec.frames(bytes(bad)) is None
    vehicle.close()


def test_actuator_encoder_bytes_equal_pymavlink():
    from autopilot.hil import ActuatorEncoder

    rng = np.random.default_rng(6)
    mav = d.MAVLink(None, srcSystem=hil.SYSTEM, srcComponent=hil.COMP_AUTOPILOT)
    enc = ActuatorEncoder(mav)
    special = [0.0, -0.0, 1.0, -1.0, float("nan"), float("inf"), 1e-45, 0.1]
    for k in range(2000):
        u = ([special[(k + 3 * j) % len(special)] for j in range(4)] if k < 200
             else (rng.uniform(-1, 1, 4) * (rng.random(4) > 0.2)).tolist())
        t = 0 if k % 5 == 0 else int(rng.integers(0, 2**40))
        mav.seq = k % 256
        armed, lockstep = bool(k & 1), bool(k & 2)
        assert enc.encode(t, u, armed, lockstep) == hil.actuator_message(t, u, armed, lockstep).pack(mav)
