"""MAVLink 2 frames of the HIL link's per-step messages, coded with precompiled layouts.

pymavlink builds a message object per frame and walks generic field lists (15-25 µs per sensor
datagram here); here each message type is a `Layout` (its payload `struct.Struct` in wire
order, CRC_EXTRA, the 3-byte id), the CRC is `fastcrc`'s CRC-16/MCRF4XX in one call over
header, payload and CRC_EXTRA (without the wheel: CRC-CCITT `binascii.crc_hqx` on bit-reflected
bytes, the same CRC), and the step's fixed-length frames have their constant tails packed once.

* Encoding gives pymavlink's `message.pack(mav)` byte for byte: header with the sequence number
  and ids of `mav` (pack does not advance seq, `MAVLink.send` does), payload with the trailing
  zero bytes dropped (at least one kept), CRC with CRC_EXTRA, and, when `mav.signing` signs,
  incompat flag 0x01, link id, 48-bit timestamp and the SHA-256 signature (the timestamp then
  advances, as pymavlink's `sign_packet` does).
* Decoding (`decode_frames`) takes a datagram only if it is nothing but complete, unsigned,
  CRC-valid MAVLink 2 frames of known layouts; otherwise it returns None and the caller hands the
  datagram to pymavlink, so every rejection (bad CRC, bad length, unknown id, flags, signature)
  and every error count is pymavlink's own. `decode_step` is that for the autopilot's read of a
  step datagram, `receive` that for a socket (the vehicle's actuator frames).

tests/unit/test_hil_codec.py checks both directions against pymavlink on random messages;
`python -m benchmarks.hil_codec` prints the cost per datagram.
"""
from __future__ import annotations

import binascii
import hashlib
import struct

import numpy as np

from . import hil
from .mavlink import incline_landing as d
from .mavudp import ONE_MINUTE, signing_now

__all__ = ["crc16", "Layout", "LAYOUTS", "encode", "decode_frames", "Message", "receive",
           "encode_sensor_step", "encode_actuators", "HIL_SENSOR", "ODOMETRY", "SWITCHES",
           "ACTUATORS", "HEARTBEAT", "ODOMETRY_STATE", "decode_step", "sensor_wire",
           "encode_sensor_wire"]

_REV8 = bytes(int(f"{b:08b}"[::-1], 2) for b in range(256))


def _rev16(x: int) -> int:
    return _REV8[x & 0xFF] << 8 | _REV8[x >> 8]


def crc16_reflected(data, crc: int = 0xFFFF) -> int:
    """CRC-16/MCRF4XX through the stdlib: CRC-CCITT (`binascii.crc_hqx`) on bit-reflected
    bytes and register (the fallback without `fastcrc`)."""
    return _rev16(binascii.crc_hqx(bytes(data).translate(_REV8), _rev16(crc)))


try:                                  # a declared dependency (pyproject.toml); pymavlink's choice
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx
except ImportError:                   # pragma: no cover - only without the wheel
    _mcrf4xx = crc16_reflected


def crc16(data, crc: int = 0xFFFF) -> int:
    """CRC-16/MCRF4XX of `data` continuing from `crc` (pymavlink's x25crc)."""
    return _mcrf4xx(bytes(data), crc)


class Layout:
    """One message type on the wire: payload struct (fields in pymavlink's wire order, arrays
    flattened, extensions included), CRC_EXTRA, id."""

    __slots__ = ("cls", "name", "msgid", "crc_extra", "payload", "size", "fields", "_id3",
                 "_extra")

    def __init__(self, cls) -> None:
        self.cls, self.name, self.msgid, self.crc_extra = cls, cls.msgname, cls.id, cls.crc_extra
        self.payload = struct.Struct(cls.unpacker.format)
        self.size = self.payload.size
        self.fields = tuple(cls.ordered_fieldnames)
        self._id3 = bytes((cls.id & 0xFF, cls.id >> 8 & 0xFF, cls.id >> 16))
        self._extra = bytes((cls.crc_extra,))


HIL_SENSOR = Layout(d.MAVLink_hil_sensor_message)
ODOMETRY = Layout(d.MAVLink_odometry_message)
SWITCHES = Layout(d.MAVLink_landing_gear_switches_message)
ACTUATORS = Layout(d.MAVLink_hil_actuator_controls_message)
HEARTBEAT = Layout(d.MAVLink_heartbeat_message)
#: msgid -> layout of every message the HIL link carries each step (and the keepalive)
LAYOUTS = {L.msgid: L for L in (HIL_SENSOR, ODOMETRY, SWITCHES, ACTUATORS, HEARTBEAT)}

_BODY = struct.Struct("<BBBBBB")           # len, incompat, compat, seq, sys, comp (after 0xFD)
_HEAD = struct.Struct("<BBB4xHB")          # magic, len, incompat, (compat, seq, ids), msgid
_CRC = struct.Struct("<H")
_SIGN_HEAD = struct.Struct("<BQ")


def encode(layout: Layout, values, seq: int, system: int, component: int, signing=None) -> bytes:
    """One frame of `layout` with payload `values` (wire order), as pymavlink packs it;
    `signing`: a pymavlink `MAVLinkSigning` (signs when its `sign_outgoing` is set)."""
    payload = layout.payload.pack(*values)
    if payload[-1] == 0:                                        # MAVLink 2 truncation
        payload = payload.rstrip(b"\0") or b"\0"
    signed = signing is not None and signing.sign_outgoing
    body = _BODY.pack(len(payload), 1 if signed else 0, 0, seq, system, component) \
        + layout._id3 + payload
    frame = b"\xfd" + body + _CRC.pack(_mcrf4xx(body + layout._extra))
    if signed:
        frame += _SIGN_HEAD.pack(signing.link_id, signing.timestamp)[:7]
        frame += hashlib.sha256(signing.secret_key + frame).digest()[:6]
        signing.timestamp += 1
    return frame


#: the part of ODOMETRY's payload the autopilot reads: time_usec, x, y, z, q, vx, vy, vz, rates
ODOMETRY_STATE = struct.Struct("<Q13f")


def decode_frames(data: bytes, prefix: dict | None = None, signing=None,
                  ids: tuple[int, int] | None = None) -> list | None:
    """[(layout, payload fields in wire order), ...] if `data` is only complete, CRC-valid
    MAVLink 2 frames of `LAYOUTS`, unsigned; None otherwise (then pymavlink decides).
    `prefix`: msgid -> a struct of the leading fields to read instead of the whole payload.
    `signing` (a pymavlink `MAVLinkSigning` with the link's key and streams): every frame must
    instead be signed, its signature right and its time stamp fresh (`_fresh`), and from `ids`
    (system, component) if given; the streams' time stamps are recorded only when the whole
    datagram is taken, so a refused one goes to pymavlink's signed parser in the same state."""
    if type(data) is not bytes:
        data = bytes(data)
    out, crc, get, head = [], _mcrf4xx, LAYOUTS.get, _HEAD.unpack_from
    flags, sig = (0, 0) if signing is None else (1, _SIG_LEN)
    stamps: dict = {}
    i, n = 0, len(data)
    while i < n:
        if n - i < 12 + sig:
            return None
        magic, mlen, incompat, msgid, msgid_hi = head(data, i)
        c = i + 10 + mlen                   # the CRC's offset
        end = c + 2 + sig
        L = get(msgid | msgid_hi << 16)
        if magic != 0xFD or incompat != flags or L is None or end > n:
            return None
        if crc(data[i + 1:c] + L._extra) != data[c] | data[c + 1] << 8:
            return None
        if sig and not _fresh(data, i, end, signing, ids, stamps):
            return None
        S = L.payload if prefix is None else prefix.get(L.msgid, L.payload)
        if mlen >= S.size:                  # (pymavlink ignores bytes beyond the size)
            out.append((L, S.unpack_from(data, i + 10)))
        else:                               # MAVLink 2 dropped trailing zeros
            out.append((L, S.unpack(data[i + 10:c] + bytes(S.size - mlen))))
        i = end
    if stamps:
        signing.stream_timestamps.update(stamps)
        signing.timestamp = max(signing.timestamp, *stamps.values())
    return out


_SIG_LEN = 13                                  # link id, 48-bit time stamp, 6 signature bytes
_sha256 = hashlib.sha256


def _fresh(data: bytes, i: int, end: int, signing, ids, stamps: dict) -> bool:
    """The signed frame data[i:end] passes MAVLink 2 signing as `mavudp._Signed` checks it:
    SHA-256(key + frame up to the signature) starts with its 6 signature bytes, and its time
    stamp is newer than its stream's (link id, system, component) last, or for a new stream at
    most a minute behind the receiver's clock; then noted in `stamps` (not yet recorded)."""
    if ids is not None and (data[i + 5], data[i + 6]) != ids:
        return False
    if _sha256(signing.secret_key + data[i:end - 6]).digest()[:6] != data[end - 6:end]:
        return False
    stamp = int.from_bytes(data[end - 12:end - 6], "little")
    key = (data[end - 13], data[i + 5], data[i + 6])
    last = stamps.get(key, signing.stream_timestamps.get(key))
    if last is not None:
        if stamp <= last:
            return False                           # a replay, or out of order
    elif stamp + ONE_MINUTE < max(signing.timestamp, *stamps.values(), signing_now()):
        return False                               # a new stream from the past
    stamps[key] = stamp
    return True


# The fixed lane of `decode_step`: the step's HIL_SENSOR (62-byte payload) and ODOMETRY (233)
# frames of `encode_sensor_step`, headers and fields in one unpack: HIL_SENSOR's fields up to
# the two low bytes of fields_updated, ODOMETRY_STATE's.
_LANE = struct.Struct("<BBB4xHB" "Q13fH" "2x" "BBB4xHB" "Q13f" "173x" "2x")
_LANE_KEY = (0xFD, 62, 0, HIL_SENSOR.msgid, 0)
_STEP_PREFIX = {ODOMETRY.msgid: ODOMETRY_STATE}
_SW_ID, _ZEROS9 = SWITCHES._id3, bytes(9)


def decode_step(data: bytes, signing=None, ids: tuple[int, int] | None = None) -> list | None:
    """`decode_frames(data, {ODOMETRY: ODOMETRY_STATE}, signing, ids)`: what the autopilot
    reads of a step datagram; the unsigned step's own layout (`encode_sensor_step`) through a
    fixed lane."""
    if signing is not None:
        return decode_frames(data, _STEP_PREFIX, signing, ids)
    if len(data) >= 331 and type(data) is bytes:
        v = _LANE.unpack_from(data)
        if (v[:5] == _LANE_KEY and v[20] == 0xFD and v[21] == 233 and v[22] == 0
                and v[23] == 331 and v[24] == 0):
            crc = _mcrf4xx
            if (crc(data[1:72] + HIL_SENSOR._extra) == data[72] | data[73] << 8
                    and crc(data[75:317] + ODOMETRY._extra) == data[317] | data[318] << 8):
                r = data[319:]
                m = len(r) - 12
                if 1 <= m <= 9 and r[0] == 0xFD and r[1] == m and r[2] == 0 and r[7:10] == _SW_ID:
                    if crc(r[1:-2] + SWITCHES._extra) != r[-2] | r[-1] << 8:
                        return None
                    sw = [(SWITCHES, SWITCHES.payload.unpack(r[10:-2] + _ZEROS9[m:]))]
                else:
                    sw = decode_frames(r, _STEP_PREFIX)
                    if sw is None:
                        return None
                return [(HIL_SENSOR, v[5:20] + (0,)), (ODOMETRY, v[25:39]), *sw]
            return None
    return decode_frames(data, _STEP_PREFIX)


class Message:
    """A decoded frame with pymavlink's field names and values (arrays as lists) and its
    `get_type()`: what the vehicle reads of HIL_ACTUATOR_CONTROLS, without pymavlink's object."""

    __slots__ = ("_type", "__dict__")

    def __init__(self, layout: Layout, values) -> None:
        self._type = layout.name
        cls, k = layout.cls, 0
        for name, n in zip(layout.fields, cls.array_lengths):
            if n:
                self.__dict__[name] = list(values[k:k + n])
                k += n
            else:
                self.__dict__[name] = values[k]
                k += 1

    def get_type(self) -> str:
        return self._type


def receive(link) -> list:
    """`MavUdp.recv` for a link whose peers send `LAYOUTS` frames: [(message, sender, raw
    frame)] of everything waiting now that passes the link's edge (size, peer, ids and, when
    it signs, signatures), decoded here where `decode_frames` takes the datagram and by the
    link's pymavlink parser otherwise (its messages and its error counts)."""
    out = []
    signing, ids = link.rx_signing, link.peer_ids
    sig = 0 if signing is None else _SIG_LEN
    for data, addr in link.datagrams():
        frames = (decode_frames(data, None, signing, ids) if link.parser(addr).buf_len() == 0
                  else None)
        if frames is None:
            out += link.recv_datagram(data, addr)
            continue
        i = 0
        for L, values in frames:
            end = i + 12 + data[i + 1] + sig
            if ids is not None and (data[i + 5], data[i + 6]) != ids:
                link.dropped["ids"] += 1
            else:
                out.append((Message(L, values), addr, data[i:end]))
            i = end
    return out


# -- the per-step messages of the HIL link (landing_contract.hil) --------------------------------
_NAN21 = tuple(hil.NAN21)
_ARMED, _LOCKSTEP = d.MAV_MODE_FLAG_SAFETY_ARMED, d.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP
_ZEROS12 = (0.0,) * 12


# The step's HIL_SENSOR and ODOMETRY have fixed lengths: HIL_SENSOR's payload ends in
# fields_updated = SENSOR_FIELDS (< 65536 with a non-zero high byte, so two of its bytes and
# `id` = 0 are dropped), ODOMETRY's in quality = 100 (nothing dropped); their constant tails
# (unused sensors, covariances, frames) are packed once.
assert 256 <= hil.SENSOR_FIELDS < 65536
_SENSOR_HEAD = struct.Struct("<BBBBBB3sQ9f")
_SENSOR_TAIL = HIL_SENSOR.payload.pack(0, *(0.0,) * 13, hil.SENSOR_FIELDS, 0)[44:62]
_ODO_HEAD = struct.Struct("<BBBBBB3sQ3f4f6f")
_SW_BODY = struct.Struct("<BBBBBB3sQB")
_ODO_TAIL = ODOMETRY.payload.pack(0, *(0.0,) * 13, *_NAN21, *_NAN21, d.MAV_FRAME_LOCAL_NED,
                                  d.MAV_FRAME_BODY_FRD, 0, d.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100)[60:]


def sensor_wire(s: hil.SensorSample) -> tuple:
    """(accel, gyro, mag, p, q, v_body, w) of `s` in NED/FRD, the values `hil.sensor_messages`
    puts on the wire (the same operations: v in the body frame as `hil.body_velocity`); mag
    None without a magnetometer."""
    a, g, p, q, v, w = (_floats(x) for x in (s.accel, s.gyro, s.p, s.q, s.v, s.w))
    vb = hil.body_velocity(q, v)
    m = s.mag
    return ((a[0], -a[1], -a[2]), (g[0], -g[1], -g[2]),
            None if m is None else (float(m[0]), -float(m[1]), -float(m[2])), (p[0], -p[1], -p[2]),
            (q[0], q[1], -q[2], -q[3]), (vb[0], -vb[1], -vb[2]), (w[0], -w[1], -w[2]))


def _floats(a) -> list:
    """An array's entries as Python floats (the same doubles; their arithmetic is cheaper)."""
    return a.tolist() if type(a) is np.ndarray else [float(c) for c in a]


def encode_sensor_step(mav, s: hil.SensorSample) -> bytes:
    """The vehicle's datagram of one step: `b"".join(m.pack(mav) for m in
    hil.sensor_messages(s))`, byte for byte."""
    return encode_sensor_wire(mav, s.t_us, *sensor_wire(s), s.switches)


def encode_sensor_wire(mav, t: int, a, g, m, p, q, v_body, w, switches: int) -> bytes:
    """`encode_sensor_step` from the wire values of `sensor_wire` (signed frames, and a step
    without a magnetometer, via `encode`)."""
    seq, sy, co, sg = mav.seq, mav.srcSystem, mav.srcComponent, mav.signing
    if sg.sign_outgoing or m is None:
        imu = ((t, *a, *g, *m, 0.0, 0.0, 0.0, 0.0, hil.SENSOR_FIELDS, 0) if m is not None else
               (t, *a, *g, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, hil.IMU_FIELDS, 0))
        return (encode(HIL_SENSOR, imu, seq, sy, co, sg)
                + encode(ODOMETRY, (t, *p, *q, *v_body, *w, *_NAN21, *_NAN21, d.MAV_FRAME_LOCAL_NED,
                                    d.MAV_FRAME_BODY_FRD, 0, d.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100),
                         seq, sy, co, sg)
                + encode(SWITCHES, (t, switches), seq, sy, co, sg))
    b1 = _SENSOR_HEAD.pack(62, 0, 0, seq, sy, co, HIL_SENSOR._id3, t, *a, *g, *m) + _SENSOR_TAIL
    b2 = _ODO_HEAD.pack(233, 0, 0, seq, sy, co, ODOMETRY._id3, t, *p, *q, *v_body, *w) + _ODO_TAIL
    # LANDING_GEAR_SWITCHES: time_usec then states; with states = 0 the trailing zeros of the
    # little-endian time go too (at least one byte stays)
    if switches:
        b3 = _SW_BODY.pack(9, 0, 0, seq, sy, co, _SW_ID, t, switches)
    else:
        n = (t.bit_length() + 7) >> 3 or 1
        b3 = _BODY.pack(n, 0, 0, seq, sy, co) + _SW_ID + t.to_bytes(8, "little")[:n]
    return b"".join((b"\xfd", b1, _CRC.pack(_mcrf4xx(b1 + HIL_SENSOR._extra)),
                     b"\xfd", b2, _CRC.pack(_mcrf4xx(b2 + ODOMETRY._extra)),
                     b"\xfd", b3, _CRC.pack(_mcrf4xx(b3 + SWITCHES._extra))))


# Armed, four commands (the step's answer): no trailing zeros to drop (mode is the last byte).
_ACT_HEAD = struct.Struct("<BBBBBB3sQQ4f")
_ACT_TAIL_ARMED = bytes(48) + bytes((_ARMED,))
assert _ACT_HEAD.size - 9 + len(_ACT_TAIL_ARMED) == ACTUATORS.size and _ARMED != 0


def encode_actuators(mav, t_us: int, commands, armed: bool, lockstep: bool) -> bytes:
    """`hil.actuator_message(t_us, commands, armed, lockstep).pack(mav)`, byte for byte
    (up to 16 commands)."""
    flags = _LOCKSTEP if lockstep else 0
    if armed and len(commands) == 4 and not mav.signing.sign_outgoing:
        c0, c1, c2, c3 = commands
        body = _ACT_HEAD.pack(ACTUATORS.size, 0, 0, mav.seq, mav.srcSystem, mav.srcComponent,
                              ACTUATORS._id3, t_us, flags, c0, c1, c2, c3) + _ACT_TAIL_ARMED
        return b"\xfd" + body + _CRC.pack(_mcrf4xx(body + ACTUATORS._extra))
    c = [float(x) for x in commands]
    if len(c) != 4:
        c = (c + [0.0] * 16)[:16]
        tail = c[4:]
    else:
        tail = _ZEROS12
    return encode(ACTUATORS, (t_us, flags, *c[:4], *tail, _ARMED if armed else 0),
                  mav.seq, mav.srcSystem, mav.srcComponent, mav.signing)
