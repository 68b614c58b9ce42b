"""The HIL link's message contract, both directions, with the frame conversions at the wire.

Inside the processes: world z up (x north, y west, z up) and body FLU. On the wire, as MAVLink
and PX4 expect: local NED and body FRD. Both conversions are the 180° rotation about x,
P = diag(1, -1, -1): vectors map as (x, -y, -z), quaternions (w, x, y, z) as (w, x, -y, -z).

vehicle -> autopilot, every physics step (one datagram):
  HIL_SENSOR        raw IMU: specific force and rates, FRD; the magnetometer [gauss], FRD;
                    fields_updated = accel | gyro | mag (accel | gyro alone: no magnetometer)
  ODOMETRY          the estimator-output stream (§3.1.1: noisy attitude, position, rates,
                    velocity): pose in LOCAL_NED, velocity and rates in BODY_FRD
  LANDING_GEAR_SWITCHES   the four limit switches (project dialect)
  and, when the world is reset, one HIL_SENSOR with only HIL_SENSOR_UPDATED_RESET set
autopilot -> vehicle, once per control cycle:
  HIL_ACTUATOR_CONTROLS   controls[0..3] signed, normalised rotor commands (bidirectional ESCs,
                    `airframe.command_from_speed`), mode has the armed bit, flags the lockstep bit
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .linalg import quat_to_rows, rotate_rows, unrotate_rows
from .mavlink import incline_landing as d

IMU_FIELDS = (d.HIL_SENSOR_UPDATED_XACC | d.HIL_SENSOR_UPDATED_YACC | d.HIL_SENSOR_UPDATED_ZACC
              | d.HIL_SENSOR_UPDATED_XGYRO | d.HIL_SENSOR_UPDATED_YGYRO | d.HIL_SENSOR_UPDATED_ZGYRO)
MAG_FIELDS = d.HIL_SENSOR_UPDATED_XMAG | d.HIL_SENSOR_UPDATED_YMAG | d.HIL_SENSOR_UPDATED_ZMAG
SENSOR_FIELDS = IMU_FIELDS | MAG_FIELDS      # the vehicle's step: IMU and magnetometer
NAN21 = [math.nan] + [0.0] * 20
SYSTEM = 1
COMP_AUTOPILOT = d.MAV_COMP_ID_AUTOPILOT1
COMP_VEHICLE = d.MAV_COMP_ID_IMU      # the simulated sensor suite
SIGNING_LINK_ID = 1                   # MAVLink 2 signing's link id of the HIL link (GCS: 0)


def flip(v) -> list[float]:
    """z-up/FLU <-> NED/FRD (its own inverse)."""
    return [float(v[0]), -float(v[1]), -float(v[2])]


def flip_q(q) -> list[float]:
    return [float(q[0]), float(q[1]), -float(q[2]), -float(q[3])]


@dataclass
class SensorSample:
    """One step of everything the vehicle tells the autopilot, in z-up/FLU."""

    t_us: int
    accel: np.ndarray        # specific force, body [m/s^2]
    gyro: np.ndarray         # [rad/s]
    p: np.ndarray            # estimator position, world [m]
    q: np.ndarray            # estimator attitude (w, x, y, z), body -> world
    v: np.ndarray            # estimator velocity, world [m/s]
    w: np.ndarray            # estimator body rates [rad/s]
    switches: int            # bitmask, leg i -> bit i
    mag: tuple | None = None # magnetometer, body [gauss] (3 floats); None: no magnetometer


def body_velocity(q, v) -> tuple:
    """The world velocity v in the body frame of attitude q: R(q)ᵀ v, on floats."""
    w, x, y, z = (float(c) for c in q)
    return unrotate_rows(quat_to_rows(w, x, y, z), [float(c) for c in v])


def sensor_messages(s: SensorSample) -> list:
    a, g = flip(s.accel), flip(s.gyro)
    m, fields = (flip(s.mag), SENSOR_FIELDS) if s.mag is not None else ((0.0, 0.0, 0.0), IMU_FIELDS)
    v_body = body_velocity(s.q, s.v)
    return [
        d.MAVLink_hil_sensor_message(s.t_us, a[0], a[1], a[2], g[0], g[1], g[2], m[0], m[1], m[2],
                                     0.0, 0.0, 0.0, 0.0, fields, 0),
        d.MAVLink_odometry_message(s.t_us, d.MAV_FRAME_LOCAL_NED, d.MAV_FRAME_BODY_FRD,
                                   *flip(s.p), flip_q(s.q), *flip(v_body), *flip(s.w),
                                   NAN21, NAN21, 0, d.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100),
        d.MAVLink_landing_gear_switches_message(s.t_us, s.switches),
    ]


class SensorAssembler:
    """Autopilot side: collects the three messages of one time stamp into a SensorSample."""

    def __init__(self) -> None:
        self._t = -1
        self._imu = self._odo = self._sw = None

    def add(self, m) -> SensorSample | None:
        kind = m.get_type()
        if kind not in ("HIL_SENSOR", "ODOMETRY", "LANDING_GEAR_SWITCHES") or is_reset(m):
            return None
        t = m.time_usec
        if t != self._t:
            self._t, self._imu, self._odo, self._sw = t, None, None, None
        if kind == "HIL_SENSOR":
            self._imu = m
        elif kind == "ODOMETRY":
            self._odo = m
        elif kind == "LANDING_GEAR_SWITCHES":
            self._sw = m
        else:
            return None
        if self._imu is None or self._odo is None or self._sw is None:
            return None
        i, o = self._imu, self._odo
        q = flip_q(o.q)
        R = quat_to_rows(*q)
        q = np.array(q)
        sample = SensorSample(
            t_us=t, accel=np.array(flip((i.xacc, i.yacc, i.zacc))),
            gyro=np.array(flip((i.xgyro, i.ygyro, i.zgyro))),
            p=np.array(flip((o.x, o.y, o.z))), q=q,
            v=np.array(rotate_rows(R, flip((o.vx, o.vy, o.vz)))),
            w=np.array(flip((o.rollspeed, o.pitchspeed, o.yawspeed))), switches=self._sw.states,
            mag=tuple(flip((i.xmag, i.ymag, i.zmag))) if i.fields_updated & MAG_FIELDS == MAG_FIELDS else None)
        self._imu = self._odo = self._sw = None
        return sample


def reset_message(t_us: int):
    """HIL_SENSOR with only the reset bit: the simulation was reset (world, state, time)."""
    return d.MAVLink_hil_sensor_message(t_us, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                                        0.0, d.HIL_SENSOR_UPDATED_RESET, 0)


def is_reset(m) -> bool:
    return m.get_type() == "HIL_SENSOR" and bool(m.fields_updated & d.HIL_SENSOR_UPDATED_RESET)


def actuator_message(t_us: int, commands, armed: bool, lockstep: bool):
    controls = [float(c) for c in commands] + [0.0] * (16 - len(commands))
    mode = d.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
    flags = d.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP if lockstep else 0
    return d.MAVLink_hil_actuator_controls_message(t_us, controls, mode, flags)
