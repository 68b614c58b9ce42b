"""The autopilot loop answers a re-sent lockstep sample again instead of resetting the flight.

The lockstep vehicle re-sends every sample it has no answer to after RESEND_S of wall time
(sitl/vehicle.py); on a loaded machine a sample the autopilot already answered then arrives
after a newer one. The loop used to read that as "time went backwards" and reset, which
disarmed the vehicle mid take-off. A real `Autopilot` (real sockets and bus session) on a free
instance, fed samples directly.
"""
import numpy as np

from autopilot.hil import _sample
from autopilot.loop import STALE_US, Autopilot
from landing_contract.ports import Ports, free_instance, release_instance

# at rest, level: FRD accel -g on z, zero rates; odometry with the unit quaternion
IMU = (0.0, 0.0, -9.81, 0.0, 0.0, 0.0)
ODO = (0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def sample(t_us):
    return _sample(t_us, IMU, ODO, 15)


def test_a_resent_sample_gets_its_answer_again_and_the_flight_goes_on():
    n = free_instance(70)
    ap = Autopilot(Ports(n), "lockstep", "baseline")
    sent = []
    ap.hil.link.send_raw = lambda frame, addr: sent.append(frame)     # record the answers
    try:
        ok, _ = ap.modes.arm(True, np.zeros(3))
        assert ok
        t0 = 2_000_000
        for k in range(3):
            ap.cycle(sample(t0 + 1000 * k))
        answers = list(sent)
        ap.cycle(sample(t0 + 1000))                  # re-sent by the vehicle: answered again
        assert sent[-1] == answers[1] and len(sent) == 4 and ap.hil.resent == 1
        assert ap.modes.s.armed and ap.t_us_last == t0 + 2000
        ap.cycle(sample(t0 + 3000))                  # and the flight goes on
        assert len(sent) == 5 and ap.modes.s.armed
        ap.cycle(sample(t0 + 3000 - STALE_US // 2))  # older than the answers kept: dropped
        assert len(sent) == 5 and ap.modes.s.armed and ap.t_us_last == t0 + 3000
        ap.cycle(sample(t0 - STALE_US * 5))          # far back without a reset message: reset
        assert not ap.modes.s.armed and ap.t_us_last == t0 - STALE_US * 5
    finally:
        ap.close()
        release_instance(n)
