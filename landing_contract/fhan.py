"""Han's time-optimal synthesis function `fhan` and his discrete tracking differentiator (ADRC,
Han 2009, ref. [14]): the controller's attitude-reference TD (§2.3.1) and the ZMP FHAN filter
(§2.2.2, Table 1: r = 6100, h = 0.127), which `gcs score` also runs on the true ZMP to compare
the estimate with it. `h` is the filter factor, `dt` the step (autopilot/control/filters.py
explains the reading of Table 1).
"""
from __future__ import annotations

import math

import numpy as np


def fhan(x1: float, x2: float, r: float, h: float) -> float:
    """Han's time-optimal synthesis function fhan(x1, x2, r, h) (Han 2009, Eq. of the discrete TD).

    x1: tracking error (state minus target), x2: its rate, r: acceleration bound ("speed factor"),
    h: filter factor [s]. Returns the commanded second derivative, |fhan| <= r.
    """
    d = r * h                                   # linear-zone half width in acceleration units
    d0 = h * d
    y = x1 + h * x2
    if y > d0 or y < -d0:
        a0 = math.sqrt(d * d + 8.0 * r * abs(y))
        a = x2 + 0.5 * (a0 - d) * (1.0 if y > 0.0 else -1.0)
    else:
        a = x2 + y / h
    if a > d:
        return -r
    if a < -d:
        return r
    return -r * a / d


class TrackingDifferentiator:
    """Han's discrete tracking differentiator on n channels (ADRC, Han 2009; §2.2.2, §2.3.1).

    fh = fhan(x1 - v, x2, r, h); x1 <- x1 + dt x2; x2 <- x2 + dt fh.

    r: acceleration bound [unit/s²]; h: filter factor [s] (h >= dt; larger h filters more, see the
    module docstring); dt: step [s]. `step(v)` takes a scalar (broadcast to all channels) or a
    length-n sequence and returns (x1, x2) as fresh numpy arrays of shape (n,), also when n == 1
    (take `[0]` for a scalar). Properties `x1`, `x2` read the current state the same way.
    """

    __slots__ = ("r", "h", "dt", "n", "_x1", "_x2")

    def __init__(self, r: float, h: float, dt: float, n: int = 1):
        if not (r > 0.0 and h > 0.0 and dt > 0.0):
            raise ValueError(f"TrackingDifferentiator needs r, h, dt > 0 (got {r}, {h}, {dt})")
        if h < dt:
            raise ValueError(f"the filter factor h={h} s must be at least the step dt={dt} s")
        self.r, self.h, self.dt, self.n = float(r), float(h), float(dt), int(n)
        self._x1 = [0.0] * self.n
        self._x2 = [0.0] * self.n

    def _broadcast(self, v) -> list[float]:
        if (type(v) is tuple or type(v) is list) and len(v) == self.n:   # the 1 kHz callers
            return [float(c) for c in v]
        if isinstance(v, (float, int)):
            return [float(v)] * self.n
        v = np.asarray(v, dtype=float).reshape(-1)
        if v.size == 1:
            return [float(v[0])] * self.n
        if v.size != self.n:
            raise ValueError(f"expected {self.n} channel(s), got {v.size}")
        return v.tolist()

    def step(self, v) -> tuple[np.ndarray, np.ndarray]:
        """Advance one step towards v; returns (x1, x2): the tracked signal and its derivative."""
        x1, x2 = self.step_lists(v)
        return np.array(x1), np.array(x2)

    def step_lists(self, v) -> tuple[list[float], list[float]]:
        """`step` returning (x1, x2) as fresh lists."""
        vv = self._broadcast(v)
        r, h, dt = self.r, self.h, self.dt
        x1, x2 = self._x1, self._x2
        for i in range(self.n):
            a1 = x1[i]
            a2 = x2[i]
            fh = fhan(a1 - vv[i], a2, r, h)      # Han's TD: x1 <- x1 + dt x2, x2 <- x2 + dt fhan
            x1[i] = a1 + dt * a2
            x2[i] = a2 + dt * fh
        return x1[:], x2[:]

    def step3(self, v0: float, v1: float, v2: float) -> tuple[list[float], list[float]]:
        """`step_lists` for three channels and float targets (the attitude TD), unrolled."""
        r, h, dt = self.r, self.h, self.dt
        (a0, a1, a2), (b0, b1, b2) = self._x1, self._x2
        f0, f1, f2 = fhan(a0 - v0, b0, r, h), fhan(a1 - v1, b1, r, h), fhan(a2 - v2, b2, r, h)
        x1 = self._x1 = [a0 + dt * b0, a1 + dt * b1, a2 + dt * b2]
        x2 = self._x2 = [b0 + dt * f0, b1 + dt * f1, b2 + dt * f2]
        return x1[:], x2[:]

    def lock(self, x1, x2=0.0) -> None:
        """Force the state (the attitude TD locks to x1 = η_est, x2 = 0 at touchdown, §2.3.1)."""
        self._x1 = self._broadcast(x1)
        self._x2 = self._broadcast(x2)

    def reset(self, x1=0.0) -> None:
        """Restart at rest at x1."""
        self.lock(x1, 0.0)

    @property
    def x1(self) -> np.ndarray:
        return np.array(self._x1)

    @property
    def x2(self) -> np.ndarray:
        return np.array(self._x2)
