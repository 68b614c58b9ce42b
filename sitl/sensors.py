"""Sensor models (§3.1.1, Table 1, §2.3.2): IMU, estimator-output noise, leg limit switches.

IMU path, per axis: truth + white noise + random-walk bias → saturation at the full-scale
range → first-order low-pass → quantisation to the output resolution → 2 ms transport delay
(ring buffer). Estimator outputs (what the paper's EKF stream would carry) get zero-mean
Gaussian noise; attitude noise is a small random rotation.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ImuParams:
    acc_sigma: float = 0.40           # accelerometer white noise σ per sample [m/s²] (Table 1)
    gyro_sigma: float = 0.015         # gyroscope white noise σ per sample [rad/s] (Table 1)
    # Bias random walks: not given. PX4/Gazebo's default IMU (ADIS16448 figures):
    # accelerometer 0.006 m/s³/√Hz, gyroscope 3.8785e-5 rad/s²/√Hz.
    acc_bias_walk: float = 0.006      # [m/s² per √s]
    gyro_bias_walk: float = 3.8785e-5 # [rad/s per √s]
    # Low-pass: "a discrete low-pass filter" (§3.1.1), cutoff not given: a first-order 100 Hz
    # stage, a typical MEMS DLPF setting at 1 kHz output rate (chosen).
    lpf_hz: float = 100.0
    delay: float = 2e-3               # transport delay [s] (§3.1.1), rounded to whole steps
    # Range and resolution: not given. ±16 g and ±2000 °/s at 16 bits are the usual full-scale
    # settings of flight-controller IMUs (ICM-42688-P; BMI088's gyroscope). An axis beyond its
    # range reads the range (the converter saturates ahead of the digital low-pass), and the
    # output holds whole LSBs of 2·range/2^bits (2048 LSB/g, 16.4 LSB per °/s).
    acc_range: float = 16.0 * 9.80665           # [m/s²]
    gyro_range: float = math.radians(2000.0)    # [rad/s]
    bits: int = 16
    noise: bool = True                # switches
    bias: bool = True
    lpf: bool = True
    delayed: bool = True
    saturate: bool = True
    quantize: bool = True


class Imu:
    """Accelerometer and gyroscope in body FLU; `sample` once per physics step."""

    def __init__(self, params: ImuParams | None = None, rng: np.random.Generator | None = None):
        self.p = params or ImuParams()
        self._rng = rng if rng is not None else np.random.default_rng(0)
        self._sigma = np.array([self.p.acc_sigma] * 3 + [self.p.gyro_sigma] * 3)
        self._walk = np.array([self.p.acc_bias_walk] * 3 + [self.p.gyro_bias_walk] * 3)
        self._range = np.array([self.p.acc_range] * 3 + [self.p.gyro_range] * 3)
        self._lsb = 2.0 * self._range / 2.0 ** self.p.bits
        self._dt = None
        self.reset()

    def reset(self) -> None:
        self.bias = np.zeros(6)          # [acc (3), gyro (3)]
        self._y = None                   # filter state, initialised on the first sample
        self._ring = None
        self._dt = None
        self.acc_clipped = 0             # samples with an accelerometer axis beyond its range
        self.gyro_clipped = 0            # samples with a gyroscope axis beyond its range

    def counts(self) -> dict:
        """Samples clipped at the full-scale range since the last reset."""
        return {"acc_clipped": self.acc_clipped, "gyro_clipped": self.gyro_clipped}

    def _configure(self, dt: float, x: np.ndarray) -> None:
        self._dt = dt
        self._alpha = -math.expm1(-2.0 * math.pi * self.p.lpf_hz * dt) if self.p.lpf else 1.0
        n = int(round(self.p.delay / dt)) if self.p.delayed else 0
        x0 = np.round(x / self._lsb) * self._lsb if self.p.quantize else x
        self._ring = np.tile(x0, (n, 1)) if n else None
        self._ring_i = 0
        self._y = x.copy()

    def sample(self, specific_force_b, gyro_b, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """One IMU sample: (accelerometer [m/s²], gyroscope [rad/s]), body FLU.

        specific_force_b: true proper acceleration (≈ +9.81 z at rest) [m/s²];
        gyro_b: true body rates [rad/s]; dt: step [s].
        """
        p = self.p
        x = np.concatenate((specific_force_b, gyro_b)).astype(float)
        if p.noise or p.bias:
            n = self._rng.standard_normal(12)
            if p.bias:
                self.bias += self._walk * math.sqrt(dt) * n[6:]
                x += self.bias
            if p.noise:
                x += self._sigma * n[:6]
        if p.saturate:
            r = self._range
            over = np.abs(x) > r
            if over.any():
                self.acc_clipped += bool(over[:3].any())
                self.gyro_clipped += bool(over[3:].any())
                np.clip(x, -r, r, out=x)
        if dt != self._dt:
            self._configure(dt, x)
        y = self._y
        y += self._alpha * (x - y)                       # exact first-order ZOH low-pass
        reading = np.round(y / self._lsb) * self._lsb if p.quantize else y.copy()
        ring = self._ring
        if ring is not None:
            i = self._ring_i
            out = ring[i].copy()
            ring[i] = reading
            self._ring_i = (i + 1) % len(ring)
        else:
            out = reading
        return out[:3], out[3:]


@dataclass(frozen=True)
class EstimatorNoiseParams:
    attitude_sigma: float = 0.005     # [rad] per axis, as a random rotation (Table 1)
    position_sigma: float = 0.02      # [m] (Table 1)
    rate_sigma: float = 0.15          # [rad/s] (Table 1 prints rad/s², read as a rate)
    velocity_sigma: float = 0.05      # [m/s] (Table 1)
    noise: bool = True


class EstimatorNoise:
    """Corrupts the true state into the estimator stream the autopilot receives."""

    def __init__(self, params: EstimatorNoiseParams | None = None,
                 rng: np.random.Generator | None = None):
        self.p = params or EstimatorNoiseParams()
        self._rng = rng if rng is not None else np.random.default_rng(0)

    def sample(self, p, v, q_wxyz, w_b):
        """(p [m], v [m/s], q (w, x, y, z) body→world, ω_b [rad/s]) → noisy copies.

        Attitude noise: q ⊗ δq, δq the rotation by a body-frame rotation vector ~ N(0, σ² I).
        """
        par = self.p
        if not par.noise:
            return (np.array(p, dtype=float), np.array(v, dtype=float),
                    np.array(q_wxyz, dtype=float), np.array(w_b, dtype=float))
        n = self._rng.standard_normal(12)
        p = par.position_sigma * n[0:3] + p
        v = par.velocity_sigma * n[3:6] + v
        w = par.rate_sigma * n[6:9] + w_b
        qw, qx, qy, qz = q_wxyz.tolist() if hasattr(q_wxyz, "tolist") else q_wxyz
        a = par.attitude_sigma
        rx, ry, rz = a * n[9], a * n[10], a * n[11]
        ang = math.sqrt(rx * rx + ry * ry + rz * rz)
        if ang > 0.0:
            s = math.sin(0.5 * ang) / ang
            dw, dx, dy, dz = math.cos(0.5 * ang), rx * s, ry * s, rz * s
        else:
            dw, dx, dy, dz = 1.0, 0.0, 0.0, 0.0
        q = np.array((qw * dw - qx * dx - qy * dy - qz * dz,       # Hamilton product q ⊗ δq
                      qw * dx + qx * dw + qy * dz - qz * dy,
                      qw * dy - qx * dz + qy * dw + qz * dx,
                      qw * dz + qx * dy - qy * dx + qz * dw))
        return p, v, q / math.sqrt(float(q @ q)), w


class LimitSwitches:
    """Landing-gear limit switches with hysteresis (§2.3.2): on at ≥ actuate, off at ≤ release."""

    def __init__(self, actuate: float = 0.75, release: float = 0.25, n_legs: int = 4):
        if not release < actuate:
            raise ValueError(f"limit-switch release ({release} N) must be below actuate "
                             f"({actuate} N)")
        self.actuate, self.release = float(actuate), float(release)
        self._state = [False] * n_legs

    def reset(self) -> None:
        self._state = [False] * len(self._state)

    @property
    def state(self) -> tuple[bool, ...]:
        return tuple(self._state)

    def update(self, f_n) -> tuple[bool, ...]:
        """Leg normal forces [N] → switch states (True = pressed)."""
        st = self._state
        for i, f in enumerate(f_n.tolist() if hasattr(f_n, "tolist") else f_n):
            if st[i]:
                if f <= self.release:
                    st[i] = False
            elif f >= self.actuate:
                st[i] = True
        return tuple(st)
