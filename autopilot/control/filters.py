"""Discrete filters and integrators of the controller (§2.2.2, §2.3.1, §2.3.3).

- `fhan` and `TrackingDifferentiator`: Han's time-optimal synthesis function and his discrete
  tracking differentiator (ADRC, Han 2009, ref. [14]). Used for the attitude references
  (η_ref and its derivative, locked at touchdown, §2.3.1) and as the ZMP FHAN filter (§2.2.2,
  Table 1: r = 6100, h = 0.127).
- `TustinLowPass2`: the 2nd-order low-pass of the outer loop, discretised with the pre-warped
  Tustin (bilinear) transform (§2.3.1).
- `etd2_step`: second-order exponential time differencing (Cox & Matthews 2002, ref. [18]) for the
  adaptive laws (Eq. 17-19).

Reading of Han's TD (the `h` of Table 1). Han writes the discrete TD as

    fh = fhan(x1 - v, x2, r0, h0);   x1 <- x1 + h x2;   x2 <- x2 + h fh

with h the sampling step and h0 >= h the *filter factor*. Table 1's "ZMP FHAN (r, h) = 6100,
0.127" cannot be a step at 1 kHz, so it is h0: here `h` is the filter factor and `dt` the step.
Consequence worth knowing: fhan is linear, fhan = -(e/h² + 2 x2/h), while |e + h x2| <= r h² and
|e/h + 2 x2| <= r h. With r = 6100, h = 0.127 that holds for errors below ~98 m, i.e. always for a
ZMP: the ZMP filter is a critically damped 2nd-order filter with natural frequency 1/h ≈ 7.9 rad/s
(time constant 0.127 s, -3 dB at ≈ 0.81 Hz), and r plays no role. The time-optimal (r-limited)
regime only appears for steps larger than r h².

All classes keep their state in Python floats (a loop over 2-3 channels with `math` is several
times faster than numpy on arrays this small) and hand back fresh numpy arrays, so a caller may keep
what it got without it changing under its feet; the 1 kHz callers use the `*_lists` variants,
which return fresh lists (the same numbers, without the array round trip).
"""
from __future__ import annotations

import math

import numpy as np

from landing_contract.fhan import TrackingDifferentiator, fhan  # the ground station's ZMP filter too

__all__ = [
    "fhan", "TrackingDifferentiator", "TustinLowPass2", "tustin_lowpass2_coefficients",
    "etd1_coefficients", "etd2_coefficients", "etd2_step", "etd2_first_step",
]


# --------------------------------------------------------------------------------------------
# Pre-warped Tustin 2nd-order low-pass
# --------------------------------------------------------------------------------------------

def tustin_lowpass2_coefficients(fc: float, dt: float, zeta: float = 0.7071
                                 ) -> tuple[tuple[float, float, float], tuple[float, float]]:
    """H(s) = ω²/(s² + 2ζωs + ω²), ω = 2π fc, through s = ω/tan(ω dt/2) · (z-1)/(z+1) (§2.3.1).

    Pre-warping places the analogue response at fc exactly on the digital one at fc.
    Returns (b0, b1, b2), (a1, a2) normalised so that a0 = 1.
    """
    if not (0.0 < fc < 0.5 / dt):
        raise ValueError(f"cut-off fc={fc} Hz must lie in (0, Nyquist = {0.5 / dt} Hz)")
    w0 = 2.0 * math.pi * fc
    k = 1.0 / math.tan(0.5 * w0 * dt)           # K/ω with the pre-warped K = ω / tan(ω dt / 2)
    a0 = k * k + 2.0 * zeta * k + 1.0
    b0 = 1.0 / a0
    return (b0, 2.0 * b0, b0), (2.0 * (1.0 - k * k) / a0, (k * k - 2.0 * zeta * k + 1.0) / a0)


class TustinLowPass2:
    """2nd-order low-pass, pre-warped Tustin (§2.3.1), n independent channels, unity DC gain.

    Transposed direct form II. `step(u)` takes a scalar (broadcast) or a length-n sequence and
    returns y as a numpy array of shape (n,). `reset(u0)` puts it in steady state at u0.
    """

    __slots__ = ("fc", "dt", "zeta", "n", "_b", "_a", "_s1", "_s2")

    def __init__(self, fc: float, dt: float, zeta: float = 0.7071, n: int = 3):
        self.fc, self.dt, self.zeta, self.n = float(fc), float(dt), float(zeta), int(n)
        self._b, self._a = tustin_lowpass2_coefficients(self.fc, self.dt, self.zeta)
        self._s1 = [0.0] * self.n
        self._s2 = [0.0] * self.n

    def _broadcast(self, u) -> list[float]:
        if (type(u) is list or type(u) is tuple) and len(u) == self.n:   # the 1 kHz callers
            return [float(c) for c in u]
        if isinstance(u, (float, int)):
            return [float(u)] * self.n
        u = np.asarray(u, dtype=float).reshape(-1)
        if u.size == 1:
            return [float(u[0])] * self.n
        if u.size != self.n:
            raise ValueError(f"expected {self.n} channel(s), got {u.size}")
        return u.tolist()

    def step(self, u) -> np.ndarray:
        return np.array(self.step_list(u))

    def step_list(self, u) -> list[float]:
        """`step` returning y as a fresh list."""
        uu = self._broadcast(u)
        b0, b1, b2 = self._b
        a1, a2 = self._a
        s1, s2 = self._s1, self._s2
        y = [0.0] * self.n
        for i in range(self.n):
            ui = uu[i]
            yi = b0 * ui + s1[i]                 # DF2T of the pre-warped Tustin biquad
            s1[i] = b1 * ui - a1 * yi + s2[i]
            s2[i] = b2 * ui - a2 * yi
            y[i] = yi
        return y

    def step3(self, u0: float, u1: float, u2: float) -> list[float]:
        """`step_list` for three channels and float inputs (the outer loop's a_raw), unrolled."""
        b0, b1, b2 = self._b
        a1, a2 = self._a
        (s10, s11, s12), (s20, s21, s22) = self._s1, self._s2
        y0, y1, y2 = b0 * u0 + s10, b0 * u1 + s11, b0 * u2 + s12   # DF2T, as `step`
        self._s1 = [b1 * u0 - a1 * y0 + s20, b1 * u1 - a1 * y1 + s21, b1 * u2 - a1 * y2 + s22]
        self._s2 = [b2 * u0 - a2 * y0, b2 * u1 - a2 * y1, b2 * u2 - a2 * y2]
        return [y0, y1, y2]

    def reset(self, u0=0.0) -> None:
        uu = self._broadcast(u0)
        b0, b1, b2 = self._b
        a1, a2 = self._a
        self._s2 = [(b2 - a2) * u for u in uu]
        self._s1 = [(b1 - a1 + b2 - a2) * u for u in uu]

    @property
    def coefficients(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """(b0, b1, b2), (1, a1, a2)."""
        return self._b, (1.0, *self._a)


# --------------------------------------------------------------------------------------------
# ETD2 (Cox & Matthews 2002) for dx/dt = a x + f(t)
# --------------------------------------------------------------------------------------------
# φ1(z) = (e^z - 1)/z, φ2(z) = (e^z - 1 - z)/z². ETD1: x+ = e^z x + h φ1 f_n.
# ETD2 (multistep, Cox & Matthews Eq. 22): x+ = e^z x + h[(φ1 + φ2) f_n - φ2 f_{n-1}], z = a h.
# As a -> 0 these tend to forward Euler and Adams-Bashforth 2; φ2 loses digits to cancellation
# near z = 0, so |z| < 0.1 uses its Taylor series (truncation < 3e-15 relative).

_PHI2_SERIES_Z = 0.1
_PHI2_TAYLOR = tuple(1.0 / math.factorial(k + 2) for k in range(9))   # z^k/(k+2)!, k = 0..8


def _phi2_series(z):
    acc = _PHI2_TAYLOR[-1]
    for c in _PHI2_TAYLOR[-2::-1]:
        acc = acc * z + c
    return acc


def _phi12_scalar(z: float) -> tuple[float, float]:
    if z == 0.0:
        return 1.0, 0.5
    em1 = math.expm1(z)
    phi1 = em1 / z
    phi2 = _phi2_series(z) if -_PHI2_SERIES_Z < z < _PHI2_SERIES_Z else (em1 - z) / (z * z)
    return phi1, phi2


def _phi12_array(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    small = np.abs(z) < _PHI2_SERIES_Z
    zs = np.where(z == 0.0, 1.0, z)
    em1 = np.expm1(zs)
    phi1 = np.where(z == 0.0, 1.0, em1 / zs)
    phi2 = np.where(small, _phi2_series(z), (em1 - zs) / (zs * zs))
    return phi1, phi2


def etd1_coefficients(a, dt: float):
    """(E, c) with x+ = E x + c f for dx/dt = a x + f, f held constant over the step (ETD1).

    Exact for piecewise-constant forcing; a scalar or an array (elementwise)."""
    if isinstance(a, (float, int)):
        z = float(a) * dt
        return math.exp(z), dt * _phi12_scalar(z)[0]
    z = np.asarray(a, dtype=float) * dt
    phi1, _ = _phi12_array(z)
    return np.exp(z), dt * phi1


def etd2_coefficients(a, dt: float):
    """(E, c_now, c_prev) with x+ = E x + c_now f_n + c_prev f_{n-1} (ETD2, Cox & Matthews 2002).

    Precompute these when a is constant over many steps; a scalar or an array (elementwise)."""
    if isinstance(a, (float, int)):
        z = float(a) * dt
        phi1, phi2 = _phi12_scalar(z)
        return math.exp(z), dt * (phi1 + phi2), -dt * phi2
    a = np.asarray(a, dtype=float)
    if a.size <= 16:                            # per-element math beats numpy's fixed overhead
        E, cn, cp = [], [], []
        for ai in a.reshape(-1).tolist():
            z = ai * dt
            phi1, phi2 = _phi12_scalar(z)
            E.append(math.exp(z))
            cn.append(dt * (phi1 + phi2))
            cp.append(-dt * phi2)
        return (np.array(E).reshape(a.shape), np.array(cn).reshape(a.shape),
                np.array(cp).reshape(a.shape))
    z = a * dt
    phi1, phi2 = _phi12_array(z)
    return np.exp(z), dt * (phi1 + phi2), -dt * phi2


def etd2_step(x, a, f_now, f_prev, dt: float):
    """One ETD2 step of dx/dt = a x + f(t) (Cox & Matthews 2002; integrates Eq. 17-19).

    x: state (scalar or array); a: scalar or array broadcastable to x (a < 0 is leakage; a -> 0
    is handled by its series limit, i.e. Adams-Bashforth 2); f_now = f(t_n), f_prev = f(t_{n-1}).
    f_prev=None takes an ETD1 step (first step, or after a reset). Returns x(t_n + dt).
    Exact when f is constant; second order for smooth f.
    """
    if f_prev is None:
        return etd2_first_step(x, a, f_now, dt)
    if isinstance(a, (float, int)) and isinstance(x, (float, int)):
        E, cn, cp = etd2_coefficients(float(a), dt)
        return E * x + cn * f_now + cp * f_prev
    E, cn, cp = etd2_coefficients(a, dt)
    return E * x + cn * f_now + cp * f_prev


def etd2_first_step(x, a, f_now, dt: float):
    """ETD1 step, x+ = e^{a dt} x + dt φ1(a dt) f_now: the start of the ETD2 multistep sequence."""
    E, c = etd1_coefficients(a if isinstance(a, (float, int)) else np.asarray(a, float), dt)
    return E * x + c * f_now
