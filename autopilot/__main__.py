"""The autopilot process: `python -m autopilot --instance N --clock lockstep|realtime`.

AUTOPILOT_RECORD=FILE.npz writes the HIL sensor stream of the last episode (wire fields) and its
mission at exit: the input of `benchmarks.control_cycle` (its --record flag sets it).
"""
from __future__ import annotations

import argparse
import json
import os
import sys

from landing_contract.ports import PortBusy, Ports
from landing_contract.signals import stop_on_interrupt_or_terminate

from .hil import RESET, VehicleLost
from .loop import Autopilot


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="autopilot", description="the flight-controller process")
    ap.add_argument("--instance", type=int, default=0)
    ap.add_argument("--clock", choices=("lockstep", "realtime"), default="realtime")
    ap.add_argument("--controller", default="baseline", help="controller variant")
    ap.add_argument("--params", default="{}", help="JSON object of controller parameter overrides")
    a = ap.parse_args(argv)
    stop_on_interrupt_or_terminate()
    try:
        pilot = Autopilot(Ports(a.instance), a.clock, a.controller, json.loads(a.params))
    except (PortBusy, RuntimeError, ValueError, KeyError) as e:
        print(f"autopilot: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:                  # stopped while starting: nothing opened to close
        return 0
    record = os.environ.get("AUTOPILOT_RECORD")
    if record:
        pilot.hil.decoder.tap = []
    code = 0
    try:
        pilot.run()
    except VehicleLost as e:
        print(str(e), file=sys.stderr)
        code = 3
    except KeyboardInterrupt:
        code = 0
    finally:
        pilot.close()
        if record:
            _write_record(record, pilot)
    return code


def _write_record(path: str, pilot: Autopilot) -> None:
    """The samples after the last reset, as float32 wire fields, and the mission flown."""
    import numpy as np

    tap = pilot.hil.decoder.tap
    last = max((i for i, s in enumerate(tap) if s is RESET), default=-1)
    rows = [s for s in tap[last + 1:] if s is not RESET]
    mission = [(it.command, *it.params, it.x, it.y, it.z) for it in pilot.modes.s.mission]
    np.savez_compressed(path, t_us=np.array([r[0] for r in rows], dtype=np.int64),
                        imu=np.array([r[1] for r in rows], dtype=np.float32),
                        odo=np.array([r[2] for r in rows], dtype=np.float32),
                        switches=np.array([r[3] for r in rows], dtype=np.uint8),
                        mission=np.array(mission, dtype=float).reshape(-1, 8),
                        home=np.asarray(pilot.modes.home, dtype=float),
                        controller=np.array(pilot.controller.name))


if __name__ == "__main__":
    from landing_contract import profiling
    code = profiling.run_process("autopilot", main)
    # Everything is closed and written by now (bus, sockets, the record). The interpreter's own
    # teardown, with numba's compiled kernels loaded, takes ~0.2 s more: skipped, so that a
    # survivor of a dead peer is gone within the time the ground station waits for it.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
