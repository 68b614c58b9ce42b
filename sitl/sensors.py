"""Sensor models (§3.1.1, Table 1, §2.3.2): IMU, magnetometer, estimator-output noise, leg limit
switches.

IMU path, per axis: truth + white noise + random-walk bias → saturation at the full-scale
range → first-order low-pass → quantisation to the output resolution → 2 ms transport delay
(ring buffer). Estimator outputs (what the paper's EKF stream would carry) get zero-mean
Gaussian noise; attitude noise is a small random rotation. Magnetometer (not in the paper; what
PX4's health checks and ground stations expect of a vehicle): a constant Earth field in the
world frame rotated into the body, plus white noise.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

NOISE_BLOCK = 256                    # samples of noise drawn at once (same stream)


class NormalStream:
    """A sensor's standard normals, `WIDTH` per sample, drawn NOISE_BLOCK samples at once from
    its generator `_rng`: the same sequence as one `standard_normal(WIDTH)` per sample."""

    WIDTH = 12
    _block: list = []
    _draw_i = 0

    def _normals(self) -> list:
        i, n = self._draw_i, self.WIDTH
        if i >= len(self._block):
            self._block, i = self._rng.standard_normal(n * NOISE_BLOCK).tolist(), 0
        self._draw_i = i + n
        return self._block[i:i + n]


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


class Imu(NormalStream):
    """Accelerometer and gyroscope in body FLU; `sample` once per physics step."""

    def __init__(self, params: ImuParams | None = None, rng: np.random.Generator | None = None):
        self.p = params or ImuParams()
        self._rng = rng if rng is not None else np.random.default_rng(0)
        self._sigma = np.array([self.p.acc_sigma] * 3 + [self.p.gyro_sigma] * 3)
        self._walk = np.array([self.p.acc_bias_walk] * 3 + [self.p.gyro_bias_walk] * 3)
        self._range = np.array([self.p.acc_range] * 3 + [self.p.gyro_range] * 3)
        self._lsb = 2.0 * self._range / 2.0 ** self.p.bits
        self._sigma_l, self._walk_l = self._sigma.tolist(), self._walk.tolist()
        self._range_l, self._lsb_l = self._range.tolist(), self._lsb.tolist()
        self._dt = None
        self.reset()

    def reset(self) -> None:
        self._bias = [0.0] * 6           # [acc (3), gyro (3)]
        self._y = None                   # filter state, initialised on the first sample
        self._ring = None
        self._dt = None
        self.acc_clipped = 0             # samples with an accelerometer axis beyond its range
        self.gyro_clipped = 0            # samples with a gyroscope axis beyond its range

    @property
    def bias(self) -> np.ndarray:
        """The random-walk biases [acc (3) m/s², gyro (3) rad/s]."""
        return np.array(self._bias)

    def counts(self) -> dict:
        """Samples clipped at the full-scale range since the last reset."""
        return {"acc_clipped": self.acc_clipped, "gyro_clipped": self.gyro_clipped}

    def _configure(self, dt: float, x: list) -> None:
        self._dt = dt
        self._alpha = -math.expm1(-2.0 * math.pi * self.p.lpf_hz * dt) if self.p.lpf else 1.0
        n = int(round(self.p.delay / dt)) if self.p.delayed else 0
        x0 = [_round_half_even(v / q) * q for v, q in zip(x, self._lsb_l)] if self.p.quantize else list(x)
        self._ring = [list(x0) for _ in range(n)] if n else None
        self._ring_i = 0
        self._y = list(x)

    def sample(self, specific_force_b, gyro_b, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """One IMU sample: (accelerometer [m/s²], gyroscope [rad/s]), body FLU.

        specific_force_b: true proper acceleration (≈ +9.81 z at rest) [m/s²];
        gyro_b: true body rates [rad/s]; dt: step [s]. Plain floats, per axis the operations of
        `sample_reference` in its order.
        """
        p = self.p
        x = _float_list(specific_force_b) + _float_list(gyro_b)
        if p.noise or p.bias:
            n = self._normals()
            if p.bias:
                sq = math.sqrt(dt)
                b = self._bias
                for k in range(6):
                    b[k] += self._walk_l[k] * sq * n[6 + k]
                    x[k] += b[k]
            if p.noise:
                for k in range(6):
                    x[k] += self._sigma_l[k] * n[k]
        if p.saturate:
            r = self._range_l
            acc_over = abs(x[0]) > r[0] or abs(x[1]) > r[1] or abs(x[2]) > r[2]
            gyro_over = abs(x[3]) > r[3] or abs(x[4]) > r[4] or abs(x[5]) > r[5]
            if acc_over or gyro_over:
                self.acc_clipped += acc_over
                self.gyro_clipped += gyro_over
                x = [min(max(v, -r[k]), r[k]) for k, v in enumerate(x)]
        if dt != self._dt:
            self._configure(dt, x)
        y, al = self._y, self._alpha
        for k in range(6):
            y[k] += al * (x[k] - y[k])                   # exact first-order ZOH low-pass
        if p.quantize:
            reading = [_round_half_even(v / q) * q for v, q in zip(y, self._lsb_l)]
        else:
            reading = list(y)
        ring = self._ring
        if ring is not None:
            i = self._ring_i
            out = ring[i]
            ring[i] = reading
            self._ring_i = (i + 1) % len(ring)
        else:
            out = reading
        return np.array(out[:3]), np.array(out[3:])

    def sample_reference(self, specific_force_b, gyro_b, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """`sample` in numpy on the same state (the readable twin, held equal in the tests)."""
        p = self.p
        x = np.concatenate((specific_force_b, gyro_b)).astype(float)
        if p.noise or p.bias:
            n = np.array(self._normals())
            if p.bias:
                bias = np.array(self._bias)
                bias += self._walk * math.sqrt(dt) * n[6:]
                self._bias = bias.tolist()
                x += bias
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
            self._configure(dt, x.tolist())
        y = np.array(self._y)
        y += self._alpha * (x - y)                       # exact first-order ZOH low-pass
        self._y = y.tolist()
        reading = np.round(y / self._lsb) * self._lsb if p.quantize else y.copy()
        ring = self._ring
        if ring is not None:
            i = self._ring_i
            out = np.array(ring[i])
            ring[i] = reading.tolist()
            self._ring_i = (i + 1) % len(ring)
        else:
            out = reading
        return out[:3], out[3:]


def _float_list(x) -> list:
    """Python floats from an array or a sequence."""
    return x.tolist() if hasattr(x, "tolist") else [float(v) for v in x]


def _round_half_even(v: float) -> float:
    """np.round of one float: half to even, the sign of zero kept, inf and nan as they are."""
    return math.copysign(float(round(v)), v) if math.isfinite(v) else v


@dataclass(frozen=True)
class EstimatorNoiseParams:
    attitude_sigma: float = 0.005     # [rad] per axis, as a random rotation (Table 1)
    position_sigma: float = 0.02      # [m] (Table 1)
    rate_sigma: float = 0.15          # [rad/s] (Table 1 prints rad/s², read as a rate)
    velocity_sigma: float = 0.05      # [m/s] (Table 1)
    noise: bool = True


class EstimatorNoise(NormalStream):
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
        n = self._normals()
        ps, vs, ws = par.position_sigma, par.velocity_sigma, par.rate_sigma
        p0, p1, p2 = p.tolist() if hasattr(p, "tolist") else p
        v0, v1, v2 = v.tolist() if hasattr(v, "tolist") else v
        w0, w1, w2 = w_b.tolist() if hasattr(w_b, "tolist") else w_b
        pe = np.array((ps * n[0] + p0, ps * n[1] + p1, ps * n[2] + p2))
        ve = np.array((vs * n[3] + v0, vs * n[4] + v1, vs * n[5] + v2))
        we = np.array((ws * n[6] + w0, ws * n[7] + w1, ws * n[8] + w2))
        return pe, ve, _attitude_noise(q_wxyz, par.attitude_sigma, n), we

    def sample_reference(self, p, v, q_wxyz, w_b):
        """`sample` in numpy (the readable twin, held equal in the tests)."""
        par = self.p
        if not par.noise:
            return (np.array(p, dtype=float), np.array(v, dtype=float),
                    np.array(q_wxyz, dtype=float), np.array(w_b, dtype=float))
        n = np.array(self._normals())
        p = par.position_sigma * n[0:3] + p
        v = par.velocity_sigma * n[3:6] + v
        w = par.rate_sigma * n[6:9] + w_b
        return p, v, _attitude_noise(q_wxyz, par.attitude_sigma, n.tolist()), w



def _attitude_noise(q_wxyz, a: float, n: list) -> np.ndarray:
    """q ⊗ δq, δq the rotation by the body-frame rotation vector a·n[9:12], normalised."""
    qw, qx, qy, qz = q_wxyz.tolist() if hasattr(q_wxyz, "tolist") else q_wxyz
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
    return q / math.sqrt(float(q @ q))


@dataclass(frozen=True)
class MagParams:
    # Earth's field at PX4 SITL's default home (landing_contract.geo.HOME_LAT/LON, Zurich), from
    # the World Magnetic Model for 2025, rounded: declination east of true north, inclination
    # (dip) below the horizontal, total intensity.
    declination_deg: float = 3.2
    inclination_deg: float = 63.6
    strength_gauss: float = 0.483
    # white noise σ per axis and sample [gauss]: the 0.4 mG/√Hz noise density of PX4's Gazebo
    # magnetometer at the 1 kHz sample rate (0.4e-3 · √1000)
    sigma: float = 0.01265
    noise: bool = True

    def __post_init__(self) -> None:
        # bounded so that every reading fits HIL_SENSOR's float32 fields
        for name, lo, hi in (("declination_deg", -180.0, 180.0), ("inclination_deg", -90.0, 90.0),
                             ("strength_gauss", 0.0, 10.0), ("sigma", 0.0, 1.0)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and lo <= v <= hi):
                raise ValueError(f"plant.params.mag.{name} must be a number in [{lo:g}, {hi:g}], got {v!r}")


def earth_field(p: MagParams) -> tuple[float, float, float]:
    """The field of `p` in the world frame (x north, y west, z up) [gauss]: NED (B cos I cos D,
    B cos I sin D, B sin I) with east and down negated."""
    d, i, b = math.radians(p.declination_deg), math.radians(p.inclination_deg), p.strength_gauss
    h = b * math.cos(i)
    return (h * math.cos(d), -h * math.sin(d), -b * math.sin(i))


class Magnetometer(NormalStream):
    """Three-axis magnetometer in body FLU [gauss]: m_b = Rᵀ m_w + σ n, the constant Earth field
    m_w rotated into the body by the true attitude, white noise from its own stream."""

    WIDTH = 3

    def __init__(self, params: MagParams | None = None, rng: np.random.Generator | None = None):
        self.p = params or MagParams()
        self._rng = rng if rng is not None else np.random.default_rng(0)
        self.field_w = earth_field(self.p)

    def sample(self, R) -> tuple[float, float, float]:
        """One sample; R: body -> world rotation (3 x 3). Plain floats, the operations of
        `sample_reference` in its order."""
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R.tolist() if hasattr(R, "tolist") else R
        w0, w1, w2 = self.field_w
        m0 = r00 * w0 + r10 * w1 + r20 * w2
        m1 = r01 * w0 + r11 * w1 + r21 * w2
        m2 = r02 * w0 + r12 * w1 + r22 * w2
        if self.p.noise:
            n, sg = self._normals(), self.p.sigma
            return (m0 + sg * n[0], m1 + sg * n[1], m2 + sg * n[2])
        return (m0, m1, m2)

    def sample_reference(self, R) -> tuple[float, float, float]:
        """`sample` in numpy (the readable twin, held equal in the tests)."""
        R, m_w = np.asarray(R, dtype=float), np.array(self.field_w)
        m = (R[0] * m_w[0] + R[1] * m_w[1]) + R[2] * m_w[2]    # Rᵀ m_w, row by row
        if self.p.noise:
            m = m + self.p.sigma * np.array(self._normals())
        return tuple(m.tolist())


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
