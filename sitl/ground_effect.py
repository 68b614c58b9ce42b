"""Ground effect (App. B.2, Eq. A15): Cheeseman–Bennett thrust ratio and per-rotor heights.

`rotor_heights` casts one ray per rotor hub along −body z with a single
`pybullet.rayTestBatch` call; `thrust_ratio` turns the heights into the factor of Eq. A15
that `aero.RotorAero.wrench` applies to forward thrust.

The world below the vehicle is known: the ground plane z = 0 and the finite platform box.
`plane_height` computes the same height in closed form where the ray provably hits one of
them (it misses the platform box grown by a margin and meets the ground, or it enters the
platform's top face from above inside its rectangle shrunk by that margin, the ground not
before it), and says "unknown" otherwise (side faces, edges, a hub below the top plane, a hit
within the margin of the ray's end): there the plant falls back to the ray cast, which stays
the reference in tests. In the attitudes of a landing the two agree to rounding; at grazing
incidence Bullet's convex cast against the box stops short or overshoots (by up to decimetres),
where the closed form is exact. `step_kernels.plane_heights` is its compiled twin.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet


@dataclass(frozen=True)
class GroundEffectParams:
    # Cheeseman–Bennett diverges at h = R/4 and over-predicts below h ≈ R/2 (their image-
    # source model; measured quadrotor data flatten out near 1.3). We hold h ≥ 0.5 R, which
    # caps the ratio at 4/3 (chosen; configurable).
    h_floor_over_r: float = 0.5
    max_range: float = 5.0            # ray length [m]; beyond 5 R the ratio is within 0.3 % of 1
    enabled: bool = True


def thrust_ratio(h, radius: float, v_ind, v_xy,
                 h_floor_over_r: float = GroundEffectParams.h_floor_over_r) -> np.ndarray:
    """Eq. A15: F_true/F_cmd = 1 + R²/(16h² − R²) · sqrt(v_i² / (‖v_xy‖² + v_i²)).

    h: (4,) rotor heights above the surface along −body z [m] (inf: nothing below);
    radius: rotor radius R [m]; v_ind: (4,) induced velocities [m/s]; v_xy: horizontal
    speed ‖v_xy^e‖ [m/s], scalar or (4,). Heights are held at ≥ h_floor_over_r·R (> R/4).
    Hover (v_i = v_xy = 0) takes the static limit, factor 1 on the correction.
    """
    r2 = radius * radius
    h_min = h_floor_over_r * radius
    hs = h.tolist() if hasattr(h, "tolist") else list(h)
    vis = v_ind.tolist() if hasattr(v_ind, "tolist") else list(v_ind)
    try:                                    # one horizontal speed for the vehicle ...
        vxy2 = [float(v_xy) ** 2] * len(hs)
    except TypeError:                       # ... or one per rotor
        vxy2 = [v * v for v in np.asarray(v_xy, dtype=float).tolist()]
    out = [1.0] * len(hs)
    for i, (hi, vi) in enumerate(zip(hs, vis)):
        if hi == math.inf:
            continue
        hi = hi if hi > h_min else h_min
        den = vi * vi + vxy2[i]
        speed_factor = math.sqrt(vi * vi / den) if den > 0.0 else 1.0
        out[i] = 1.0 + r2 / (16.0 * hi * hi - r2) * speed_factor
    return np.array(out)


def rotor_heights(client_id: int, hub_world, down_world, max_range: float,
                  collision_filter_mask: int = -1) -> np.ndarray:
    """Distance from each hub to the first surface along −body z, by one rayTestBatch call.

    hub_world: (4, 3) hub positions in the world [m]; down_world: (3,) unit vector −R_b^e e3;
    max_range: ray length [m]. Returns (4,) heights [m], inf where nothing is hit.
    The vehicle's own legs sit right under the hubs: put the vehicle in a collision-filter
    group of its own (pybullet.setCollisionFilterGroupMask, e.g. group 8) and pass a mask that
    excludes it (~8), or the rays report the feet. Bullet's defaults are group 1 for dynamic
    and group 2 for static bodies, so the mask must keep bit 2 for a static platform.
    """
    hubs = np.asarray(hub_world, dtype=float)
    ends = hubs + max_range * np.asarray(down_world, dtype=float)
    hits = pybullet.rayTestBatch(hubs.tolist(), ends.tolist(),
                                 collisionFilterMask=collision_filter_mask,
                                 physicsClientId=client_id)
    return np.array([hit[2] * max_range if hit[0] >= 0 else np.inf for hit in hits])


def plane_height(hub, down, g) -> tuple[float, bool]:
    """Distance from `hub` along `down` to the ground or the platform, when provable.

    hub: (3,) [m]; down: (3,) unit vector; g: a `step_kernels.GEOMETRY` record (the platform's
    centre, axes t1, t2, n and half extents, the top face's centre, the ray's length and the
    margin). Returns (height, known): (inf, True) when the ray provably hits nothing within
    range, (inf, False) when only the ray cast can tell.
    """
    hx, hy, hz = (float(x) for x in hub)
    dx, dy, dz = (float(x) for x in down)
    L, eps = float(g["max_range"]), float(g["margin"])
    c, half = g["center"].tolist(), g["half"].tolist()
    axes = (g["t1"].tolist(), g["t2"].tolist(), g["n"].tolist())
    ox, oy, oz = hx - c[0], hy - c[1], hz - c[2]
    t_in, t_out, misses = 0.0, L, False          # slab test against the grown box
    for e, h_ax in zip(axes, half):
        o_l = ox * e[0] + oy * e[1] + oz * e[2]
        d_l = dx * e[0] + dy * e[1] + dz * e[2]
        lim = h_ax + eps
        if abs(d_l) < 1e-300:
            misses = misses or abs(o_l) > lim
            continue
        ta, tb = sorted(((-lim - o_l) / d_l, (lim - o_l) / d_l))
        t_in, t_out = max(t_in, ta), min(t_out, tb)
    if misses or t_in > t_out:                   # only the ground plane z = 0 remains
        if hz <= eps:
            return math.inf, False
        if dz >= 0.0:
            return math.inf, True
        return _within_range(-hz / dz, L, eps)
    tc, n = g["top_center"].tolist(), axes[2]
    s0 = (hx - tc[0]) * n[0] + (hy - tc[1]) * n[1] + (hz - tc[2]) * n[2]   # above the top face
    dn = dx * n[0] + dy * n[1] + dz * n[2]
    if s0 <= eps or dn >= 0.0:
        return math.inf, False
    t = s0 / -dn
    px, py, pz = hx + t * dx - tc[0], hy + t * dy - tc[1], hz + t * dz - tc[2]
    u = px * axes[0][0] + py * axes[0][1] + pz * axes[0][2]
    w = px * axes[1][0] + py * axes[1][1] + pz * axes[1][2]
    if abs(u) >= half[0] - eps or abs(w) >= half[1] - eps or pz + tc[2] <= eps:
        return math.inf, False                   # near an edge, or the face below ground
    return _within_range(t, L, eps)


def _within_range(t: float, length: float, eps: float) -> tuple[float, bool]:
    """A hit at t along a ray of `length`: (t, True) inside, (inf, True) beyond, unknown near."""
    if t < length - eps:
        return t, True
    if t > length + eps:
        return math.inf, True
    return math.inf, False


def plane_heights(hubs, down, g) -> tuple[np.ndarray, np.ndarray]:
    """`plane_height` for each of the (4, 3) hubs: heights (4,) and whether each is known."""
    res = [plane_height(h, down, g) for h in hubs]
    return np.array([h for h, _ in res]), np.array([k for _, k in res])
