"""Dynamic control allocation (§2.3.4, App. B.3): U = [u1, τx, τy, τz] -> signed rotor thrusts F.

Three stages, cheapest first (§2.3.4):

1. analytic inverse F = β_act⁻¹(s) U (closed form for the "+" frame, ~4 µs per call);
2. if that violates the bidirectional limits f_min <= F_i <= f_max, the *active-sign bounding
   step*: rotors beyond a limit are pinned at the limit they crossed (the active bound's sign),
   the others re-solved by weighted least squares, repeated until feasible; the result is accepted
   only if it satisfies the KKT conditions of the bounded problem below, i.e. only if it *is* the
   optimum;
3. otherwise OSQP on  min_F ‖β_act(s) F - U‖²_W  s.t.  f_min <= F <= f_max, one solver per sign
   pattern s, set up once and only given new q and bounds per call; its active set is then
   polished exactly (OSQP's own polishing prints to stdout from C in osqp 1.x, so it is off).

`Allocator._allocate` and its helpers are the readable stages; on the 1 kHz path
(`allocate_lists`) stages 1-2 run in the kernel `_allocate_cycle`, the same operations, and
where it would need stage 3 `_allocate` does the whole allocation.

Snap phase (§2.3.4, Alg. 1 line 40): `fixed` holds a thrust for each grounded rotor held at reverse
idle and NaN for the free ones; held rotors leave the solve (their wrench is moved to the right-hand
side) and come back with exactly the value given.

Reading of the yaw row ("replacing the baseline yaw parameters with s = sgn(Ω_rotor)"). A rotor of
nominal spin direction s_nom,i (App. B.2, `Airframe.spin`) run in reverse turns the other way, so
its drag torque flips sign -- and so does its thrust. Per unit of *signed* thrust F_i (Eq. 2) the
reaction torque is therefore -s_nom,i c_i F_i in both directions, with only the ratio depending on
the direction: c_i = k_τ/k_b forward, k_τ,rev/k_b,rev reverse (1.94e-2 vs 3.06e-2 m). The sign
vector s = sgn(Ω_rotor) thus selects the torque ratio of each column; it does not flip the column
again (doing so -- the first minimal version, -c s s_nom -- would model a reversed rotor's yaw
torque with the wrong sign). Because the right ratio depends on the sign of the F being solved for,
the default `signs="consistent"` treats the given s as a prediction and returns the unique
self-consistent pattern (the map F -> U is piecewise linear and coherently oriented, so the
solution exists and is unique); `signs="measured"` uses s exactly as given. When the limits bind,
the bounded problem is solved for a fixed pattern, re-solved once with the signs it produced, and
a rotor that still flips (its optimum sits on the kink at F = 0) is confined to the half of its
range matching the pattern (`Allocation.bounds` then shows 0 there), so the reported residual is
the wrench error the nominal model actually predicts.

Weighted norm: W = diag(w_k / n_k²) with n = (1 N, l, l, c_τ) turning each row into "Newtons of
rotor thrust"; default w = (1, 1, 1, 0.1): yaw is given up first. Not given by the paper.
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field

import numpy as np
import osqp
import scipy.sparse as sp

from landing_contract.airframe import Airframe

from .jit import MAT, VEC, helper, kernel, types

__all__ = ["Allocation", "Allocator", "beta_act", "allocate", "allocator_for",
           "wrench_from_thrust", "yaw_coefficients"]

_SIGN_TOL = 1e-9      # |F| below this counts as "either sign" [N]
_KKT_TOL = 1e-9       # gradient tolerance of the optimality check [N, weighted]
_BOUND_TOL = 1e-9     # rounding allowance of the analytic inverse at a limit [N]
_ACTIVE_TOL = 1e-4    # OSQP iterate this close to a bound is taken as on it [N]


@dataclass
class Allocation:
    thrust: np.ndarray              # signed rotor thrusts F_i [N] (Eq. 2: negative is reverse)
    used_qp: bool = False           # whether the OSQP fallback produced it
    saturated: bool = False         # whether [f_min, f_max] was binding for a free rotor
    residual: np.ndarray = field(default_factory=lambda: np.zeros(4))  # β_act(s) F - U
    signs: tuple[int, int, int, int] = (1, 1, 1, 1)    # s used in the yaw row (+1 fwd, -1 rev)
    method: str = "inverse"         # "inverse" (unconstrained, LS if held) | "bounded" | "qp"
    bounds: np.ndarray | None = None  # (2, 4) lower/upper bounds of the final solve (held rotors:
                                      # their value; sign-confined rotors: 0); None = [f_min, f_max]


def yaw_coefficients(spin_sign, af: Airframe) -> np.ndarray:
    """Yaw row of β_act(s): -s_nom,i (k_τ/k_b if s_i >= 0 else k_τ,rev/k_b,rev) (App. B.3)."""
    s = np.asarray(spin_sign, dtype=float)
    c = np.where(s >= 0.0, af.k_tau / af.k_b, af.k_tau_rev / af.k_b_rev)
    return -np.asarray(af.spin, dtype=float) * c


def beta_act(spin_sign, af: Airframe) -> np.ndarray:
    """β_act(s): bottom four rows of β_nom (Eq. A17), yaw row built from s = sgn(Ω_rotor)."""
    l = af.arm
    return np.array([
        [1.0, 1.0, 1.0, 1.0],
        [0.0, -l, 0.0, l],
        [-l, 0.0, l, 0.0],
        yaw_coefficients(spin_sign, af),
    ])


def wrench_from_thrust(F, af: Airframe) -> np.ndarray:
    """The nominal wrench U = β_act(sgn F) F that signed thrusts F produce (Eq. A17, Eq. 2)."""
    F = np.asarray(F, dtype=float)
    return beta_act(np.where(F >= 0.0, 1.0, -1.0), af) @ F


class Allocator:
    """β_act inverse, active-sign bounding and a cached OSQP fallback for one airframe (§2.3.4)."""

    def __init__(self, af: Airframe, weights=(1.0, 1.0, 1.0, 0.1), signs: str = "consistent",
                 analytic_bounding: bool = True, osqp_eps: float = 1e-7):
        if signs not in ("consistent", "measured"):
            raise ValueError(f"signs must be 'consistent' or 'measured', not {signs!r}")
        if af.f_min >= 0.0 or af.f_max <= 0.0:
            raise ValueError(f"need f_min < 0 < f_max (got {af.f_min}, {af.f_max})")
        self.af = af
        self.consistent = signs == "consistent"
        self.analytic_bounding = bool(analytic_bounding)
        self.l = af.arm
        self.f_min, self.f_max = float(af.f_min), float(af.f_max)
        c_fwd, c_rev = af.k_tau / af.k_b, af.k_tau_rev / af.k_b_rev
        self._kf = [-float(si) * c_fwd for si in af.spin]     # yaw coefficient, forward
        self._kr = [-float(si) * c_rev for si in af.spin]     # yaw coefficient, reverse
        n = np.array([1.0, self.l, self.l, c_fwd])
        self.w = np.asarray(weights, dtype=float) / n ** 2     # W = diag(w / n²)
        self._eps = float(osqp_eps)
        self._solvers: dict[tuple[bool, ...], osqp.OSQP] = {}
        self._patterns: dict[tuple[bool, ...], tuple] = {}
        self.qp_calls = 0
        # the kernel's reads: per sign pattern (bit i: rotor i forward) B, G = BᵀWB, BᵀW
        # (`_pattern`'s numbers), and (l, f_min, f_max, consistent, analytic_bounding, kf, kr)
        pats = [self._pattern([1 if k >> i & 1 else -1 for i in range(4)]) for k in range(16)]
        self._kB, self._kG, self._kBtW = (np.ascontiguousarray(np.array([p[j] for p in pats]).reshape(64, 4))
                                          for j in range(3))
        self._kprm = np.array([self.l, self.f_min, self.f_max, float(self.consistent),
                               float(self.analytic_bounding), *self._kf, *self._kr])
        self._kin = np.zeros(_K_N_IN)
        self._kout = np.zeros(4)

    # -- analytic inverse ------------------------------------------------------------------
    def _solve_pattern(self, T, tx, ty, tz, s):
        """Closed-form β_act(s)⁻¹ U for the "+" frame (Eq. A17 rows 3-6)."""
        kf, kr = self._kf, self._kr
        k1 = kf[0] if s[0] > 0 else kr[0]
        k2 = kf[1] if s[1] > 0 else kr[1]
        k3 = kf[2] if s[2] > 0 else kr[2]
        k4 = kf[3] if s[3] > 0 else kr[3]
        p = 0.5 * ty / self.l                  # F3 - F1 = τy / l
        q = 0.5 * tx / self.l                  # F4 - F2 = τx / l
        a = (tz - p * (k3 - k1) - 0.5 * T * (k2 + k4) - q * (k4 - k2)) / (k1 + k3 - k2 - k4)
        b = 0.5 * T - a                        # F1 + F3 = 2a, F2 + F4 = 2b, 2a + 2b = u1
        return [a - p, b - q, a + p, b + q]

    @staticmethod
    def _consistent(F, s) -> bool:
        F0, F1, F2, F3 = F
        s0, s1, s2, s3 = s
        return not ((s0 > 0 and F0 < -_SIGN_TOL) or (s0 < 0 and F0 > _SIGN_TOL)
                    or (s1 > 0 and F1 < -_SIGN_TOL) or (s1 < 0 and F1 > _SIGN_TOL)
                    or (s2 > 0 and F2 < -_SIGN_TOL) or (s2 < 0 and F2 > _SIGN_TOL)
                    or (s3 > 0 and F3 < -_SIGN_TOL) or (s3 < 0 and F3 > _SIGN_TOL))

    def _inverse(self, T, tx, ty, tz, s):
        """β_act(s)⁻¹ U; in consistent mode the unique s with sgn(F) = s (1-D piecewise search)."""
        F = self._solve_pattern(T, tx, ty, tz, s)
        if not self.consistent or self._consistent(F, s):
            return F, s
        # With a + b = u1/2 fixed, F1 = a - p, F3 = a + p, F2 = b - q, F4 = b + q and the yaw torque
        # is strictly monotone in a; its kinks are where one F_i crosses 0. One of the <= 5 segments
        # between them holds the root: try the sign pattern of each.
        p, q, h = 0.5 * ty / self.l, 0.5 * tx / self.l, 0.5 * T
        bps = sorted((p, -p, h - q, h + q))
        reps = [bps[0] - 1.0] + [0.5 * (bps[i] + bps[i + 1]) for i in range(3)] + [bps[3] + 1.0]
        for a in reps:
            st = [1 if a - p >= 0.0 else -1, 1 if h - a - q >= 0.0 else -1,
                  1 if a + p >= 0.0 else -1, 1 if h - a + q >= 0.0 else -1]
            Ft = self._solve_pattern(T, tx, ty, tz, st)
            if self._consistent(Ft, st):
                return Ft, st
        return F, s                            # non-alternating spin layouts: keep the prediction

    # -- bounded problem (pure Python on 4x4: numpy's per-call overhead dominates at this size) --
    def beta(self, s) -> np.ndarray:
        """β_act(s) as an array (Eq. A17 rows 3-6, yaw row from s)."""
        return np.array(self._pattern(s)[0])

    def _pattern(self, s):
        """(B, G = BᵀWB, BᵀW) for sign pattern s, as nested lists, cached per pattern."""
        key = (s[0] > 0, s[1] > 0, s[2] > 0, s[3] > 0)
        hit = self._patterns.get(key)
        if hit is None:
            B = np.array([[1.0, 1.0, 1.0, 1.0], [0.0, -self.l, 0.0, self.l],
                          [-self.l, 0.0, self.l, 0.0],
                          [self._kf[i] if key[i] else self._kr[i] for i in range(4)]])
            BtW = B.T * self.w
            hit = (B.tolist(), (BtW @ B).tolist(), BtW.tolist())
            self._patterns[key] = hit
        return hit

    @staticmethod
    def _spd_solve(N, g):
        """Gaussian elimination for a small symmetric positive-definite system (no pivoting),
        n <= 4 rotors: unrolled per size (`_spd1` .. `_spd4`), the 1 kHz path's bounded step."""
        return _SPD_SOLVE[len(g)](N, g)

    def _pin_and_solve(self, G, c, F, free, state, lo, hi, allow_pin: bool = True):
        """Weighted LS on the free, unpinned rotors (normal equations G_aa F_a = c_a - G_ab F_b);
        rotors crossing a limit are pinned at it (the active-sign step) and the rest re-solved.

        state[i]: 0 free, +1 pinned at hi[i], -1 pinned at lo[i] (updated in place). Returns ok."""
        for _ in range(5):
            act = [i for i in range(4) if free[i] and state[i] == 0]
            if act:
                others = [m for m in range(4) if m not in act]
                rhs = []
                for j in act:
                    acc = c[j]
                    Gj = G[j]
                    for m in others:
                        acc -= Gj[m] * F[m]
                    rhs.append(acc)
                x = self._spd_solve([[G[j][k] for k in act] for j in act], rhs)
                for j, xj in zip(act, x):
                    F[j] = xj
            crossed = False
            for j in act:
                if F[j] > hi[j]:
                    F[j], state[j], crossed = hi[j], 1, True
                elif F[j] < lo[j]:
                    F[j], state[j], crossed = lo[j], -1, True
            if not crossed:
                return True
            if not allow_pin:
                return False
        return False

    @staticmethod
    def _kkt_ok(G, c, F, state) -> bool:
        """KKT of min ½FᵀGF - cᵀF on the box: ∇ <= 0 where pinned high, >= 0 where pinned low."""
        for i in range(4):
            if state[i]:
                g = G[i][0] * F[0] + G[i][1] * F[1] + G[i][2] * F[2] + G[i][3] * F[3] - c[i]
                if (state[i] > 0 and g > _KKT_TOL) or (state[i] < 0 and g < -_KKT_TOL):
                    return False
        return True

    def _qp(self, G, c, s, free, lo, hi):
        """OSQP fallback: min ‖BF - U‖²_W over the box, one cached solver per sign pattern."""
        key = (s[0] > 0, s[1] > 0, s[2] > 0, s[3] > 0)
        q = -np.array(c)
        l, u = np.array(lo), np.array(hi)
        solver = self._solvers.get(key)
        if solver is None:
            solver = osqp.OSQP()
            solver.setup(sp.triu(sp.csc_matrix(np.array(G)), format="csc"), q,
                         sp.identity(4, format="csc"), l, u, verbose=False, polishing=False,
                         eps_abs=self._eps, eps_rel=self._eps, max_iter=4000, warm_starting=True)
            self._solvers[key] = solver
        else:
            solver.update(q=q, l=l, u=u)
        self.qp_calls += 1
        x = solver.solve(raise_error=False).x
        if x is None or not np.all(np.isfinite(x)):
            x = np.zeros(4)
        x = np.minimum(np.maximum(x, l), u).tolist()
        # Exact polish on OSQP's active set; the KKT check decides whether it is the optimum.
        state = [0] * 4
        for i in range(4):
            if free[i]:
                if x[i] >= hi[i] - _ACTIVE_TOL:
                    state[i] = 1
                elif x[i] <= lo[i] + _ACTIVE_TOL:
                    state[i] = -1
        Fp = [hi[i] if state[i] > 0 else lo[i] if state[i] < 0 else x[i] for i in range(4)]
        if self._pin_and_solve(G, c, Fp, free, state, lo, hi) and self._kkt_ok(G, c, Fp, state):
            return Fp, state
        state = [0 if not free[i] else 1 if x[i] >= hi[i] else -1 if x[i] <= lo[i] else 0
                 for i in range(4)]
        return x, state

    def _bounded(self, Uv, s, free, lo, hi):
        """Stages 2-3 for sign pattern s, per-rotor bounds; returns (F, used_qp, method, state)."""
        B, G, BtW = self._pattern(s)
        c = [BtW[i][0] * Uv[0] + BtW[i][1] * Uv[1] + BtW[i][2] * Uv[2] + BtW[i][3] * Uv[3]
             for i in range(4)]
        F = [lo[i] if not free[i] else 0.0 for i in range(4)]
        state = [0] * 4
        if (self._pin_and_solve(G, c, F, free, state, lo, hi, self.analytic_bounding)
                and self._kkt_ok(G, c, F, state)):
            return F, False, ("bounded" if any(state) else "inverse"), state
        F, state = self._qp(G, c, s, free, lo, hi)
        return F, True, "qp", state

    # -- public ------------------------------------------------------------------------------
    def allocate(self, U, spin_sign, fixed: np.ndarray | None = None,
                 f_low=None, f_high=None) -> Allocation:
        """F from U = [u1, τx, τy, τz] (Eq. 15-16), s = sgn(Ω_rotor) (None: all forward) and an
        optional `fixed` (4,) of held thrusts, NaN for free rotors (snap-phase bypass, §2.3.4).
        `f_low` replaces f_min as the lower bound of the free rotors (e.g. a forward idle thrust
        in flight); None keeps the bidirectional range [f_min, f_max]. With `f_high` too, both
        are per-rotor sequences (e.g. a rotor confined to one spin direction, its s the sign
        of its range)."""
        F, used_qp, sat, s, method, lo, hi, Uv = self._allocate(U, spin_sign, fixed, f_low,
                                                                f_high)
        if Uv is None:
            return Allocation(np.array(F), False, False, np.zeros(4), tuple(s), "inverse")
        B = self._pattern(s)[0]
        res = [B[r][0] * F[0] + B[r][1] * F[1] + B[r][2] * F[2] + B[r][3] * F[3] - Uv[r]
               for r in range(4)]
        return Allocation(np.array(F), used_qp, sat, np.array(res), tuple(s), method,
                          np.array([lo, hi]))

    def allocate_lists(self, U, spin_sign, fixed=None, f_low=None, f_high=None
                       ) -> tuple[list[float], bool, bool]:
        """`allocate` for the 1 kHz path: (F as a list, used_qp, saturated), nothing else built.
        `f_low` (and `f_high`) may also be per-rotor sequences of four bounds, each within
        [f_min, f_max]. Stages 1-2 run in the kernel `_allocate_cycle` (the same operations as
        `_allocate`, its readable version); where it needs OSQP, `_allocate` does it all."""
        inp = self._kin
        if f_high is not None:
            kind, lo4, hi4 = 2.0, f_low, f_high
        elif f_low is not None:
            kind, lo4, hi4 = 1.0, (f_low,) * 4, _NAN4
        else:
            kind, lo4, hi4 = 0.0, _NAN4, _NAN4
        _K_IN.pack_into(inp, 0, *U, *((1, 1, 1, 1) if spin_sign is None else spin_sign),
                        *(_NAN4 if fixed is None else fixed), *lo4, *hi4, kind)
        st = _allocate_cycle(inp, self._kprm, self._kB, self._kG, self._kBtW, self._kout)
        if st >= 0:                                     # inverse or bounded stage: done
            return self._kout.tolist(), False, st == 1
        F, used_qp, sat, _, _, _, _, _ = self._allocate(U, spin_sign, fixed, f_low, f_high)
        return F, used_qp, sat

    def inverse(self, U, spin_sign=None) -> list[float]:
        """The analytic stage alone, unbounded: F = β_act⁻¹(s) U with the self-consistent s."""
        s = [1, 1, 1, 1] if spin_sign is None else [1 if v >= 0 else -1 for v in spin_sign]
        return self._inverse(float(U[0]), float(U[1]), float(U[2]), float(U[3]), s)[0]

    def _allocate(self, U, spin_sign, fixed, f_low, f_high=None):
        """The allocation; returns (F, used_qp, saturated, s, method, lo, hi, U), U None when the
        analytic inverse was within the limits."""
        T, tx, ty, tz = float(U[0]), float(U[1]), float(U[2]), float(U[3])
        if not (math.isfinite(T) and math.isfinite(tx) and math.isfinite(ty) and math.isfinite(tz)):
            T, tx, ty, tz = [v if math.isfinite(v) else 0.0 for v in (T, tx, ty, tz)]
        if spin_sign is None:
            s = [1, 1, 1, 1]
        else:
            s = [1 if spin_sign[0] >= 0 else -1, 1 if spin_sign[1] >= 0 else -1,
                 1 if spin_sign[2] >= 0 else -1, 1 if spin_sign[3] >= 0 else -1]
        f_min, f_max = self.f_min, self.f_max
        if f_high is not None:                              # per-rotor bounds
            lo = [min(max(float(v), f_min), f_max) for v in f_low]
            hi = [min(max(float(v), lo[i]), f_max) for i, v in enumerate(f_high)]
        else:
            if f_low is not None:
                f_min = min(max(float(f_low), self.f_min), f_max)
            lo = [f_min, f_min, f_min, f_min]
            hi = [f_max, f_max, f_max, f_max]
        free = [True, True, True, True]
        if fixed is not None:
            for i in range(4):
                v = float(fixed[i])
                if not math.isnan(v):
                    free[i], lo[i], hi[i] = False, v, v      # held: removed from the solve
                    if self.consistent:
                        s[i] = 1 if v >= 0.0 else -1
        if (fixed is None or all(free)) and f_high is None:
            F, s = self._inverse(T, tx, ty, tz, s)
            F0, F1, F2, F3 = F
            a, b = f_min - _BOUND_TOL, f_max + _BOUND_TOL
            if a <= F0 <= b and a <= F1 <= b and a <= F2 <= b and a <= F3 <= b:
                # min(max(F_i, f_min), f_max)
                F0 = f_min if F0 < f_min else (f_max if F0 > f_max else F0)
                F1 = f_min if F1 < f_min else (f_max if F1 > f_max else F1)
                F2 = f_min if F2 < f_min else (f_max if F2 > f_max else F2)
                F3 = f_min if F3 < f_min else (f_max if F3 > f_max else F3)
                return [F0, F1, F2, F3], False, False, s, "inverse", lo, hi, None
        Uv = (T, tx, ty, tz)
        F, used_qp, method, state = self._bounded(Uv, s, free, lo, hi)
        if self.consistent:
            # The yaw ratio depends on the sign of the F solved for. Re-solve once with the signs
            # found; if a rotor still flips (its optimum sits on the kink at F = 0), confine it to
            # the half of its range that matches the pattern, which makes the model exact.
            for attempt in range(2):
                bad = [i for i in range(4) if free[i] and abs(F[i]) > _SIGN_TOL
                       and (F[i] > 0.0) != (s[i] > 0)]
                if not bad:
                    break
                if attempt == 0:
                    s = [(1 if F[i] > 0.0 else -1) if i in bad else s[i] for i in range(4)]
                else:
                    for i in bad:
                        if s[i] > 0:
                            lo[i] = 0.0
                        else:
                            hi[i] = 0.0
                F, qp2, method, state = self._bounded(Uv, s, free, lo, hi)
                used_qp = used_qp or qp2
        for i in range(4):
            if not free[i]:
                F[i] = lo[i]                   # held rotors come back exactly
        sat = any(free[i] and ((state[i] > 0 and hi[i] == f_max)
                               or (state[i] < 0 and lo[i] == f_min)) for i in range(4))
        return F, used_qp, sat, s, method, lo, hi, Uv


def _spd1(N, g):
    return [g[0] / N[0][0]]


def _spd2(N, g):
    """Row elimination, then back substitution (the eliminated sub-diagonal entries, never read
    again, are not updated); `_spd3`, `_spd4` are the same for 3 and 4 unknowns."""
    (a00, a01), (a10, a11) = N
    g0, g1 = g
    f = a10 / a00
    if f != 0.0:
        a11 -= f * a01
        g1 -= f * g0
    x1 = g1 / a11
    return [(g0 - a01 * x1) / a00, x1]


def _spd3(N, g):
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = N
    g0, g1, g2 = g
    f = a10 / a00
    if f != 0.0:
        a11 -= f * a01
        a12 -= f * a02
        g1 -= f * g0
    f = a20 / a00
    if f != 0.0:
        a21 -= f * a01
        a22 -= f * a02
        g2 -= f * g0
    f = a21 / a11
    if f != 0.0:
        a22 -= f * a12
        g2 -= f * g1
    x2 = g2 / a22
    x1 = (g1 - a12 * x2) / a11
    return [(g0 - a01 * x1 - a02 * x2) / a00, x1, x2]


def _spd4(N, g):
    (a00, a01, a02, a03), (a10, a11, a12, a13), (a20, a21, a22, a23), (a30, a31, a32, a33) = N
    g0, g1, g2, g3 = g
    f = a10 / a00
    if f != 0.0:
        a11 -= f * a01
        a12 -= f * a02
        a13 -= f * a03
        g1 -= f * g0
    f = a20 / a00
    if f != 0.0:
        a21 -= f * a01
        a22 -= f * a02
        a23 -= f * a03
        g2 -= f * g0
    f = a30 / a00
    if f != 0.0:
        a31 -= f * a01
        a32 -= f * a02
        a33 -= f * a03
        g3 -= f * g0
    f = a21 / a11
    if f != 0.0:
        a22 -= f * a12
        a23 -= f * a13
        g2 -= f * g1
    f = a31 / a11
    if f != 0.0:
        a32 -= f * a12
        a33 -= f * a13
        g3 -= f * g1
    f = a32 / a22
    if f != 0.0:
        a33 -= f * a23
        g3 -= f * g2
    x3 = g3 / a33
    x2 = (g2 - a23 * x3) / a22
    x1 = (g1 - a12 * x2 - a13 * x3) / a11
    return [(g0 - a01 * x1 - a02 * x2 - a03 * x3) / a00, x1, x2, x3]


_SPD_SOLVE = (lambda N, g: [], _spd1, _spd2, _spd3, _spd4)

_CACHE: dict[int, Allocator] = {}


def allocator_for(af: Airframe) -> Allocator:
    """The cached `Allocator(af)` of `allocate` (one per airframe object)."""
    a = _CACHE.get(id(af))
    if a is None or a.af is not af:
        if len(_CACHE) > 16:
            _CACHE.clear()
        a = _CACHE[id(af)] = Allocator(af)
    return a


def allocate(U: np.ndarray, spin_sign: np.ndarray, af: Airframe,
             fixed: np.ndarray | None = None) -> Allocation:
    """Module wrapper around a cached `Allocator(af)` (one per airframe object)."""
    return allocator_for(af).allocate(U, spin_sign, fixed)


# -- the compiled stages 1-2 -------------------------------------------------------------------
# `inp` of `_allocate_cycle`: U (4), the predicted signs (4), held thrusts (4, NaN free), lower
# and upper bounds (4 each, NaN: none), their kind (0: [f_min, f_max], 1: a scalar f_low,
# 2: per-rotor bounds)
(_K_U, _K_S, _K_FIXED, _K_LO, _K_HI, _K_KIND, _K_N_IN) = (0, 4, 8, 12, 16, 20, 21)
_NAN4 = (math.nan,) * 4
_K_IN = struct.Struct(f"<{_K_N_IN}d")


@helper
def _k_solve(T, tx, ty, tz, s, prm, F):
    """`Allocator._solve_pattern` into F."""
    l = prm[0]
    k1 = prm[5] if s[0] > 0 else prm[9]
    k2 = prm[6] if s[1] > 0 else prm[10]
    k3 = prm[7] if s[2] > 0 else prm[11]
    k4 = prm[8] if s[3] > 0 else prm[12]
    p = 0.5 * ty / l
    q = 0.5 * tx / l
    a = (tz - p * (k3 - k1) - 0.5 * T * (k2 + k4) - q * (k4 - k2)) / (k1 + k3 - k2 - k4)
    b = 0.5 * T - a
    F[0], F[1], F[2], F[3] = a - p, b - q, a + p, b + q


@helper
def _k_consistent(F, s) -> bool:
    """`Allocator._consistent`."""
    for i in range(4):
        if (s[i] > 0 and F[i] < -_SIGN_TOL) or (s[i] < 0 and F[i] > _SIGN_TOL):
            return False
    return True


@helper
def _k_inverse(T, tx, ty, tz, s, prm, F):
    """`Allocator._inverse`: F and s (in place) of the self-consistent sign pattern."""
    _k_solve(T, tx, ty, tz, s, prm, F)
    if prm[3] < 0.5 or _k_consistent(F, s):
        return
    l = prm[0]
    p, q, h = 0.5 * ty / l, 0.5 * tx / l, 0.5 * T
    b0, b1, b2, b3 = p, -p, h - q, h + q                 # sorted(...): a sorting network
    if b1 < b0:
        b0, b1 = b1, b0
    if b3 < b2:
        b2, b3 = b3, b2
    if b2 < b0:
        b0, b2 = b2, b0
    if b3 < b1:
        b1, b3 = b3, b1
    if b2 < b1:
        b1, b2 = b2, b1
    Ft = np.empty(4)
    stt = np.empty(4)
    for k in range(5):
        if k == 0:
            a = b0 - 1.0
        elif k == 1:
            a = 0.5 * (b0 + b1)
        elif k == 2:
            a = 0.5 * (b1 + b2)
        elif k == 3:
            a = 0.5 * (b2 + b3)
        else:
            a = b3 + 1.0
        stt[0] = 1.0 if a - p >= 0.0 else -1.0
        stt[1] = 1.0 if h - a - q >= 0.0 else -1.0
        stt[2] = 1.0 if a + p >= 0.0 else -1.0
        stt[3] = 1.0 if h - a + q >= 0.0 else -1.0
        _k_solve(T, tx, ty, tz, stt, prm, Ft)
        if _k_consistent(Ft, stt):
            for i in range(4):
                F[i], s[i] = Ft[i], stt[i]
            return
    _k_solve(T, tx, ty, tz, s, prm, F)          # non-alternating layouts: keep the prediction


@helper
def _k_spd(N, g, n, x):
    """`_spd1` .. `_spd4`: elimination without pivoting, then back substitution, on the
    leading n x n of N and n of g (both overwritten), into x."""
    for j in range(n):
        for r in range(j + 1, n):
            f = N[r, j] / N[j, j]
            if f != 0.0:
                for k in range(j + 1, n):
                    N[r, k] -= f * N[j, k]
                g[r] -= f * g[j]
    for i in range(n - 1, -1, -1):
        acc = g[i]
        for k in range(i + 1, n):
            acc -= N[i, k] * x[k]
        x[i] = acc / N[i, i]


@helper
def _k_pin_and_solve(G, c, F, free, state, lo, hi, allow_pin) -> bool:
    """`Allocator._pin_and_solve` (G the pattern's 4 rows)."""
    act = np.empty(4, dtype=np.int64)
    N = np.empty((4, 4))
    rhs = np.empty(4)
    x = np.empty(4)
    for _ in range(5):
        na = 0
        for i in range(4):
            if free[i] and state[i] == 0:
                act[na] = i
                na += 1
        if na > 0:
            for a in range(na):
                j = act[a]
                acc = c[j]
                for m in range(4):
                    inact = True
                    for b in range(na):
                        if act[b] == m:
                            inact = False
                    if inact:
                        acc -= G[j, m] * F[m]
                rhs[a] = acc
                for b in range(na):
                    N[a, b] = G[j, act[b]]
            _k_spd(N, rhs, na, x)
            for a in range(na):
                F[act[a]] = x[a]
        crossed = False
        for a in range(na):
            j = act[a]
            if F[j] > hi[j]:
                F[j], state[j], crossed = hi[j], 1, True
            elif F[j] < lo[j]:
                F[j], state[j], crossed = lo[j], -1, True
        if not crossed:
            return True
        if not allow_pin:
            return False
    return False


@helper
def _k_kkt_ok(G, c, F, state) -> bool:
    """`Allocator._kkt_ok`."""
    for i in range(4):
        if state[i] != 0:
            g = G[i, 0] * F[0] + G[i, 1] * F[1] + G[i, 2] * F[2] + G[i, 3] * F[3] - c[i]
            if (state[i] > 0 and g > _KKT_TOL) or (state[i] < 0 and g < -_KKT_TOL):
                return False
    return True


@helper
def _k_bounded(U, s, free, lo, hi, prm, PB, PG, PW, F, state) -> bool:
    """`Allocator._bounded` without the OSQP stage: False where it would need it."""
    k = 0
    for i in range(4):
        if s[i] > 0:
            k |= 1 << i
    G = PG[4 * k:4 * k + 4]
    W = PW[4 * k:4 * k + 4]
    c = np.empty(4)
    for i in range(4):
        c[i] = W[i, 0] * U[0] + W[i, 1] * U[1] + W[i, 2] * U[2] + W[i, 3] * U[3]
        F[i] = lo[i] if not free[i] else 0.0
        state[i] = 0
    return _k_pin_and_solve(G, c, F, free, state, lo, hi, prm[4] >= 0.5) and _k_kkt_ok(G, c, F, state)


@kernel(types.int64(VEC, VEC, MAT, MAT, MAT, VEC))
def _allocate_cycle(inp, prm, PB, PG, PW, out):
    """`Allocator._allocate`'s stages 1-2 (the analytic inverse, the active-sign bounding step,
    the consistent re-solve) on flat arrays (slots `_K_*`; prm = l, f_min, f_max, consistent,
    analytic_bounding, kf (4), kr (4)): F into `out` and 0 (1: saturated), or -1 where
    `_allocate` must run its OSQP stage."""
    U = np.empty(4)
    for i in range(4):
        v = inp[_K_U + i]
        U[i] = v if math.isfinite(v) else 0.0
    T, tx, ty, tz = U[0], U[1], U[2], U[3]
    s = np.empty(4)
    for i in range(4):
        s[i] = 1.0 if inp[_K_S + i] >= 0 else -1.0
    f_min, f_max = prm[1], prm[2]
    kind = inp[_K_KIND]
    lo = np.empty(4)
    hi = np.empty(4)
    if kind > 1.5:                                      # per-rotor bounds
        for i in range(4):
            lo[i] = min(max(inp[_K_LO + i], f_min), f_max)
        for i in range(4):
            hi[i] = min(max(inp[_K_HI + i], lo[i]), f_max)
    else:
        if kind > 0.5:
            f_min = min(max(inp[_K_LO], prm[1]), f_max)
        for i in range(4):
            lo[i], hi[i] = f_min, f_max
    free = np.empty(4, dtype=np.bool_)
    all_free = True
    for i in range(4):
        v = inp[_K_FIXED + i]
        free[i] = True
        if not math.isnan(v):
            free[i], lo[i], hi[i] = False, v, v          # held: removed from the solve
            all_free = False
            if prm[3] >= 0.5:
                s[i] = 1.0 if v >= 0.0 else -1.0
    F = np.empty(4)
    if all_free and kind < 1.5:
        _k_inverse(T, tx, ty, tz, s, prm, F)
        a, b = f_min - _BOUND_TOL, f_max + _BOUND_TOL
        ok = True
        for i in range(4):
            if not (a <= F[i] <= b):
                ok = False
        if ok:
            for i in range(4):
                out[i] = f_min if F[i] < f_min else (f_max if F[i] > f_max else F[i])
            return 0
    state = np.empty(4, dtype=np.int64)
    if not _k_bounded(U, s, free, lo, hi, prm, PB, PG, PW, F, state):
        return -1
    if prm[3] >= 0.5:
        for attempt in range(2):
            nbad = 0
            bad = np.zeros(4, dtype=np.bool_)
            for i in range(4):
                if free[i] and abs(F[i]) > _SIGN_TOL and (F[i] > 0.0) != (s[i] > 0):
                    bad[i] = True
                    nbad += 1
            if nbad == 0:
                break
            if attempt == 0:
                for i in range(4):
                    if bad[i]:
                        s[i] = 1.0 if F[i] > 0.0 else -1.0
            else:
                for i in range(4):
                    if bad[i]:
                        if s[i] > 0:
                            lo[i] = 0.0
                        else:
                            hi[i] = 0.0
            if not _k_bounded(U, s, free, lo, hi, prm, PB, PG, PW, F, state):
                return -1
    sat = False
    for i in range(4):
        if not free[i]:
            F[i] = lo[i]                               # held rotors come back exactly
        if free[i] and ((state[i] > 0 and hi[i] == f_max) or (state[i] < 0 and lo[i] == f_min)):
            sat = True
    for i in range(4):
        out[i] = F[i]
    return 1 if sat else 0
