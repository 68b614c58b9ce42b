"""OFFBOARD as PX4 has it: SET_POSITION_TARGET_LOCAL_NED setpoints (position or velocity, local
NED; acceleration, force and yaw fields are not flown and must be marked ignored) drive the
reference while the mode is OFFBOARD. The mode is entered only while setpoints arrive, and a
stream silent for LOSS_S of simulation time falls back to holding where the vehicle is (PX4's
COM_OF_LOSS_T, its failsafe hold). A position setpoint is flown as a smoothed leg
(modes.Modes._goto), a velocity setpoint as that velocity.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from landing_contract.hil import flip
from landing_contract.mavlink import incline_landing as d

LOSS_S = 1.0                 # [s] PX4's COM_OF_LOSS_T default
POS_IGNORE = (d.POSITION_TARGET_TYPEMASK_X_IGNORE | d.POSITION_TARGET_TYPEMASK_Y_IGNORE
              | d.POSITION_TARGET_TYPEMASK_Z_IGNORE)
VEL_IGNORE = (d.POSITION_TARGET_TYPEMASK_VX_IGNORE | d.POSITION_TARGET_TYPEMASK_VY_IGNORE
              | d.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
ACC_IGNORE = (d.POSITION_TARGET_TYPEMASK_AX_IGNORE | d.POSITION_TARGET_TYPEMASK_AY_IGNORE
              | d.POSITION_TARGET_TYPEMASK_AZ_IGNORE)
MAX_SPEED = 5.0              # [m/s] the fastest velocity setpoint taken


@dataclass
class Setpoint:
    t: float                          # simulation time it arrived
    p: np.ndarray | None = None       # world (z up) [m]
    v: np.ndarray | None = None       # world [m/s]


def setpoint_from(m, t: float) -> tuple[Setpoint | None, str]:
    """A SET_POSITION_TARGET_LOCAL_NED as a setpoint, or (None, why it is not flown)."""
    if m.coordinate_frame != d.MAV_FRAME_LOCAL_NED:
        return None, "offboard: only MAV_FRAME_LOCAL_NED setpoints"
    mask = m.type_mask
    if not mask & ACC_IGNORE == ACC_IGNORE or mask & d.POSITION_TARGET_TYPEMASK_FORCE_SET:
        return None, "offboard: acceleration setpoints are not flown"
    use_p, use_v = mask & POS_IGNORE == 0, mask & VEL_IGNORE == 0
    if not (use_p or use_v) or (mask & POS_IGNORE not in (0, POS_IGNORE)) or (mask & VEL_IGNORE not in (0, VEL_IGNORE)):
        return None, "offboard: a setpoint is a whole position or a whole velocity"
    sp = Setpoint(t)
    if use_p:
        if not all(math.isfinite(c) for c in (m.x, m.y, m.z)):
            return None, "offboard: non-finite position"
        sp.p = np.array(flip((m.x, m.y, m.z)))
    if use_v:
        if not all(math.isfinite(c) for c in (m.vx, m.vy, m.vz)):
            return None, "offboard: non-finite velocity"
        v = np.array(flip((m.vx, m.vy, m.vz)))
        n = float(np.linalg.norm(v))
        sp.v = v if n <= MAX_SPEED else v * (MAX_SPEED / n)
    return sp, ""


def same(a: Setpoint | None, b: Setpoint) -> bool:
    """The same target (a stream repeats its setpoint): the leg under way goes on."""
    if a is None:
        return False
    eq = lambda x, y: (x is None and y is None) or (x is not None and y is not None and np.array_equal(x, y))  # noqa: E731
    return eq(a.p, b.p) and eq(a.v, b.v)
