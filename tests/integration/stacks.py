"""`sitl up` as the integration tests start it: a real stack in its own process group, its
banner read, stopped at the end with Ctrl-C's SIGINT (as a user stops it)."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
from contextlib import contextmanager


@contextmanager
def sitl_up(instance: int, *args: str, banner_lines: int = 4):
    """(process, the first `banner_lines` lines it printed) of `sitl up --instance N ARGS`."""
    p = subprocess.Popen([sys.executable, "-m", "sitl.cli", "up", "--instance", str(instance), *args],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        yield p, [p.stdout.readline() for _ in range(banner_lines)]
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGINT)
            p.wait(timeout=10)
