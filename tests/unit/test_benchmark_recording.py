"""The control-cycle benchmark's recording is of today's controllers.

`benchmarks.control_cycle` times the controllers by replaying recorded flights open-loop. Its
figures describe today's controller only while, fed the recorded samples, it commands what was
flown; after a behaviour change the replay drives it into states it never flies (a stale
recording once had the replay run the bounded allocation and OSQP in 90 % of the cycles against
18 % in the flight). Replaying both recorded flights checks that, and is a determinism check of
the controllers too. It runs as the stack's processes do, with the CPU-dependent kernels pinned
(landing_contract/host.py). A deliberate change in behaviour fails this test: re-record with
`python -m benchmarks.control_cycle --record` (about 30 s) and commit the new file.
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from landing_contract.host import stack_math_env

ROOT = Path(__file__).resolve().parents[2]


def test_replays_reproduce_the_recorded_commands():
    env = {**os.environ, **stack_math_env()}
    r = subprocess.run([sys.executable, "-m", "benchmarks.control_cycle", "--check"], cwd=ROOT,
                       env=env, capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.count("replays its recorded flight") == 2, r.stdout
