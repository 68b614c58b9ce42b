"""How long a peer has been silent, counting only the time we were there to hear it.

Each process of a flight watches its peers by the silence since their last datagram or sample
(a dead or hung peer is noticed after a timeout and reported in one line). A stall of our own
is not the peer's silence: with the bus's blocking congestion control (landing_contract.bus) a
slow recorder holds up the vehicle's and the autopilot's publishers together, and a loaded
machine can starve both processes at once; each then woke to find the other silent for longer
than the timeout and both stopped, mid-flight (seen: a campaign point with a test suite
running beside it). So a gap of more than `stall` seconds between two looks counts as our own
stall, and the peer's silence starts again at its end.
"""
from __future__ import annotations

import time

STALL_S = 0.5
PEER_TIMEOUT_S = 1.5        # a peer silent on the HIL link this long (wall time) is declared gone
STARTUP_GRACE_S = 60.0      # the time a peer may take to appear at all (a cold numba cache)


class PeerClock:
    """`heard()` whenever the peer speaks; `look()` often, for its silence [s]."""

    __slots__ = ("last_heard", "_last_look", "stall", "_clock")

    def __init__(self, stall: float = STALL_S, clock=time.monotonic):
        self._clock = clock
        self.stall = float(stall)
        self.last_heard = self._last_look = clock()

    def heard(self) -> None:
        self.last_heard = self._clock()

    def look(self) -> float:
        now = self._clock()
        if now - self._last_look > self.stall:     # we were away: not the peer's silence
            self.last_heard = now
        self._last_look = now
        return now - self.last_heard
