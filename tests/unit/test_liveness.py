"""PeerClock: a peer's silence, not counting our own stalls."""
from landing_contract.liveness import PeerClock


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def test_silence_grows_while_we_look_and_restarts_when_heard():
    c = Clock()
    p = PeerClock(stall=0.5, clock=c)
    for _ in range(30):                 # looking every 0.05 s for 1.5 s: the silence is 1.5 s
        c.t += 0.05
        s = p.look()
    assert abs(s - 1.5) < 1e-9
    p.heard()
    c.t += 0.05
    assert abs(p.look() - 0.05) < 1e-9


def test_a_stall_of_our_own_is_not_the_peers_silence():
    c = Clock()
    p = PeerClock(stall=0.5, clock=c)
    c.t += 0.2
    p.look()
    c.t += 2.0                          # we were blocked (bus back-pressure, no CPU) for 2 s
    assert p.look() == 0.0              # the peer gets a full timeout from now
    for _ in range(20):
        c.t += 0.1
        s = p.look()
    assert abs(s - 2.0) < 1e-9          # and a dead peer is still found after it
