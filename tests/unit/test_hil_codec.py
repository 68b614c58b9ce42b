"""The HIL codec against pymavlink: the same bytes out, the same messages (or rejection) in."""
import math
import os
import re
import struct
import time
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from landing_contract import hil, hil_codec as hc
from landing_contract.mavlink import incline_landing as d
from landing_contract.mavudp import MavUdp, local

_INT = {"Q": (0, 2**64 - 1), "q": (-2**63, 2**63 - 1), "I": (0, 2**32 - 1), "i": (-2**31, 2**31 - 1),
        "H": (0, 2**16 - 1), "h": (-2**15, 2**15 - 1), "B": (0, 255), "b": (-128, 127)}


def _scalar(ch: str):
    if ch in _INT:
        lo, hi = _INT[ch]
        return st.one_of(st.just(0), st.integers(lo, hi))       # zeros: trailing truncation
    width = 32 if ch == "f" else 64
    return st.one_of(st.just(0.0), st.floats(width=width, allow_nan=True, allow_infinity=True))


def _wire_fields(layout):
    """[(field name, format char, array length or 0)] in wire order."""
    chars = [(int(n) if n else 1, c) for n, c in re.findall(r"(\d*)([A-Za-z])", layout.payload.format[1:])]
    return [(name, c, n if n > 1 else 0) for name, (n, c) in zip(layout.fields, chars)]


@st.composite
def messages(draw, layout):
    """(pymavlink message, its wire-order values) with random field values."""
    by_name, wire = {}, []
    for name, ch, n in _wire_fields(layout):
        if n:
            v = draw(st.lists(_scalar(ch), min_size=n, max_size=n))
            wire += v
        else:
            v = draw(_scalar(ch))
            wire.append(v)
        by_name[name] = v
    return layout.cls(*[by_name[f] for f in layout.cls.fieldnames]), tuple(wire)


@st.composite
def link_state(draw):
    """(seq, system, component, signing key or None, link id, timestamp)."""
    key = draw(st.one_of(st.none(), st.binary(min_size=32, max_size=32)))
    return (draw(st.integers(0, 255)), draw(st.integers(0, 255)), draw(st.integers(0, 255)), key,
            draw(st.integers(0, 255)), draw(st.integers(0, 2**48 - 2)))


def _mav(state):
    seq, sy, co, key, link, ts = state
    mav = d.MAVLink(None, srcSystem=sy, srcComponent=co)
    mav.seq = seq
    if key is not None:
        mav.signing.secret_key, mav.signing.link_id = key, link
        mav.signing.timestamp, mav.signing.sign_outgoing = ts, True
    return mav


def _same(a, b) -> bool:
    """Field values equal, NaN equal to NaN (floats came through float32 on both sides)."""
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and math.isnan(a):
        return isinstance(b, float) and math.isnan(b)
    return a == b


LAYOUTS = st.sampled_from(sorted(hc.LAYOUTS.values(), key=lambda L: L.msgid))


@given(st.binary(max_size=300), st.integers(0, 0xFFFF))
def test_crc_is_pymavlinks_x25(data, start):
    ref = d._x25crc_slow()
    ref.crc = start
    ref.accumulate(data)
    assert hc.crc16(data, start) == ref.crc


@settings(max_examples=300, deadline=None)
@given(st.data(), LAYOUTS, link_state())
def test_encode_is_pymavlinks_pack_byte_for_byte(data, layout, state):
    msg, wire = data.draw(messages(layout))
    mine, ref = _mav(state), _mav(state)
    a = hc.encode(layout, wire, mine.seq, mine.srcSystem, mine.srcComponent, mine.signing)
    assert a == msg.pack(ref)
    assert mine.signing.timestamp == ref.signing.timestamp      # signing advanced alike
    if state[3] is not None:
        assert a[2] == d.MAVLINK_IFLAG_SIGNED and len(a) == 12 + a[1] + 13


@settings(max_examples=300, deadline=None)
@given(st.data(), st.lists(LAYOUTS, min_size=1, max_size=4), st.integers(0, 255),
       st.sampled_from(["none", "flip", "truncate", "extend", "compat", "incompat", "length"]),
       st.integers(0, 10**6))
def test_decode_takes_what_pymavlink_takes_and_rejects_the_rest(data, layouts, seq, damage, where):
    mav = d.MAVLink(None, srcSystem=1, srcComponent=200)
    mav.seq = seq
    sent = [data.draw(messages(L))[0] for L in layouts]
    gram = bytearray(b"".join(m.pack(mav) for m in sent))
    k = where % len(gram)
    if damage == "flip":
        gram[k] ^= 1 << (where % 8)
    elif damage == "truncate":
        del gram[k:]
    elif damage == "extend":
        gram += bytes((where % 256,))
    elif damage == "compat":                 # compat flags are ignored by MAVLink 2 receivers
        gram[3] = where % 256
    elif damage == "incompat":
        gram[2] = where % 255 + 1
    elif damage == "length":
        gram[1] = (gram[1] + 1 + where % 200) % 256
    gram = bytes(gram)
    parser = d.MAVLink(None)
    parser.robust_parsing = True
    ref = parser.parse_buffer(gram) or []
    complete = parser.buf_len() == 0
    good = [m for m in ref if m.get_type() != "BAD_DATA" and not isinstance(m, d.MAVLink_unknown)]
    mine = hc.decode_frames(gram)
    if mine is None:
        # rejected: pymavlink too finds something wrong (an error, a leftover, an unknown id or a
        # signed frame, which it checks itself)
        assert (parser.total_receive_errors > 0 or not complete or len(good) != len(ref)
                or any(m._header.incompat_flags for m in good))
        return
    assert complete and parser.total_receive_errors == 0 and len(mine) == len(ref) == len(good)
    for (L, values), m in zip(mine, ref):
        assert L.msgid == m.get_msgId()
        msg = hc.Message(L, values)
        assert all(_same(getattr(msg, f), getattr(m, f)) for f in L.cls.fieldnames), L.name
    if damage in ("none", "compat"):
        assert len(mine) == len(sent)        # an intact datagram is always taken


def _sample(draw_floats, t_us, switches, rng, mag=True):
    """A step's sample from 18 floats: accel, gyro, p, v, w, and the magnetometer (or none)."""
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return hil.SensorSample(t_us, *(np.array(draw_floats[i:i + 3]) for i in (0, 3, 6)), q,
                            np.array(draw_floats[9:12]), np.array(draw_floats[12:15]), switches,
                            tuple(draw_floats[15:18]) if mag else None)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-1e4, 1e4), min_size=18, max_size=18), st.integers(0, 2**63),
       st.integers(0, 15), st.integers(0, 2**32 - 1), link_state(), st.booleans())
def test_sensor_step_datagram_is_pymavlinks(vals, t_us, switches, seed, state, mag):
    s = _sample(vals, t_us, switches, np.random.default_rng(seed), mag)
    mine, ref = _mav(state), _mav(state)
    assert hc.encode_sensor_step(mine, s) == b"".join(m.pack(ref) for m in hil.sensor_messages(s))
    assert mine.signing.timestamp == ref.signing.timestamp


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**64 - 1), st.lists(st.floats(-1.0, 1.0, width=32), min_size=1, max_size=16),
       st.booleans(), st.booleans(), link_state())
def test_actuator_frame_is_pymavlinks(t_us, cmds, armed, lockstep, state):
    mine, ref = _mav(state), _mav(state)
    assert (hc.encode_actuators(mine, t_us, cmds, armed, lockstep)
            == hil.actuator_message(t_us, cmds, armed, lockstep).pack(ref))


def test_receive_over_udp_gives_pymavlinks_messages_and_falls_back_on_damage():
    a = MavUdp.ephemeral(hil.SYSTEM, hil.COMP_AUTOPILOT)
    b = MavUdp.ephemeral(hil.SYSTEM, hil.COMP_VEHICLE)
    good = hc.encode_actuators(a.mav, 7000, [0.5, -0.25, 0.125, 1.0], True, True)
    bad = bytearray(good)
    bad[20] ^= 0xFF                                   # a payload byte: the CRC no longer holds
    hb = d.MAVLink_heartbeat_message(d.MAV_TYPE_QUADROTOR, d.MAV_AUTOPILOT_GENERIC, 0, 0,
                                     d.MAV_STATE_ACTIVE, 3).pack(a.mav)
    for gram in (good, bytes(bad), hb):
        a.send_raw(gram, local(b.port))
    got, end = [], time.monotonic() + 2.0
    while len(got) < 2 and time.monotonic() < end:
        b.wait(0.05)
        got += hc.receive(b)
    assert [m.get_type() for m, _, _ in got] == ["HIL_ACTUATOR_CONTROLS", "HEARTBEAT"]
    m, addr, raw = got[0]
    assert raw == good and addr[1] == a.port
    assert m.time_usec == 7000 and m.controls[:4] == [0.5, -0.25, 0.125, 1.0]
    assert m.mode & d.MAV_MODE_FLAG_SAFETY_ARMED and m.flags & d.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP
    assert b._rx[addr].total_receive_errors == 1      # the damaged one, counted by pymavlink
    a.close(), b.close()


def test_a_signed_datagram_is_left_to_pymavlink():
    mav = d.MAVLink(None, srcSystem=1, srcComponent=1)
    mav.signing.secret_key, mav.signing.sign_outgoing = os.urandom(32), True
    assert hc.decode_frames(hc.encode_actuators(mav, 1, [0.0] * 4, False, False)) is None


def test_truncated_payload_decodes_to_the_zeros_it_dropped():
    frame = hc.encode(hc.SWITCHES, (5, 0), 0, 1, 1)
    assert frame[1] == 1                              # 9-byte payload, 8 trailing zeros dropped
    ((L, values),) = hc.decode_frames(frame)
    assert L is hc.SWITCHES and values == (5, 0)
    assert struct.unpack("<H", frame[-2:])[0] == hc.crc16(frame[1:-2] + bytes((L.crc_extra,)))


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-1e4, 1e4), min_size=18, max_size=18), st.integers(0, 2**40),
       st.integers(0, 15), st.integers(0, 2**32 - 1), st.integers(-1, 400), st.integers(0, 255),
       st.booleans())
def test_decode_step_reads_the_step_datagram_as_decode_frames(vals, t_us, switches, seed, k, x, mag):
    s = _sample(vals, t_us, switches, np.random.default_rng(seed), mag)
    gram = bytearray(hc.encode_sensor_step(d.MAVLink(None, 1, 1), s))
    if 0 <= k < len(gram):                           # one byte changed (or none)
        gram[k] = x
    gram = bytes(gram)
    prefix = {hc.ODOMETRY.msgid: hc.ODOMETRY_STATE}
    assert hc.decode_step(gram) == hc.decode_frames(gram, prefix)
    full = hc.decode_frames(gram)
    if full is not None:                             # the prefix is the full decode's head
        assert [(L, f[:14]) if L is hc.ODOMETRY else (L, f) for L, f in full] == hc.decode_step(gram)


@pytest.mark.parametrize("t_us", [0, 1, 255, 256, 65535, 2**40 + 7, 2**64 - 1])
@pytest.mark.parametrize("switches", [0, 1, 15])
def test_switch_frame_truncation_at_byte_boundaries(t_us, switches):
    """With no switch pressed MAVLink 2 drops the time's high zero bytes too (one byte stays)."""
    s = _sample(list(range(18)), t_us, switches, np.random.default_rng(0))
    mav = d.MAVLink(None, 1, 1)
    assert hc.encode_sensor_step(mav, s) == b"".join(m.pack(mav) for m in hil.sensor_messages(s))


# -- signed datagrams: the fast path's verdicts are the signed parser's --------------------------
KEY, OTHER_KEY = bytes(range(32)), bytes(range(1, 33))
#: a frame of a signed datagram: how it is signed, its time-stamp step from the stream's last
#: (in 10 µs units; 0 and below replay it), and a byte to damage (or None)
signed_frame = st.tuples(st.sampled_from(["key", "key", "key", "other", "unsigned"]),
                         st.sampled_from([1, 1, 5, 0, -3]), st.one_of(st.none(), st.integers(0, 400)))


def _signed_datagram(data, frames, stamps: dict, link: int) -> bytes:
    """One datagram of `frames` from two senders (ids drawn), with time stamps per stream."""
    out = b""
    for how, step, damage in frames:
        L = data.draw(LAYOUTS)
        sy = data.draw(st.sampled_from([1, 2]))
        mav = d.MAVLink(None, srcSystem=sy, srcComponent=hil.COMP_VEHICLE)
        if how != "unsigned":
            s = mav.signing
            s.secret_key, s.link_id, s.sign_outgoing = (KEY if how == "key" else OTHER_KEY), link, True
            k = (link, sy, hil.COMP_VEHICLE)
            stamps[k] = s.timestamp = stamps[k] + step
        msg, _ = data.draw(messages(L))
        f = bytearray(msg.pack(mav))
        if damage is not None:
            f[damage % len(f)] ^= 0x40
        out += bytes(f)
    return out


def _received(msgs) -> list:
    return [(m.get_msgId(), [getattr(m, f) for f in m.get_fieldnames()]) for m in msgs
            if m.get_type() != "BAD_DATA"]


def _signed_parser(signing):
    from landing_contract.mavudp import _Signed
    p = _Signed(None)
    p.robust_parsing = True
    p.signing = signing
    return p


@settings(max_examples=300, deadline=None)
@given(st.data(), st.lists(st.lists(signed_frame, min_size=1, max_size=3), min_size=1, max_size=5),
       st.sampled_from([0, -30 * 100_000, -2 * 6_000_000, 10 * 100_000]), st.integers(0, 255))
def test_signed_decode_takes_what_the_signed_parser_takes(data, grams, start, link):
    """Random valid, forged (another key, unsigned), replayed and damaged signed frames: the
    fast path plus its fallback accepts the same messages and records the same streams as
    the signed parser alone (mavudp._Signed), and takes every intact fresh datagram itself."""
    from landing_contract.mavudp import signing_now
    now = signing_now()
    ref, mine = d.MAVLinkSigning(), d.MAVLinkSigning()
    for s in (ref, mine):
        s.secret_key, s.timestamp = KEY, now
    ref_parser, my_parser = _signed_parser(ref), _signed_parser(mine)
    stamps = {(link, sy, hil.COMP_VEHICLE): now + start for sy in (1, 2)}
    for frames in grams:
        gram = _signed_datagram(data, frames, stamps, link)
        expect = _received(ref_parser.parse_buffer(gram) or [])
        was_empty = my_parser.buf_len() == 0
        fast = hc.decode_frames(gram, None, mine) if was_empty else None
        if fast is None:
            got = _received(my_parser.parse_buffer(gram) or [])
        else:
            got = [(L.msgid, [getattr(hc.Message(L, v), f) for f in L.cls.fieldnames]) for L, v in fast]
        assert len(got) == len(expect), (got, expect, fast)
        assert all(a[0] == b[0] and _same(a[1], b[1]) for a, b in zip(got, expect))
        assert mine.stream_timestamps == ref.stream_timestamps and mine.timestamp == ref.timestamp
        intact = all(how == "key" and damage is None for how, _step, damage in frames)
        if intact and len(expect) == len(frames) and was_empty:
            assert fast is not None                  # an intact, fresh datagram: the fast path


def test_a_resent_signed_datagram_is_signed_afresh():
    """The same signed bytes twice are a replay; `resign`ed they are accepted again."""
    from landing_contract.mavudp import resign, signing_now
    tx = d.MAVLink(None, srcSystem=1, srcComponent=hil.COMP_VEHICLE)
    tx.signing.secret_key, tx.signing.sign_outgoing, tx.signing.timestamp = KEY, True, signing_now()
    gram = hc.encode_actuators(tx, 5, [0.1, 0.2, 0.3, 0.4], True, True) + hc.encode(
        hc.SWITCHES, (5, 1), 0, 1, hil.COMP_VEHICLE, tx.signing)
    rx, fresh = d.MAVLinkSigning(), d.MAVLinkSigning()
    for s in (rx, fresh):
        s.secret_key, s.timestamp = KEY, signing_now()
    assert len(hc.decode_frames(gram, None, rx)) == 2
    assert hc.decode_frames(gram, None, rx) is None and _signed_parser(rx).parse_buffer(gram)[0].get_type() == "BAD_DATA"
    again = resign(gram, tx.signing)
    assert len(again) == len(gram) and again[:30] == gram[:30]
    assert [v for _L, v in hc.decode_frames(again, None, rx)] == [v for _L, v in hc.decode_frames(gram)
                                                                   or hc.decode_frames(gram, None, fresh)]


def test_the_magnetometer_is_on_the_wire_in_frd_with_its_fields_updated_bits():
    s = _sample([0.0] * 15 + [0.2, -0.05, -0.4], 1000, 0, np.random.default_rng(0))
    (L, f), *_ = hc.decode_step(hc.encode_sensor_step(d.MAVLink(None, 1, 1), s))
    assert L is hc.HIL_SENSOR and f[7:10] == (np.float32(0.2), np.float32(0.05), np.float32(0.4))
    assert f[14] == hil.SENSOR_FIELDS and f[14] & hil.MAG_FIELDS == hil.MAG_FIELDS
    (L, f), *_ = hc.decode_frames(hc.encode_sensor_step(d.MAVLink(None, 1, 1), replace(s, mag=None)))
    assert f[7:10] == (0.0, 0.0, 0.0) and f[14] == hil.IMU_FIELDS    # no magnetometer: no mag bits
