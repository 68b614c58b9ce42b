"""How the stack's processes are stopped: SIGINT and SIGTERM raise KeyboardInterrupt, so every
process closes its log streams and sockets on either (its `finally`), whatever it inherited.

A process started in the background of a shell without job control (`cmd &` in a script, a CI
runner) inherits SIGINT ignored, and Python then installs no handler for it. `sitl up` started
that way did not stop on SIGINT, and `Stack.stop`'s SIGINT left its vehicle and autopilot running
until the SIGKILL 3 s later, so the flight's log lacked both end-of-stream markers (seen in CI:
`complete: false` with every sample in it)."""
from __future__ import annotations

import signal


def _interrupt(_signum, _frame) -> None:
    raise KeyboardInterrupt


def stop_on_interrupt_or_terminate() -> None:
    """SIGINT and SIGTERM -> KeyboardInterrupt in the main thread."""
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, _interrupt)
