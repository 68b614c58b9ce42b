"""The control-cycle benchmark's recording is of today's controllers.

`benchmarks.control_cycle` times the controllers by replaying recorded flights open-loop. Its
figures describe today's controller only while, fed the recorded samples, it commands what was
flown; after a behaviour change the replay drives it into states it never flies (a stale
recording once had the replay run the bounded allocation and OSQP in 90 % of the cycles against
18 % in the flight). Replaying both recorded flights here checks that, and is a determinism
check of the controllers too. A deliberate change in behaviour fails this test: re-record with
`python -m benchmarks.control_cycle --record` (about 30 s) and commit the new file.
"""
from __future__ import annotations

import pytest

from benchmarks import control_cycle as cc


@pytest.mark.parametrize("variant", cc.FLIGHTS)
def test_replay_reproduces_the_recorded_commands(variant):
    pkg = cc.load_autopilot(None, "autopilot")
    pkg.control.load_variants()
    flight = cc.load_flights()[variant]
    run = cc.fly(pkg, variant, flight, cc.samples_of(pkg, flight))
    assert len(run["thrust"]) == len(flight["t_us"])
    verdict = cc.replay_check(flight, run["thrust"])
    assert verdict.startswith("replays its recorded flight"), verdict
