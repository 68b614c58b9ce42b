"""The autopilot's end of the HIL link (as PX4's simulator_mavlink module): it sends to the
vehicle's HIL port, assembles each time stamp's HIL_SENSOR + ODOMETRY + LANDING_GEAR_SWITCHES
into one sample, answers with HIL_ACTUATOR_CONTROLS, and watches the peer's liveness.

The two 1 kHz messages are coded by `landing_contract.hil_codec` (precompiled layouts) rather
than pymavlink's generic machinery (its decode and pack cost more than the controller's arithmetic):
`SampleDecoder` takes a datagram of complete, unsigned, CRC-valid MAVLink 2 frames of the types
the vehicle sends and otherwise hands it to pymavlink, so every other case (MAVLink 1, signing,
bad bytes, a partial frame) keeps pymavlink's exact behaviour; `ActuatorEncoder` produces the
bytes pymavlink's pack would (tests/unit/test_hil_link.py and test_hil_codec.py check both
against pymavlink).
"""
from __future__ import annotations

import math
import time

import numpy as np

from landing_contract import hil, hil_codec
from landing_contract.linalg import quat_to_rows, rotate_rows
from landing_contract.liveness import PEER_TIMEOUT_S, STARTUP_GRACE_S, PeerClock
from landing_contract.mavlink import incline_landing as d
from landing_contract.mavudp import MavUdp, key_from_env, local
from landing_contract.ports import Ports


class VehicleLost(RuntimeError):
    pass


RESET = "reset"

_SENSOR, _ODOMETRY, _SWITCHES = (d.MAVLink_hil_sensor_message, d.MAVLink_odometry_message,
                                 d.MAVLink_landing_gear_switches_message)
_RESET_BIT = d.HIL_SENSOR_UPDATED_RESET
_VEHICLE_IDS = (hil.SYSTEM, hil.COMP_VEHICLE)


class Sample(hil.SensorSample):
    """A `SensorSample` that also carries R = quat_to_matrix(q), computed once at assembly
    (`mag` a tuple of floats, not an array: nothing in the cycle computes with it)."""

    __slots__ = ("R",)


_NAN3 = (math.nan,) * 3
_MAG = hil.MAG_FIELDS


def _sample(t_us: int, imu: tuple, odo: tuple, switches: int) -> Sample:
    """`hil.SensorAssembler`'s sample (same operations: FRD/NED -> FLU/z-up, v to the world,
    on floats until the arrays are made); imu: HIL_SENSOR's fields after the time (the
    magnetometer read where fields_updated has its bits), or only the six IMU fields (a
    recorded replay). IMU and estimate fields that are not all finite never reach the
    arithmetic: the sample is then all NaN, which `sample_ok` refuses (the sum of Python
    floats is finite iff each is: float32 fields cannot overflow it)."""
    if not math.isfinite(sum(imu[:6]) + sum(odo[1:])):
        s = Sample(t_us, *(np.array(_NAN3),) * 3, np.array(_NAN3 + (math.nan,)),
                   *(np.array(_NAN3),) * 2, switches)
        s.R = np.full((3, 3), math.nan)
        return s
    q = (odo[4], odo[5], -odo[6], -odo[7])
    R = quat_to_rows(*q)
    s = Sample(t_us, np.array((imu[0], -imu[1], -imu[2])), np.array((imu[3], -imu[4], -imu[5])),
               np.array((odo[1], -odo[2], -odo[3])), np.array(q),
               np.array(rotate_rows(R, (odo[8], -odo[9], -odo[10]))),
               np.array((odo[11], -odo[12], -odo[13])), switches,
               (imu[6], -imu[7], -imu[8]) if len(imu) == 14 and imu[13] & _MAG == _MAG else None)
    s.R = np.array(R)
    return s


class SampleDecoder:
    """Datagrams of the HIL link -> samples and RESET markers, in arrival order."""

    def __init__(self) -> None:
        self._t = -1
        self._imu = self._odo = self._sw = None
        self.tap: list | None = None    # a list: every sample's wire fields, and RESET, go there
        self.signing = None             # the link's MAVLinkSigning when it signs

    def _add(self, kind: int, t: int, fields) -> Sample | None:
        """`hil.SensorAssembler.add` on decoded fields (HIL_SENSOR with the reset bit excluded)."""
        if t != self._t:
            self._t, self._imu, self._odo, self._sw = t, None, None, None
        if kind == _SENSOR.id:
            self._imu = fields
        elif kind == _ODOMETRY.id:
            self._odo = fields
        else:
            self._sw = fields
        if self._imu is None or self._odo is None or self._sw is None:
            return None
        s = _sample(t, self._imu, self._odo, self._sw)
        if self.tap is not None:
            self.tap.append((t, self._imu[:6], self._odo[1:], self._sw))
        self._imu = self._odo = self._sw = None
        return s

    def frames(self, data: bytes) -> list | None:
        """The (msgid, fields) of each frame if the datagram is only complete, valid MAVLink 2
        frames of the link's types, unsigned or, when the link signs, correctly signed by the
        vehicle (`hil_codec.decode_step`: ODOMETRY's fields up to the rates); None otherwise
        (then pymavlink decodes it)."""
        frames = hil_codec.decode_step(data, self.signing, _VEHICLE_IDS)
        return None if frames is None else [(L.msgid, f) for L, f in frames]

    def add_frames(self, frames: list, samples: list) -> None:
        for msgid, f in frames:
            if msgid == _SENSOR.id:
                if f[14] & _RESET_BIT:
                    samples.append(RESET)
                    if self.tap is not None:
                        self.tap.append(RESET)
                    continue
                s = self._add(msgid, f[0], f[1:15])
            elif msgid == _ODOMETRY.id:
                s = self._add(msgid, f[0], f)
            elif msgid == _SWITCHES.id:
                s = self._add(msgid, f[0], f[1])
            else:
                continue
            if s is not None:
                samples.append(s)

    def add_message(self, m, samples: list) -> None:
        """A message decoded by pymavlink (the fallback path)."""
        if hil.is_reset(m):
            samples.append(RESET)
            if self.tap is not None:
                self.tap.append(RESET)
            return
        kind = m.get_type()
        if kind == "HIL_SENSOR":
            s = self._add(_SENSOR.id, m.time_usec, (m.xacc, m.yacc, m.zacc, m.xgyro, m.ygyro, m.zgyro,
                                                    m.xmag, m.ymag, m.zmag, m.abs_pressure, m.diff_pressure,
                                                    m.pressure_alt, m.temperature, m.fields_updated))
        elif kind == "ODOMETRY":
            s = self._add(_ODOMETRY.id, m.time_usec, (m.time_usec, m.x, m.y, m.z, *m.q, m.vx, m.vy, m.vz,
                                                      m.rollspeed, m.pitchspeed, m.yawspeed))
        elif kind == "LANDING_GEAR_SWITCHES":
            s = self._add(_SWITCHES.id, m.time_usec, m.states)
        else:
            return
        if s is not None:
            samples.append(s)


class ActuatorEncoder:
    """HIL_ACTUATOR_CONTROLS frames, byte for byte what `hil.actuator_message(...).pack(mav)`
    gives (`hil_codec.encode_actuators`: sequence number, ids and signing read from `mav`)."""

    def __init__(self, mav) -> None:
        self.mav = mav

    def encode(self, t_us: int, commands, armed: bool, lockstep: bool) -> bytes:
        return hil_codec.encode_actuators(self.mav, t_us, commands, armed, lockstep)


# |x| bounds of a sensor sample's fields the loop accepts (far beyond any flight: an impact's
# accelerometer peak is ~100 g); a sample outside them, or not finite, is not flown
SAMPLE_MAX = {"accel": 1.0e4, "gyro": 1.0e3, "p": 1.0e6, "v": 300.0, "w": 1.0e3}
_FINITE = math.isfinite


def sample_ok(s) -> bool:
    """A decoded sample can be flown: every field finite and within SAMPLE_MAX, q a unit
    quaternion to within 10 %."""
    for name, lim in SAMPLE_MAX.items():
        v = getattr(s, name)
        for x in (v.tolist() if type(v) is np.ndarray else v):
            if not -lim <= x <= lim:                 # NaN fails too
                return False
    q0, q1, q2, q3 = (s.q.tolist() if type(s.q) is np.ndarray else s.q)
    n = q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3
    return 0.81 <= n <= 1.21


# |m| band of a plausible magnetometer [gauss]: the Earth's surface field is 0.22-0.67 G
MAG_NORM = (0.15, 0.8)


def mag_health(m) -> tuple[bool, bool]:
    """(present, healthy) of a sample's magnetometer: present when HIL_SENSOR carried it,
    healthy when finite and of plausible norm. Not flown, so a bad one does not reject the
    sample (`sample_ok`): it only makes the 3D_MAG health bit false."""
    if m is None:
        return False, False
    n = m[0] * m[0] + m[1] * m[1] + m[2] * m[2]
    return True, _FINITE(n) and MAG_NORM[0] ** 2 <= n <= MAG_NORM[1] ** 2


def commands_ok(commands) -> bool:
    """Rotor commands the vehicle can apply: four finite numbers in [-1, 1]."""
    return len(commands) == 4 and all(_FINITE(c) and -1.0 <= c <= 1.0 for c in commands)


class HilClient:
    rejected = 0                   # samples not flown (not finite, out of range): answered held
    held = 0                       # non-finite commands replaced by the last good ones
    _last = ((0.0, 0.0, 0.0, 0.0), False, True)   # last good (commands, armed, lockstep)

    def __init__(self, ports: Ports):
        self.ports = ports
        self.vehicle = local(ports.hil)
        # pinned: only the vehicle's address and ids are read; all we send goes to it
        self.link = MavUdp.bind(ports.autopilot_hil, hil.SYSTEM, hil.COMP_AUTOPILOT,
                                what="HIL link, autopilot end", peer=self.vehicle,
                                peer_ids=(hil.SYSTEM, hil.COMP_VEHICLE), max_frames=4)
        self.decoder = SampleDecoder()
        key = key_from_env()
        if key is not None:                 # MAVLink 2 signing, as the GCS link (sitl up)
            self.link.sign(key, hil.SIGNING_LINK_ID)
            self.decoder.signing = self.link.rx_signing
        self.encoder = ActuatorEncoder(self.link.mav)
        self.started = time.monotonic()
        self.peer = PeerClock()             # the vehicle's silence on the HIL link
        self.seen = False
        self.resent = 0                           # answers sent again to re-sent samples
        self._last_hb = 0.0

    def poll(self) -> list:
        """Complete sensor samples, and RESET where the simulation was reset, in arrival order.
        A sample that cannot be flown is answered with the last commands and counted."""
        got: list = []
        link, dec = self.link, self.decoder
        for data, addr in link.datagrams():              # the edge: size and peer (mavudp)
            fast = (link.parser(addr).buf_len() == 0 and len(data) > 6
                    and data[5] == hil.SYSTEM and data[6] == hil.COMP_VEHICLE)
            frames = dec.frames(data) if fast else None
            if frames is not None:
                if frames:
                    self.peer.heard()
                    self.seen = True
                dec.add_frames(frames, got)
                continue
            for m in link.parse(data, addr):
                self.peer.heard()
                self.seen = True
                dec.add_message(m, got)
        samples = []
        for s in got:
            if s is RESET or sample_ok(s):
                samples.append(s)
            else:
                self.rejected += 1
                c, armed, lockstep = self._last
                self.link.send_raw(self.encoder.encode(s.t_us, c, armed, lockstep), self.vehicle)
        return samples

    def send_actuators(self, t_us: int, commands, armed: bool, lockstep: bool) -> bytes:
        """Send the answer to the sample of t_us; returns the frame (to answer a re-send)."""
        if commands_ok(commands):
            self._last = (commands, armed, lockstep)
        else:
            self.held += 1
            commands = self._last[0]
        frame = self.encoder.encode(t_us, commands, armed, lockstep)
        self.link.send_raw(frame, self.vehicle)
        return frame

    def resend(self, frame: bytes) -> None:
        self.link.send_again(frame, self.vehicle)
        self.resent += 1

    def keepalive(self) -> None:
        """While idle (paused lockstep, start-up) say we are here, 5 times a second."""
        now = time.monotonic()
        if now - self._last_hb >= 0.2:
            self._last_hb = now
            self.link.send([d.MAVLink_heartbeat_message(d.MAV_TYPE_QUADROTOR, d.MAV_AUTOPILOT_GENERIC,
                                                        0, 0, d.MAV_STATE_ACTIVE, 3)], self.vehicle)

    def check(self, t: float) -> None:
        now = time.monotonic()
        if not self.seen:
            if now - self.started > STARTUP_GRACE_S:
                raise VehicleLost(f"autopilot: no vehicle answered on the HIL link (UDP {self.ports.hil})"
                                  f" within {STARTUP_GRACE_S:.0f} s; stopping.")
            return
        silent = self.peer.look()
        if silent > PEER_TIMEOUT_S:
            raise VehicleLost(f"autopilot: the vehicle went silent on the HIL link"
                              f" ({silent:.1f} s at t = {t:.3f} s); stopping.")

    def close(self) -> None:
        self.link.close()
