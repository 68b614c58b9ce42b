"""Compiled kernels of the vehicle's 1 ms step (numba nopython mode), twins of readable code.

Each kernel restates, in the same floating-point order, the equations of a plain reference
function; the reference is the one to read (its docstring explains the model), the kernel is
the one the plant runs, and tests/unit/test_step_kernels.py holds them equal on random inputs:

| kernel / helper | reference twin |
|---|---|
| `esc_step` | `esc.Esc.step_reference` (App. E, A24) |
| `induced_velocity`, `aero_wrench` | `aero.induced_velocity`, `aero.RotorAero.wrench` (App. B.2, A12–A14) |
| `ge_ratio` | `ground_effect.thrust_ratio` (A15) |
| `plane_heights` | `ground_effect.plane_heights` (analytic; the ray cast `rotor_heights` is theirs) |
| `body_state` | `plant.body_state_reference` (pose and rates of the geometric origin) |
| `rotor_step` | `plant.VehicleModel.step_reference` (ESC → A15 → aero → one wrench at the CoM) |
| `lugre_bound` | `plant.VehicleModel._apply_lugre_reference` with `lugre.LuGre.step_list` (Eq. 4) |

Parameters and state come as one-element structured arrays (`ESC`, `AERO`, `GEOMETRY`, filled
by the Python objects that own them) and flat float arrays, so a step is two kernel calls.
numba keys its on-disk cache on this file only, so kernels call only helpers defined here.
"""
from __future__ import annotations

import math

import numba
import numpy as np


def kernel(fn):
    """A compiled function cached beside this file; division by zero gives inf/nan as numpy."""
    return numba.njit(cache=True, nogil=True, error_model="numpy")(fn)


def helper(fn):
    """A function called from the kernels of this file (and callable from Python)."""
    return numba.njit(cache=True, nogil=True, error_model="numpy")(fn)


F8, B1, I8 = np.float64, np.bool_, np.int64

ESC = np.dtype([                                # one record: the four ESC + motor channels
    ("r", F8, 4), ("y", F8, 4), ("yd", F8, 4), ("out", F8, 4), ("phase", F8, 4),
    ("acc", F8, 4), ("wmax", F8, 4), ("wmax_rev", F8, 4), ("phi", F8, (4, 6)),
    ("eta", F8), ("pink_sigma", F8), ("harmonic_amp", F8), ("ar_sigma", F8),
    ("slew", B1), ("filt", B1), ("noise", B1), ("ring_i", I8), ("pos", I8), ("draw_i", I8)])

AERO = np.dtype([                               # one record: rotor aerodynamics + A15 + speed map
    ("radius", F8), ("rho", F8), ("area", F8), ("mu_cap", F8), ("vrs_d", F8), ("vrs_sc", F8),
    ("vrs_h", F8), ("eps_omega", F8), ("flap_gain", F8), ("flap_max", F8),
    ("hub_stiffness", F8), ("d_v1", F8, 3), ("d_v2", F8, 3), ("d_w1", F8, 3), ("d_w2", F8, 3),
    ("nr_tol", F8), ("nr_max_iter", I8), ("bemt", B1), ("flapping", B1), ("drag", B1),
    ("gyroscopic", B1), ("bc", F8, (2, 3)),     # (k1, k2, k_prof), forward and reverse
    ("k_b", F8), ("k_b_rev", F8), ("k_tau", F8), ("k_tau_rev", F8),
    ("hubs", F8, (4, 3)), ("spin", F8, 4), ("sj", F8, 4),
    ("v_prev", F8, 4),                          # Newton warm start, nan: none yet
    ("ge_on", B1), ("h_floor_over_r", F8),      # ground effect (A15)
    ("v_ind", F8, 4),                           # the last step's induced velocities (A15)
    ("esc_on", B1), ("omega_max", F8), ("omega_max_rev", F8), ("omega", F8, 4)])

GEOMETRY = np.dtype([                           # one record: the body frame and the planes below it
    ("R_inertial", F8, (3, 3)), ("com_offset", F8, 3), ("hubs", F8, (4, 3)),
    ("top_center", F8, 3), ("t1", F8, 3), ("t2", F8, 3), ("n", F8, 3),
    ("half", F8, 3),                            # the platform box's half extents (x, y, z)
    ("center", F8, 3), ("max_range", F8), ("margin", F8), ("gravity", F8)])



def _layout(fields) -> tuple[dict[str, slice], int]:
    """Named slices of a flat vector from (name, length) pairs, and its length."""
    out, o = {}, 0
    for name, n in fields:
        out[name] = slice(o, o + n)
        o += n
    return out, o


# the state vector `body_state` returns (the names of plant.State)
STATE_FIELDS = (("p", 3), ("R", 9), ("q", 4), ("v", 3), ("w", 3), ("a", 3), ("w_dot", 3),
                ("f_b", 3), ("h", 4), ("h_known", 4), ("com", 3), ("v_xy", 1))
STATE_SLICES, STATE_SIZE = _layout(STATE_FIELDS)
S_P, S_R, S_Q, S_V, S_W, S_A, S_WD, S_F, S_H, S_HK, S_COM, S_VXY = (
    STATE_SLICES[n].start for n, _ in STATE_FIELDS)
# the rotor step's output
ROTOR_FIELDS = (("omega", 4), ("omega_dot", 4), ("thrust", 4), ("v_ind", 4), ("force", 3),
                ("torque", 3))
ROTOR_SLICES, ROTOR_SIZE = _layout(ROTOR_FIELDS)


# -- ESC (App. E) ---------------------------------------------------------------------------
@helper
def _esc_step(u, e, hist, ar, ring, normals, dt, out, out_dot):
    """One ESC step of `esc.Esc.step_reference`: u (4) commanded speeds; out, out_dot (4)."""
    nr = ring.shape[0]
    uu = np.empty(4)
    if nr > 0:                                              # transport delay τ_d
        i = e.ring_i
        for k in range(4):
            uu[k] = ring[i, k]
            ring[i, k] = u[k]
        e.ring_i = (i + 1) % nr
    else:
        for k in range(4):
            uu[k] = u[k]
    for k in range(4):
        uk = uu[k]
        if uk > e.wmax[k]:
            uk = e.wmax[k]
        elif uk < -e.wmax_rev[k]:
            uk = -e.wmax_rev[k]
        rk = e.r[k]
        du = uk - rk
        if e.slew and du != 0.0:                            # Eq. A24
            if rk == 0.0 or (rk > 0.0) == (du > 0.0):
                lim = e.acc[k] * (1.0 - abs(rk) / (e.wmax[k] if du > 0.0 else e.wmax_rev[k]))
                lim = lim if lim > 0.0 else 0.0
            else:
                lim = e.acc[k] * e.eta
            lim *= dt
            if du > lim:
                du = lim
            elif du < -lim:
                du = -lim
        rn = rk + du
        if e.filt:
            yk, ydk = e.y[k], e.yd[k]
            e.y[k] = e.phi[k, 0] * yk + e.phi[k, 1] * ydk + e.phi[k, 4] * rn
            e.yd[k] = e.phi[k, 2] * yk + e.phi[k, 3] * ydk + e.phi[k, 5] * rn
        else:
            e.y[k] = rn
            e.yd[k] = du / dt
        e.r[k] = rn
    if e.noise:
        n = ar.shape[0]
        pos = e.pos
        j0 = e.draw_i
        if j0 + 4 > normals.shape[0]:
            raise IndexError("the ESC's normal draws are used up: Esc.prepare comes before each step")
        x = np.empty(4)
        for k in range(4):                                  # Kasdin AR(p) pink process
            acc = 0.0
            for j in range(n):
                acc += hist[k, pos + j] * ar[j]
            x[k] = normals[j0 + k] - acc
        e.draw_i = j0 + 4
        pos -= 1
        if pos < 0:
            pos += n
        for k in range(4):
            hist[k, pos] = x[k]
            hist[k, pos + n] = x[k]
        e.pos = pos
        two_pi = 2.0 * math.pi
        for k in range(4):
            yk = e.y[k]
            e.phase[k] = np.fmod(e.phase[k] + yk * dt, two_pi)   # exact, as math.fmod
            wm = e.wmax[k] if yk >= 0.0 else e.wmax_rev[k]
            q = yk / wm
            pink = x[k] / e.ar_sigma
            e.out[k] = yk + (1.0 + 3.0 * q * q) * (e.pink_sigma * pink
                                                    + e.harmonic_amp * math.sin(e.phase[k]))
    else:
        for k in range(4):
            e.out[k] = e.y[k]
    for k in range(4):
        out[k] = e.out[k]
        out_dot[k] = e.yd[k]


@kernel
def esc_step(u, esc, hist, ar, ring, normals, dt, out):
    """`esc.Esc.step_reference` compiled: out[0:4] = Ω, out[4:8] = the filter's dΩ/dt."""
    _esc_step(u, esc[0], hist, ar, ring, normals, dt, out[0:4], out[4:8])


# -- rotor aerodynamics (App. B.2) ------------------------------------------------------------
@helper
def _induced_velocity(omega_abs, v_climb, v_edge, k1, k2, a, v_guess):
    """`aero.induced_velocity` compiled (v_guess nan: no guess): (v_ind, thrust, iterations)."""
    vt = omega_abs * a.radius
    if vt < 1e-9:
        return 0.0, 0.0, 0
    vx2 = v_edge * v_edge
    cap2 = a.mu_cap * a.mu_cap * vt * vt
    k1x = k1 * (vt * vt + 1.5 * (vx2 if vx2 < cap2 else cap2))
    k2vt = k2 * vt
    c0 = k1x - k2vt * v_climb
    if c0 == 0.0:
        return 0.0, 0.0, 0
    o = 1.0 if c0 > 0.0 else -1.0
    if o > 0.0:
        lo, hi = 0.0, c0 / k2vt
    else:
        lo, hi = c0 / k2vt, 0.0
    v = o * math.sqrt(abs(c0) * 0.5) if math.isnan(v_guess) else v_guess
    if not lo < v < hi:
        v = 0.5 * (lo + hi)
    vc2 = v_climb * v_climb
    descent = v_climb * o < 0.0 and vc2 > 1e-18
    inv_vc = fade = sc = h2 = 0.0
    if descent:
        inv_vc = 1.0 / abs(v_climb)
        fade = a.vrs_d * vc2 * math.exp(-8.0 * vx2 / vc2)
        sc, h2 = a.vrs_sc, a.vrs_h * a.vrs_h
    tol = a.nr_tol
    it = 0
    for it in range(1, a.nr_max_iter + 1):
        u = v_climb + v
        u2 = vx2 + u * u
        du2 = 2.0 * u
        if descent:
            s = o * v * inv_vc
            z = s - sc
            bump = fade * math.exp(-z * z / h2)
            u2 += bump
            du2 += bump * (-2.0 * z / h2) * o * inv_vc
        big_u = math.sqrt(u2) if u2 > 1e-300 else 1e-150
        f = 2.0 * v * big_u - c0 + k2vt * v
        if f > 0.0:
            hi = v
        else:
            lo = v
        df = 2.0 * big_u + v * du2 / big_u + k2vt
        step = f / df
        if abs(step) < tol:
            v -= step
            break
        v_new = v - step
        if not lo < v_new < hi:
            v_new = 0.5 * (lo + hi)
        v = v_new
        if hi - lo < tol:
            break
    thrust = a.rho * a.area * (c0 - k2vt * v)
    return v, thrust, it


@kernel
def induced_velocity(omega_abs, v_climb, v_edge, k1, k2, aero, v_guess):
    """`aero.induced_velocity` compiled, for tests: (v_ind, thrust, iterations)."""
    return _induced_velocity(omega_abs, v_climb, v_edge, k1, k2, aero[0], v_guess)


@helper
def _aero_wrench(om, od, vx, vy, vz, wx, wy, wz, ge, a, res):
    """`aero.RotorAero.wrench` compiled: res = thrust (4), yaw (4), v_ind (4), force (3),
    torque (3), body frame; ge (4) the A15 factors (ones: none)."""
    fx = fy = 0.0
    tx = ty = tz = 0.0
    r_rot = a.radius
    for i in range(4):
        o = om[i]
        d = 1.0 if o >= 0.0 else -1.0
        oa = abs(o)
        rx, ry, rz = a.hubs[i, 0], a.hubs[i, 1], a.hubs[i, 2]
        hvx = vx + wy * rz - wz * ry
        hvy = vy + wz * rx - wx * rz
        hvz = vz + wx * ry - wy * rx
        v_edge = math.sqrt(hvx * hvx + hvy * hvy)
        if a.bemt:
            j = 0 if d > 0.0 else 1
            v_climb = d * hvz
            v, t, _ = _induced_velocity(oa, v_climb, v_edge, a.bc[j, 0], a.bc[j, 1], a,
                                        a.v_prev[i])
            a.v_prev[i] = v
            q = a.bc[j, 2] * o * o + (v_climb + v) * t / (oa + a.eps_omega)
        else:
            kb = a.k_b if d > 0.0 else a.k_b_rev
            t = kb * o * o
            v = math.sqrt(t / (2.0 * a.rho * a.area))
            q = (a.k_tau if d > 0.0 else a.k_tau_rev) * o * o
        f = d * t
        if f > 0.0:
            f *= ge[i]
        res[i] = f
        res[8 + i] = v
        yaw = -a.spin[i] * d * q
        res[4 + i] = yaw
        tz += yaw
        if a.flapping and v_edge > 1e-9 and oa * r_rot > 0.0:
            kap = a.flap_gain / (oa * r_rot)
            if kap * v_edge > a.flap_max:
                kap = a.flap_max / v_edge
            af_ = abs(f) * kap
            ffx, ffy = -af_ * hvx, -af_ * hvy
            fx += ffx
            fy += ffy
            tz += rx * ffy - ry * ffx
            tx += -rz * ffy
            ty += rz * ffx
            kb_tilt = a.hub_stiffness * (-kap if f >= 0.0 else kap)
            tx += -kb_tilt * hvy
            ty += kb_tilt * hvx
    fz = 0.0
    if a.drag:
        a1, a2 = a.d_v1, a.d_v2
        fx -= (a1[0] + a2[0] * abs(vx)) * vx
        fy -= (a1[1] + a2[1] * abs(vy)) * vy
        fz -= (a1[2] + a2[2] * abs(vz)) * vz
        b1, b2 = a.d_w1, a.d_w2
        tx -= (b1[0] + b2[0] * abs(wx)) * wx
        ty -= (b1[1] + b2[1] * abs(wy)) * wy
        tz -= (b1[2] + b2[2] * abs(wz)) * wz
    if a.gyroscopic:
        sj = a.sj
        h = sj[0] * om[0] + sj[1] * om[1] + sj[2] * om[2] + sj[3] * om[3]
        hd = sj[0] * od[0] + sj[1] * od[1] + sj[2] * od[2] + sj[3] * od[3]
        tx -= wy * h
        ty += wx * h
        tz -= hd
    res[12], res[13], res[14] = fx, fy, fz
    res[15], res[16], res[17] = tx, ty, tz


@kernel
def aero_wrench(omega, omega_dot, v_body, w_body, ge, aero, res):
    """`aero.RotorAero.wrench` compiled, for tests and callers outside the plant: fills res (18)."""
    _aero_wrench(omega, omega_dot, v_body[0], v_body[1], v_body[2], w_body[0], w_body[1],
                 w_body[2], ge, aero[0], res)


# -- ground effect (A15) ------------------------------------------------------------------------
@helper
def _ge_ratio(h, radius, v_ind, v_xy, h_floor_over_r, out):
    """`ground_effect.thrust_ratio` compiled, one horizontal speed for the vehicle."""
    r2 = radius * radius
    h_min = h_floor_over_r * radius
    vxy2 = v_xy * v_xy
    for i in range(4):
        hi = h[i]
        if hi == math.inf:
            out[i] = 1.0
            continue
        hi = hi if hi > h_min else h_min
        vi = v_ind[i]
        den = vi * vi + vxy2
        speed_factor = math.sqrt(vi * vi / den) if den > 0.0 else 1.0
        out[i] = 1.0 + r2 / (16.0 * hi * hi - r2) * speed_factor


@kernel
def ge_ratio(h, radius, v_ind, v_xy, h_floor_over_r, out):
    """`ground_effect.thrust_ratio` compiled (scalar v_xy)."""
    _ge_ratio(h, radius, v_ind, v_xy, h_floor_over_r, out)


@helper
def _dot3(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@helper
def _plane_height(hx, hy, hz, dx, dy, dz, g):
    """`ground_effect.plane_height` compiled: (height, known)."""
    L, eps = g.max_range, g.margin
    tc, n = g.top_center, g.n
    # the platform box in its own frame: does the ray (inflated box) touch it within range?
    ox, oy, oz = hx - g.center[0], hy - g.center[1], hz - g.center[2]
    t_in, t_out = 0.0, L
    misses = False
    for ax in range(3):
        e = g.t1 if ax == 0 else (g.t2 if ax == 1 else n)
        o_l = ox * e[0] + oy * e[1] + oz * e[2]
        d_l = dx * e[0] + dy * e[1] + dz * e[2]
        lim = g.half[ax] + eps
        if abs(d_l) < 1e-300:
            if abs(o_l) > lim:
                misses = True
            continue
        ta, tb = (-lim - o_l) / d_l, (lim - o_l) / d_l
        if ta > tb:
            ta, tb = tb, ta
        if ta > t_in:
            t_in = ta
        if tb < t_out:
            t_out = tb
    if t_in > t_out:
        misses = True
    if misses:                                      # the ground plane z = 0 only
        if hz <= eps:
            return math.inf, False
        if dz >= 0.0:
            return math.inf, True
        t = -hz / dz
        if t < L - eps:
            return t, True
        if t > L + eps:
            return math.inf, True
        return math.inf, False
    # the top face, entered from above inside its rectangle
    s0 = (hx - tc[0]) * n[0] + (hy - tc[1]) * n[1] + (hz - tc[2]) * n[2]
    dn = dx * n[0] + dy * n[1] + dz * n[2]
    if s0 <= eps or dn >= 0.0:
        return math.inf, False
    t = s0 / -dn
    px, py, pz = hx + t * dx - tc[0], hy + t * dy - tc[1], hz + t * dz - tc[2]
    u = px * g.t1[0] + py * g.t1[1] + pz * g.t1[2]
    w = px * g.t2[0] + py * g.t2[1] + pz * g.t2[2]
    if abs(u) >= g.half[0] - eps or abs(w) >= g.half[1] - eps or pz + tc[2] <= eps:
        return math.inf, False
    if t < L - eps:
        return t, True
    if t > L + eps:
        return math.inf, True
    return math.inf, False


@kernel
def plane_heights(hubs, down, geometry, out):
    """`ground_effect.plane_heights` compiled: out[0:4] heights, out[4:8] 1.0 where known."""
    g = geometry[0]
    for i in range(4):
        h, known = _plane_height(hubs[i, 0], hubs[i, 1], hubs[i, 2], down[0], down[1], down[2], g)
        out[i] = h
        out[4 + i] = 1.0 if known else 0.0


# -- the body's state ---------------------------------------------------------------------------
@helper
def _quat_to_matrix(w, x, y, z, R):
    """`landing_contract.linalg.quat_to_matrix` compiled, into R (3, 3)."""
    R[0, 0] = 1 - 2 * (y * y + z * z)
    R[0, 1] = 2 * (x * y - w * z)
    R[0, 2] = 2 * (x * z + w * y)
    R[1, 0] = 2 * (x * y + w * z)
    R[1, 1] = 1 - 2 * (x * x + z * z)
    R[1, 2] = 2 * (y * z - w * x)
    R[2, 0] = 2 * (x * z - w * y)
    R[2, 1] = 2 * (y * z + w * x)
    R[2, 2] = 1 - 2 * (x * x + y * y)


@helper
def _matrix_to_quat(m, q):
    """`landing_contract.linalg.matrix_to_quat` compiled (Shepperd, w ≥ 0), into q (4)."""
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q[0], q[1], q[2], q[3] = (0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s,
                                  (m[1, 0] - m[0, 1]) / s)
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q[0], q[1], q[2], q[3] = ((m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s,
                                  (m[0, 2] + m[2, 0]) / s)
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q[0], q[1], q[2], q[3] = ((m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s,
                                  (m[1, 2] + m[2, 1]) / s)
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q[0], q[1], q[2], q[3] = ((m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s,
                                  (m[1, 2] + m[2, 1]) / s, 0.25 * s)
    if q[0] < 0:
        for k in range(4):
            q[k] = -q[k]


@kernel
def quat_to_matrix(q, R):
    """`landing_contract.linalg.quat_to_matrix` compiled (q = w, x, y, z), for tests."""
    _quat_to_matrix(q[0], q[1], q[2], q[3], R)


@kernel
def body_state(raw, prev, dt, with_heights, geometry, s):  # -> the number of unknown heights
    """`plant.body_state_reference` compiled, into the state vector s (layout STATE_FIELDS).

    raw (13): PyBullet's CoM position, inertial-frame quaternion (x, y, z, w), CoM velocity
    and world angular velocity; prev: the previous state vector (its v, w give a, ω̇), or an
    empty array (a = ω̇ = 0). with_heights: the ground-effect heights against the planes.
    """
    g = geometry[0]
    Ri = np.empty((3, 3))
    _quat_to_matrix(raw[6], raw[3], raw[4], raw[5], Ri)
    R = np.empty((3, 3))
    for i in range(3):                                  # R = R_in R_inertialᵀ
        for j in range(3):
            R[i, j] = Ri[i, 0] * g.R_inertial[j, 0] + Ri[i, 1] * g.R_inertial[j, 1] \
                + Ri[i, 2] * g.R_inertial[j, 2]
            s[S_R + 3 * i + j] = R[i, j]
    c = g.com_offset
    rc = np.empty(3)
    for i in range(3):                                  # the CoM offset in the world
        rc[i] = R[i, 0] * c[0] + R[i, 1] * c[1] + R[i, 2] * c[2]
    wx, wy, wz = raw[10], raw[11], raw[12]
    for i in range(3):
        s[S_P + i] = raw[i] - rc[i]
        s[S_COM + i] = raw[i]
    s[S_V + 0] = raw[7] - (wy * rc[2] - wz * rc[1])    # v_O = v_c − ω × (R p_c)
    s[S_V + 1] = raw[8] - (wz * rc[0] - wx * rc[2])
    s[S_V + 2] = raw[9] - (wx * rc[1] - wy * rc[0])
    for i in range(3):                                  # ω_b = Rᵀ ω
        s[S_W + i] = R[0, i] * wx + R[1, i] * wy + R[2, i] * wz
    _matrix_to_quat(R, s[S_Q:S_Q + 4])
    for i in range(3):
        if prev.shape[0] == 0:
            s[S_A + i] = 0.0
            s[S_WD + i] = 0.0
        else:
            s[S_A + i] = (s[S_V + i] - prev[S_V + i]) / dt
            s[S_WD + i] = (s[S_W + i] - prev[S_W + i]) / dt
    ax, ay, az = s[S_A], s[S_A + 1], s[S_A + 2] + g.gravity
    for i in range(3):                                  # specific force, body: Rᵀ (a + g e3)
        s[S_F + i] = R[0, i] * ax + R[1, i] * ay + R[2, i] * az
    s[S_VXY] = math.sqrt(s[S_V] * s[S_V] + s[S_V + 1] * s[S_V + 1])
    for i in range(4):
        s[S_H + i] = math.inf
        s[S_HK + i] = 1.0
    unknown = 0
    if with_heights:
        dx, dy, dz = -R[0, 2], -R[1, 2], -R[2, 2]
        for i in range(4):
            r = g.hubs[i]
            hx = s[S_P] + R[0, 0] * r[0] + R[0, 1] * r[1] + R[0, 2] * r[2]
            hy = s[S_P + 1] + R[1, 0] * r[0] + R[1, 1] * r[1] + R[1, 2] * r[2]
            hz = s[S_P + 2] + R[2, 0] * r[0] + R[2, 1] * r[1] + R[2, 2] * r[2]
            h, known = _plane_height(hx, hy, hz, dx, dy, dz, g)
            s[S_H + i] = h
            s[S_HK + i] = 1.0 if known else 0.0
            unknown += 0 if known else 1
    return unknown


# -- the rotors' step ---------------------------------------------------------------------------
@kernel
def rotor_step(u, armed, s, esc, hist, ar, ring, normals, aero, dt, res):
    """`plant.VehicleModel.step_reference` compiled, up to the world's solver step.

    u (4): normalised commands; s: the state vector (`body_state`, heights filled in);
    res (22, layout ROTOR_FIELDS): Ω, dΩ/dt, thrust, v_ind, and the whole wrench as one world
    force at the CoM and one world torque about it.
    """
    a = aero[0]
    cmd = np.empty(4)
    for k in range(4):                                  # speed_from_command
        x = u[k] if armed else 0.0
        if x > 1.0:
            x = 1.0
        elif x < -1.0:
            x = -1.0
        cmd[k] = x * a.omega_max if x >= 0.0 else x * a.omega_max_rev
        if not armed:
            cmd[k] = 0.0
    om = res[0:4]
    od = res[4:8]
    if a.esc_on:
        _esc_step(cmd, esc[0], hist, ar, ring, normals, dt, om, od)
    else:
        for k in range(4):
            om[k] = cmd[k]
            od[k] = (cmd[k] - a.omega[k]) / dt
    for k in range(4):
        a.omega[k] = om[k]
    ge = np.ones(4)
    if a.ge_on:
        _ge_ratio(s[S_H:S_H + 4], a.radius, a.v_ind, s[S_VXY], a.h_floor_over_r, ge)
    R = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            R[i, j] = s[S_R + 3 * i + j]
    vw0, vw1, vw2 = s[S_V], s[S_V + 1], s[S_V + 2]
    vb = np.empty(3)
    for i in range(3):                                  # v_body = Rᵀ v
        vb[i] = R[0, i] * vw0 + R[1, i] * vw1 + R[2, i] * vw2
    aero_out = np.empty(18)
    _aero_wrench(om, od, vb[0], vb[1], vb[2], s[S_W], s[S_W + 1], s[S_W + 2], ge, a, aero_out)
    for k in range(4):
        res[8 + k] = aero_out[k]
        res[12 + k] = aero_out[8 + k]
        a.v_ind[k] = aero_out[8 + k]
    # the wrench about the CoM: thrust at the hubs, body force at O, body torque
    fb0, fb1, fb2 = aero_out[12], aero_out[13], aero_out[14]
    fw = np.empty(3)
    tw = np.empty(3)
    for i in range(3):
        fw[i] = R[i, 0] * fb0 + R[i, 1] * fb1 + R[i, 2] * fb2
        tw[i] = R[i, 0] * aero_out[15] + R[i, 1] * aero_out[16] + R[i, 2] * aero_out[17]
    # O − c, the body origin from the CoM
    oc0, oc1, oc2 = s[S_P] - s[S_COM], s[S_P + 1] - s[S_COM + 1], s[S_P + 2] - s[S_COM + 2]
    F0, F1, F2 = fw[0], fw[1], fw[2]
    T0 = tw[0] + (oc1 * fw[2] - oc2 * fw[1])
    T1 = tw[1] + (oc2 * fw[0] - oc0 * fw[2])
    T2 = tw[2] + (oc0 * fw[1] - oc1 * fw[0])
    z0, z1, z2 = R[0, 2], R[1, 2], R[2, 2]
    for i in range(4):
        r = a.hubs[i]
        rx = oc0 + R[0, 0] * r[0] + R[0, 1] * r[1] + R[0, 2] * r[2]    # hub − c
        ry = oc1 + R[1, 0] * r[0] + R[1, 1] * r[1] + R[1, 2] * r[2]
        rz = oc2 + R[2, 0] * r[0] + R[2, 1] * r[1] + R[2, 2] * r[2]
        t = aero_out[i]
        f0, f1, f2 = z0 * t, z1 * t, z2 * t
        F0 += f0
        F1 += f1
        F2 += f2
        T0 += ry * f2 - rz * f1
        T1 += rz * f0 - rx * f2
        T2 += rx * f1 - ry * f0
    res[16], res[17], res[18] = F0, F1, F2
    res[19], res[20], res[21] = T0, T1, T2


# -- LuGre friction bound (Eq. 4) -------------------------------------------------------------
LUGRE = np.dtype([                              # one record: Eq. 4's parameters and the feet
    ("sigma0", F8), ("sigma1", F8), ("sigma2", F8), ("v_s", F8), ("mu_s", F8), ("mu_k", F8),
    ("damping_mass", F8),                       # nan: none (Eq. 4 as is)
    ("legs", F8, (4, 3)), ("t12", F8, (3, 2))])  # feet in the body frame; platform tangents


@helper
def _norm2(x, y):
    return math.sqrt(x * x + y * y)


@helper
def _bristle_step(z, i, lam, vx, vy, L, dt):   # -> the foot's friction (f_x, f_y) [N]
    """`lugre.LuGre.step_list` for foot i: its bristle z[i] advanced exactly over dt."""
    if lam <= 0.0:
        z[i, 0] = 0.0
        z[i, 1] = 0.0
        return 0.0, 0.0
    speed = math.sqrt(vx * vx + vy * vy)
    zx, zy = z[i, 0], z[i, 1]
    x = speed * (1.0 / L.v_s)
    g = L.mu_k + (L.mu_s - L.mu_k) * math.exp(-x * x)
    adt = L.sigma0 * speed / g * dt
    if adt > 1e-12:
        e = math.exp(-adt)
        phi = -math.expm1(-adt) / adt
        zsx, zsy = vx * dt / adt, vy * dt / adt
        nzx, nzy = zsx + (zx - zsx) * e, zsy + (zy - zsy) * e
        mzx, mzy = zsx + (zx - zsx) * phi, zsy + (zy - zsy) * phi
    else:
        nzx, nzy = zx + vx * dt, zy + vy * dt
        mzx, mzy = zx + 0.5 * vx * dt, zy + 0.5 * vy * dt
    z[i, 0] = nzx
    z[i, 1] = nzy
    dx = L.sigma1 * (nzx - zx) / dt + L.sigma2 * vx
    dy = L.sigma1 * (nzy - zy) / dt + L.sigma2 * vy
    if not math.isnan(L.damping_mass):
        dmag = lam * math.sqrt(dx * dx + dy * dy)
        cap = L.damping_mass * speed / dt
        if dmag > cap:
            k = cap / dmag
            dx, dy = dx * k, dy * k
    return -lam * (L.sigma0 * mzx + dx), -lam * (L.sigma0 * mzy + dy)


@kernel
def lugre_bound(s, f_n, z, lugre, dt):      # -> μ, the friction bound of the next solve
    """`plant.VehicleModel._apply_lugre_reference` compiled: each foot's slip in the platform's
    tangent basis, its bristle z[i] advanced (Eq. 4), and the load-weighted coefficient.

    s: the state vector (STATE_FIELDS); f_n (4): λ_n,i of the last solve [N]; z (4, 2): the
    bristles, updated in place.
    """
    L = lugre[0]
    R = s[S_R:S_R + 9]
    wx, wy, wz = s[S_W], s[S_W + 1], s[S_W + 2]
    ox = R[0] * wx + R[1] * wy + R[2] * wz              # ω in the world frame
    oy = R[3] * wx + R[4] * wy + R[5] * wz
    oz = R[6] * wx + R[7] * wy + R[8] * wz
    vx, vy, vz = s[S_V], s[S_V + 1], s[S_V + 2]
    t = L.t12
    load = 0.0
    ft = 0.0
    speed = 0.0
    fresh = 0.0                                         # the fastest foot, loaded or not
    loaded = False
    for i in range(4):
        lx, ly, lz = L.legs[i, 0], L.legs[i, 1], L.legs[i, 2]
        rx = R[0] * lx + R[1] * ly + R[2] * lz          # foot − p = R l_i
        ry = R[3] * lx + R[4] * ly + R[5] * lz
        rz = R[6] * lx + R[7] * ly + R[8] * lz
        cx = vx + (oy * rz - oz * ry)                   # v + ω × (foot − p)
        cy = vy + (oz * rx - ox * rz)
        cz = vz + (ox * ry - oy * rx)
        v1 = cx * t[0, 0] + cy * t[1, 0] + cz * t[2, 0]
        v2 = cx * t[0, 1] + cy * t[1, 1] + cz * t[2, 1]
        fx, fy = _bristle_step(z, i, f_n[i], v1, v2, L, dt)
        sp = _norm2(v1, v2)
        fresh = max(fresh, sp)
        if f_n[i] > 0.0:
            loaded = True
            load += f_n[i]
            ft += _norm2(fx, fy)
            speed = max(speed, sp)
    if loaded:
        return min(ft / load, L.mu_s + L.sigma2 * speed)
    return min(L.mu_s + L.sigma2 * fresh, (L.sigma1 + L.sigma2) * fresh)
