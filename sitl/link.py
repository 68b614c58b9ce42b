"""The vehicle's end of the HIL link: the delay line on the actuator path, liveness of the peer.

The ESC transport delay (Table 1: τ_d = 2 ms) is emulated on the wire, in simulation time: a
command computed from the sensor sample of time t is applied from t + τ_d on. In real time the
same line runs on arrival times. For latency experiments the line adds a jitter (each command a
further uniform [0, jitter] delay, so commands may overtake each other as on a real bus) and a
loss rate (a lost command is never applied: the ESC holds the last one). Both draws are a hash
of (seed, sample time), not a stream, so a lockstep flight is the same whatever order the
answers arrive in.
"""
from __future__ import annotations

import bisect
from dataclasses import dataclass, field


_M64 = (1 << 64) - 1


def unit_hash(seed: int, key: int, salt: int) -> float:
    """A uniform draw in [0, 1) from (seed, key, salt): SplitMix64's finaliser."""
    z = (seed * 0x9E3779B97F4A7C15 + key * 0xBF58476D1CE4E5B9 + salt * 0x94D049BB133111EB) & _M64
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _M64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _M64
    return ((z ^ (z >> 31)) >> 11) / float(1 << 53)


@dataclass
class DelayLine:
    """Messages become due `delay` after they were sent, in whatever clock the caller uses."""

    delay: float
    jitter: float = 0.0                          # extra delay, uniform in [0, jitter]
    loss: float = 0.0                            # probability that a command is lost
    seed: int = 0
    _due: list = field(default_factory=list)     # sorted (due_time, order, value)
    _n: int = 0
    lost: int = 0

    def push(self, t_sent: float, value) -> None:
        key = round(t_sent * 1e6)
        if self.loss > 0.0 and unit_hash(self.seed, key, 1) < self.loss:
            self.lost += 1
            return
        extra = self.jitter * unit_hash(self.seed, key, 2) if self.jitter > 0.0 else 0.0
        self._n += 1
        bisect.insort(self._due, (t_sent + self.delay + extra, self._n, value))

    def pop_due(self, now: float, eps: float = 1e-9):
        """The newest value whose due time has come (older due ones are superseded), or None."""
        out = None
        while self._due and self._due[0][0] <= now + eps:
            out = self._due.pop(0)[2]
        return out

    def __len__(self) -> int:
        return len(self._due)
