"""The vehicle's end of the HIL link: the delay lines of the actuator and sensor paths.

The ESC transport delay (Table 1: τ_d = 2 ms) is emulated on the wire, in simulation time: a
command answering the sensor sample delivered at time t is applied from t + τ_d on. In real
time the same line runs on arrival times. For latency experiments the line adds a jitter (each
command a further uniform [0, jitter] delay, so commands may overtake each other as on a real
bus), a loss rate (a lost command is never applied: the ESC holds the last one) and a duplication
rate (a duplicated command arrives twice, the copy with a jitter draw of its own, so a late copy
re-applies an older command, as a UDP datagram duplicated on the way would).

The sensor path has a line of its own (off by default: the IMU's 2 ms transport delay is part
of the sensor model, sitl/sensors.py): a sample sensed at t is delivered to the autopilot at
t + delay + jitter, or never. A sample overtaken by a newer one is dropped on delivery, as an
autopilot drops IMU samples whose time stamp goes backwards, so the autopilot sees a stream of
increasing time stamps with gaps. Its commands then answer a stale sample, and τ_d runs from
the delivery. A duplicated sample is delivered again when its copy falls due (whichever copy
comes first is the delivery): the autopilot sees a time stamp it has already answered and must
answer it from its cache or ignore it (autopilot/loop.py), never fly it twice.

Every draw is a hash of (seed, sample time, path), not a stream, so a lockstep flight is the
same whatever order the datagrams arrive in.
"""
from __future__ import annotations

import bisect
from dataclasses import dataclass, field


_M64 = (1 << 64) - 1
_DUP = 11         # salt offset of the duplication draws (loss and jitter use 1 and 2; the
                  # paths' salts are 0 and 2, so no two kinds of draw share a stream)
_RECENT = 4096    # delivered sample stamps remembered to tell a duplicate from an overtaken one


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
    salt: int = 0                                # tells the paths' draws apart
    duplication: float = 0.0                     # probability that a command arrives twice
    _due: list = field(default_factory=list)     # sorted (due_time, order, value, is_copy)
    _n: int = 0
    lost: int = 0
    duplicated: int = 0

    def push(self, t_sent: float, value, key: int | None = None) -> None:
        """Queue `value` sent at t_sent; its draws come from `key` (default: t_sent in µs)."""
        if key is None:
            key = round(t_sent * 1e6)
        if self.loss > 0.0 and unit_hash(self.seed, key, self.salt + 1) < self.loss:
            self.lost += 1
            return
        self._insert(t_sent, value, key, self.salt + 2, False)
        if self.duplication > 0.0 and unit_hash(self.seed, key, self.salt + _DUP) < self.duplication:
            self.duplicated += 1
            self._insert(t_sent, value, key, self.salt + _DUP + 1, True)

    def _insert(self, t_sent: float, value, key: int, jitter_salt: int, is_copy: bool) -> None:
        """Queue one copy, due after the delay and its own jitter draw."""
        extra = 0.0
        if self.jitter > 0.0:
            extra = self.jitter * unit_hash(self.seed, key, jitter_salt)
        self._n += 1
        bisect.insort(self._due, (t_sent + self.delay + extra, self._n, value, is_copy))

    def pop_due(self, now: float, eps: float = 1e-9):
        """The newest value whose due time has come (older due ones are superseded), or None."""
        due = self.pop_all_due(now, eps)
        return due[-1] if due else None

    def pop_all_due(self, now: float, eps: float = 1e-9) -> list:
        """Every value whose due time has come, in the order they fall due."""
        return [v for v, _copy in self.pop_all_due_marked(now, eps)]

    def pop_all_due_marked(self, now: float, eps: float = 1e-9) -> list:
        """`pop_all_due` as (value, is_copy): is_copy marks a duplicate's second copy."""
        due = self._due
        n = 0
        while n < len(due) and due[n][0] <= now + eps:
            n += 1
        out = [(v, c) for _t, _n, v, c in due[:n]]
        del due[:n]
        return out

    def __len__(self) -> int:
        return len(self._due)


class SensorPath:
    """The sensor path's line: samples in as sensed, out as delivered (overtaken ones dropped,
    duplicates delivered again)."""

    def __init__(self, delay: float = 0.0, jitter: float = 0.0, loss: float = 0.0, seed: int = 0,
                 duplication: float = 0.0):
        self.line = DelayLine(delay, jitter, loss, seed, salt=2, duplication=duplication)
        self.direct = delay == 0.0 and jitter == 0.0 and loss == 0.0 and duplication == 0.0
        self.last_us = -1
        self.delivered = 0
        self.overtaken = 0                   # arrived after a newer sample: dropped
        self.repeated = 0                    # a duplicate's later copy, delivered again
        self._recent: dict[int, None] = {}   # stamps delivered lately (insertion order)

    @property
    def lost(self) -> int:
        return self.line.lost

    def deliver(self, t_us: int, frame: bytes, now: float) -> list[tuple[int, bytes, bool]]:
        """Put the sample of t_us on the line; returns the (t_us, frame, repeated) delivered at
        `now`, oldest first; repeated: a copy of a sample delivered before."""
        if self.direct:
            self.delivered += 1
            return [(t_us, frame, False)]
        self.line.push(t_us * 1e-6, (t_us, frame))
        out = []
        recent = self._recent
        for (tu, fr), _copy in self.line.pop_all_due_marked(now):
            if tu in recent:                 # the other copy came first
                self.repeated += 1
                out.append((tu, fr, True))
                continue
            if tu <= self.last_us:
                self.overtaken += 1
                continue
            self.last_us = tu
            self.delivered += 1
            out.append((tu, fr, False))
            if self.line.duplication > 0.0:
                recent[tu] = None
                if len(recent) > _RECENT:
                    del recent[next(iter(recent))]
        return out

    def counts(self) -> dict:
        return {"sensor_delivered": self.delivered, "sensor_lost": self.lost,
                "sensor_overtaken": self.overtaken, "sensor_duplicated": self.line.duplicated,
                "sensor_repeated": self.repeated}
