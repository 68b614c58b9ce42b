"""LuGre friction at the four feet (§2.1.2, Eq. 4), bristle states integrated exactly.

Eq. 4, per leg i, in the contact plane (ζ_i and v_i are 2-vectors):

    ζ̇ = v − σ0 |v| / g(v) · ζ,      g(v) = μ_k + (μ_s − μ_k) exp(−(|v|/v_s)²)
    λ_t = λ_n (σ0 ζ + σ1 ζ̇ + σ2 v)

Reading of the units. Eq. 4 multiplies the bracket by the normal force λ_n, so the bracket is
a friction *coefficient*: σ0 is in 1/m, σ1 and σ2 in s/m, g is dimensionless. Table 1 prints
σ_f0 = 5000 "N/m", σ_f1 = 40 "N s/m", σ_f2 = 0.01 "N s/m": we take those as per newton of
normal force (N/m per N = 1/m). Steady sliding then gives λ_t = λ_n (g(v) + σ2 |v|): μ_s·λ_n
at breakaway, μ_k·λ_n when sliding fast, and the bristle stiffness felt by the vehicle is
σ0·λ_n (12 kN/m per leg at hover weight: with σ1 = 40 the bristle is near critically damped
for a quarter of a 1 kg vehicle, which supports this reading).

Integration. For the velocity held over the step the bristle ODE is linear,
ζ̇ = v − a ζ with a = σ0|v|/g(v), and is solved exactly: ζ⁺ = ζ e^{−a dt} + v (1 − e^{−a dt})/a.
This is unconditionally stable (ζ⁺ is a convex combination of ζ and its steady state
g(v) v̂/σ0, so |ζ| never exceeds μ_s/σ0) however stiff a·dt is. The returned force is the step
average of λ_t (the exact impulse of Eq. 4 over the step, divided by dt).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# Table 1 as corrected in PARAMETERS.md: (σ_f0 [1/m], σ_f1 [s/m], σ_f2 [s/m], v_s, μ_s, μ_k)
_SURFACES = {
    "high": (5000.0, 40.0, 0.01, 0.03, 0.85, 0.60),
    "low": (2600.0, 19.2, 0.01, 0.03, 0.30, 0.21),
}


@dataclass(frozen=True)
class LuGreParams:
    sigma0: float = 5000.0       # σ_f0, bristle stiffness per unit normal force [1/m]
    sigma1: float = 40.0         # σ_f1, bristle damping per unit normal force [s/m]
    sigma2: float = 0.01         # σ_f2, viscous friction per unit normal force [s/m]
    v_s: float = 0.03            # Stribeck velocity [m/s]
    mu_s: float = 0.85           # static coefficient
    mu_k: float = 0.60           # kinetic (Coulomb) coefficient
    # Numerical safeguard, not part of Eq. 4. When the world applies these forces explicitly
    # (computed from this step's slip velocity, applied over the next step), the damping
    # terms λ_n(σ1 ζ̇ + σ2 v) act like a damper of λ_n σ1 N s/m, which is unstable once
    # λ_n σ1 dt/m_leg > 2 (λ_n > ~12 N per leg with a quarter of 1 kg: any hard impact).
    # Setting damping_mass = m_leg (e.g. m/4) caps the dissipative part at m_leg |v|/dt, the
    # force that stops the slip in one step, so it can never reverse it. None: Eq. 4 as is.
    damping_mass: float | None = None

    @classmethod
    def for_surface(cls, surface: str, **overrides) -> "LuGreParams":
        """The "high" or "low" friction class of Table 1 (corrected reading, PARAMETERS.md)."""
        try:
            s0, s1, s2, vs, ms, mk = _SURFACES[surface]
        except KeyError:
            raise KeyError(f"unknown friction surface {surface!r}; use one of "
                           f"{sorted(_SURFACES)}") from None
        return cls(s0, s1, s2, vs, ms, mk, **overrides)


def stribeck(speed: float, p: LuGreParams) -> float:
    """g(v) of Eq. 4 (dimensionless): μ_k + (μ_s − μ_k) exp(−(|v|/v_s)²)."""
    x = speed / p.v_s
    return p.mu_k + (p.mu_s - p.mu_k) * math.exp(-x * x)


class LuGre:
    """Bristle states ζ_i (4 legs × 2 in-plane components) and the friction they produce."""

    def __init__(self, params: LuGreParams | None = None, n_legs: int = 4):
        self.p = params or LuGreParams()
        self.n = n_legs
        self.reset()

    def reset(self) -> None:
        self.z = np.zeros((self.n, 2))     # ζ_i: the compiled twin (step_kernels) updates it too

    @property
    def bristle(self) -> np.ndarray:
        """ζ (n_legs, 2) [m]."""
        return self.z.copy()

    def record(self, legs_b, t12) -> np.ndarray:
        """The parameters, the feet (body frame) and the platform's tangents (t1, t2 as
        columns) as `step_kernels.LUGRE`, for the compiled bound."""
        from .step_kernels import LUGRE

        p, rec = self.p, np.zeros(1, LUGRE)
        for k in ("sigma0", "sigma1", "sigma2", "v_s", "mu_s", "mu_k"):
            rec[k] = getattr(p, k)
        rec["damping_mass"] = math.nan if p.damping_mass is None else p.damping_mass
        rec["legs"], rec["t12"] = legs_b, t12
        return rec

    def step(self, v_t, f_n, dt: float) -> np.ndarray:
        """Advance the bristles over dt and return the friction on the vehicle (n_legs, 2) [N].

        v_t: (n_legs, 2) slip velocity of each foot relative to the surface, in the contact
        plane's tangent basis [m/s]; f_n: (n_legs,) normal force λ_n [N] (≤ 0: no contact,
        the bristle relaxes to 0). The force is the step average of −λ_t (it opposes slip).
        """
        vs = v_t.tolist() if hasattr(v_t, "tolist") else v_t
        fn = f_n.tolist() if hasattr(f_n, "tolist") else f_n
        return np.array(self.step_list(vs, fn, dt))

    def step_list(self, vs, fn, dt: float) -> list:
        """`step` on plain floats: vs a sequence of (v_x, v_y), fn of λ_n; a list of (f_x, f_y)."""
        p = self.p
        s0, s1, s2 = p.sigma0, p.sigma1, p.sigma2
        mu_k, dmu, inv_vs = p.mu_k, p.mu_s - p.mu_k, 1.0 / p.v_s
        m_d = p.damping_mass
        out = []
        for i in range(self.n):
            z = self.z[i]
            lam = fn[i]
            if lam <= 0.0:
                z[0] = z[1] = 0.0
                out.append((0.0, 0.0))
                continue
            vx, vy = vs[i]
            speed = math.sqrt(vx * vx + vy * vy)
            zx, zy = float(z[0]), float(z[1])
            x = speed * inv_vs
            g = mu_k + dmu * math.exp(-x * x)
            adt = s0 * speed / g * dt
            if adt > 1e-12:
                e = math.exp(-adt)
                phi = -math.expm1(-adt) / adt            # (1 − e^{−a dt})/(a dt)
                # exact ζ(t) = ζ_ss + (ζ0 − ζ_ss) e^{−a t}, ζ_ss = v/a = v dt/adt
                zsx, zsy = vx * dt / adt, vy * dt / adt
                nzx, nzy = zsx + (zx - zsx) * e, zsy + (zy - zsy) * e
                mzx, mzy = zsx + (zx - zsx) * phi, zsy + (zy - zsy) * phi   # mean over step
            else:                                       # a dt ≈ 0: ζ̇ = v to O(a dt)
                nzx, nzy = zx + vx * dt, zy + vy * dt
                mzx, mzy = zx + 0.5 * vx * dt, zy + 0.5 * vy * dt
            z[0], z[1] = nzx, nzy
            # step average of λ_n (σ0 ζ + σ1 ζ̇ + σ2 v), ζ̇ averaged as Δζ/dt
            dx = s1 * (nzx - zx) / dt + s2 * vx
            dy = s1 * (nzy - zy) / dt + s2 * vy
            if m_d is not None:
                dmag = lam * math.sqrt(dx * dx + dy * dy)
                cap = m_d * speed / dt
                if dmag > cap:
                    k = cap / dmag
                    dx, dy = dx * k, dy * k
            out.append((-lam * (s0 * mzx + dx), -lam * (s0 * mzy + dy)))
        return np.array(out)
