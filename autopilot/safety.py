"""Arming checks and automatic disarming, as PX4's commander has them.

Pre-arm: the estimator stream is valid (received, finite, a unit attitude quaternion) and the
vehicle is no more than ARM_TILT_DEG from level (PX4 refuses arming when its attitude check
fails). Auto-disarm: COM_DISARM_LAND seconds after a NAV_LAND / RTL landing is on the ground, and
on a tip-over: tilt beyond FD_TILT_DEG for TIPOVER_S (PX4's failure detector FD_FAIL_R/P and
its trigger time), beyond INCLINE_TIPOVER_DEG during an incline landing, where standing on a
slope of up to 60° is the point. The incline landing is not disarmed when it touches down: its
touchdown logic holds the vehicle on the slope with the rotors, and the flight's judge ends it.
"""
from __future__ import annotations

import math

from landing_contract.mavlink import incline_landing as d

ARM_TILT_DEG = 30.0         # [deg] the steepest attitude arming accepts
DISARM_LAND_S = 2.0         # [s] PX4's COM_DISARM_LAND default
FD_TILT_DEG = 60.0          # [deg] PX4's FD_FAIL_R / FD_FAIL_P default
INCLINE_TIPOVER_DEG = 85.0  # [deg] on its side or beyond, during an incline landing
TIPOVER_S = 0.3             # [s] PX4's FD_FAIL_R_TTRI / FD_FAIL_P_TTRI default


def tilt_deg(q_wxyz) -> float:
    """Angle between the body z axis and the vertical: cos θ = 1 - 2 (q_x² + q_y²)."""
    _, x, y, _ = (float(c) for c in q_wxyz)
    return math.degrees(math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y)))))


def estimate_valid(state: dict) -> tuple[bool, str]:
    if not state:
        return False, "no estimate from the vehicle yet"
    for key in ("p", "v", "q", "w"):
        if not all(math.isfinite(float(c)) for c in state[key]):
            return False, f"estimate invalid ({key} not finite)"
    n = math.sqrt(sum(float(c) * float(c) for c in state["q"]))
    if abs(n - 1.0) > 0.01:
        return False, "estimate invalid (attitude not a unit quaternion)"
    return True, ""


def prearm(state: dict) -> tuple[bool, str]:
    """(ok, why not): what PX4 would print as 'Preflight Fail: ...'."""
    ok, why = estimate_valid(state)
    if not ok:
        return False, f"Arming denied: {why}"
    tilt = tilt_deg(state["q"])
    if tilt > ARM_TILT_DEG:
        return False, f"Arming denied: tilted {tilt:.0f} deg (limit {ARM_TILT_DEG:.0f})"
    return True, ""


class AutoDisarm:
    """Watches an armed vehicle; `update` says why to disarm it now, or None."""

    def __init__(self) -> None:
        self._landed_since: float | None = None
        self._tipped_since: float | None = None

    def update(self, t: float, state: dict, modes) -> str | None:
        s = modes.s
        if not s.armed or not state:
            self._landed_since = self._tipped_since = None
            return None
        limit = INCLINE_TIPOVER_DEG if modes.landing == "incline" else FD_TILT_DEG
        if tilt_deg(state["q"]) > limit:
            self._tipped_since = t if self._tipped_since is None else self._tipped_since
            if t - self._tipped_since >= TIPOVER_S - 1e-9:     # (sums of 1 ms steps)
                return "tip-over detected: disarmed"
        else:
            self._tipped_since = None
        if modes.landing == "land" and s.landed_state == d.MAV_LANDED_STATE_ON_GROUND:
            self._landed_since = t if self._landed_since is None else self._landed_since
            if t - self._landed_since >= DISARM_LAND_S - 1e-9:
                return "landed: disarmed"
        else:
            self._landed_since = None
        return None
