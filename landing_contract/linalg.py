"""Small 3-D helpers for the 1 kHz paths (numpy's general routines cost ~15 µs a call on
3-vectors; these cost ~1 µs)."""
from __future__ import annotations

import math

import numpy as np


def cross3(a, b) -> np.ndarray:
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def quat_to_rows(w: float, x: float, y: float, z: float) -> tuple:
    """Unit quaternion (w, x, y, z) -> the rotation matrix's rows, as float tuples."""
    return ((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
            (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
            (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)))


def quat_to_matrix(q) -> np.ndarray:
    """Unit quaternion (w, x, y, z) -> rotation matrix."""
    w, x, y, z = q
    return np.array(quat_to_rows(w, x, y, z))


def rotate_rows(R, v) -> tuple:
    """R v on floats (R as rows), each entry's products summed in order."""
    (a, b, c), (d, e, f), (g, h, i) = R
    return (a * v[0] + b * v[1] + c * v[2], d * v[0] + e * v[1] + f * v[2],
            g * v[0] + h * v[1] + i * v[2])


def unrotate_rows(R, v) -> tuple:
    """Rᵀ v on floats (R as rows), each entry's products summed in order."""
    (a, b, c), (d, e, f), (g, h, i) = R
    return (a * v[0] + d * v[1] + g * v[2], b * v[0] + e * v[1] + h * v[2],
            c * v[0] + f * v[1] + i * v[2])


def matrix_to_quat(m) -> np.ndarray:
    """Rotation matrix -> unit quaternion (w, x, y, z) with w >= 0 (Shepperd's method)."""
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = (0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s)
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = ((m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s)
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = ((m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s)
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = ((m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s)
    q = np.array(q)
    return -q if q[0] < 0 else q
