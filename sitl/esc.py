"""ESCs and motors (App. E): transport delay, A24 slew limits, Butterworth lag, tolerances, vibration.

Signal path per rotor, once per physics step:

    Ω_cmd ─▶ ring buffer (τ_d) ─▶ clip to [−Ω_max,rev,i, Ω_max,i] ─▶ A24 slew limit ─▶
    2nd-order Butterworth (f_c,i, exact ZOH) ─▶ + vibration ─▶ Ω_i

`step` returns Ω_i; `omega_dot` is the filter's own (noise-free) state derivative, which is
what the gyroscopic reaction of Eq. A12 should see. `Esc.step_reference` is the readable
implementation of one step; `Esc.step` runs its compiled twin (sitl/step_kernels.py).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from landing_contract.airframe import Airframe

from .step_kernels import ESC, esc_step


@dataclass(frozen=True)
class EscParams:
    tau_delay: float = 2e-3           # τ_d [s] (Table 1); rounded to whole steps
    cutoff_hz: float = 70.0           # f_c [Hz] (Table 1)
    tolerance: float = 0.02           # ± uniform spread of f_c, Ω_max, J_r per rotor (App. E)
    # A24's τ_max and η_brake are not given. We set the standstill acceleration bound
    # τ_max/J_r = 1e4 rad/s² (a 13-inch prop on a 2212/2814-class motor spins 0 → hover in
    # ~20–30 ms) and derive τ_max = accel_max·J_r,nominal, so the bound stays realistic
    # whatever J_motor is configured (Table 1's 1040e-6 kg m² gives τ_max ≈ 11 N m, a torque
    # no motor of this class has; with a real ~1e-5 kg m² bell it would be ≈ 0.8 N m).
    accel_max: float = 1.0e4          # τ_max/J_r,nom at Ω = 0 [rad/s²]
    tau_max: float | None = None      # peak motor torque [N m]; None: accel_max·J_r,nom
    eta_brake: float = 0.8            # η_brake of active braking, "damped light" ESC (chosen)
    j_rotor: float | None = None      # nominal J_r [kg m²]; None: J_prop + J_motor (Table 1)
    # Vibration (App. E): amplitudes not given. ~0.5 % of hover speed for the pink part and
    # half that for the once-per-revolution imbalance, both ×(1 + 3(Ω/Ω_max)²).
    pink_sigma: float = 1.0           # [rad/s], standard deviation of the pink component
    harmonic_amp: float = 0.5         # [rad/s], amplitude of sin(∫Ω dt)
    pink_order: int = 32              # Kasdin AR(p): 1/f from ~10 Hz to Nyquist at 1 kHz
    # switches
    delay: bool = True
    slew: bool = True
    filter: bool = True
    tolerances: bool = True
    noise: bool = True


def butterworth_zoh(cutoff_hz: float, dt: float) -> tuple[float, float, float, float, float, float]:
    """App. E filter: exact ZOH of H(s) = ω_c²/(s² + √2 ω_c s + ω_c²), state (y, ẏ).

    Returns (Φ11, Φ12, Φ21, Φ22, Γ1, Γ2) of x⁺ = Φ x + Γ u (closed-form e^{A dt}; since the
    DC gain is 1, Γ = (I − Φ)[1, 0]ᵀ).
    """
    w = 2.0 * math.pi * cutoff_hz
    sig = w / math.sqrt(2.0)          # ζ ω_c with ζ = 1/√2
    wd = w / math.sqrt(2.0)           # ω_c sqrt(1 − ζ²)
    e = math.exp(-sig * dt)
    c, s = math.cos(wd * dt), math.sin(wd * dt)
    p11 = e * (c + sig / wd * s)
    p12 = e * s / wd
    p21 = -e * w * w / wd * s
    p22 = e * (c - sig / wd * s)
    return p11, p12, p21, p22, 1.0 - p11, -p21


def kasdin_pink_ar(order: int) -> tuple[np.ndarray, float]:
    """AR(p) approximation of 1/f noise (Kasdin 1995): a_k = (k − 1 − α/2) a_{k−1}/k, α = 1.

    Returns (a_1..a_p, σ_x) where σ_x is the output standard deviation for unit white input,
    so that x/σ_x has unit variance.
    """
    a = np.ones(order + 1)
    for k in range(1, order + 1):
        a[k] = (k - 1 - 0.5) * a[k - 1] / k
    spec = np.fft.fft(a, 1 << 16)
    return a[1:].copy(), float(np.sqrt(np.mean(1.0 / np.abs(spec) ** 2)))


class Esc:
    """Four ESC + motor channels. All randomness (tolerances, vibration) comes from `rng`.

    The state lives in a structured record (`step_kernels.ESC`) and flat arrays, shared by the
    two implementations of one step: `step` runs the compiled `step_kernels.esc_step`,
    `step_reference` is its readable twin, the one this module's docstring explains. The
    vibration's normal draws come from `rng` in blocks (the same stream as one draw of four
    per step: numpy's Generator keeps no state between draws but the bit generator's).
    """

    DRAW_BLOCK = 1024                 # steps of normal draws fetched at once

    def __init__(self, params: EscParams | None = None, airframe: Airframe | None = None,
                 rng: np.random.Generator | None = None):
        self.p = p = params or EscParams()
        af = airframe or Airframe()
        self._rng = rng if rng is not None else np.random.default_rng(0)
        tol = (self._rng.uniform(-p.tolerance, p.tolerance, size=(3, 4)) if p.tolerances
               else np.zeros((3, 4)))
        j_nom = p.j_rotor if p.j_rotor is not None else af.j_prop + af.j_motor
        tau_max = p.tau_max if p.tau_max is not None else p.accel_max * j_nom
        self.cutoff_hz = p.cutoff_hz * (1.0 + tol[0])
        self.omega_max = af.omega_max * (1.0 + tol[1])           # forward, per rotor
        self.omega_max_rev = af.omega_max_rev * (1.0 + tol[1])   # reverse magnitude
        self.j_rotor = j_nom * (1.0 + tol[2])
        self.tau_max = tau_max
        self.rec = rec = np.zeros(1, ESC)
        rec["acc"] = tau_max / self.j_rotor                      # τ_max/J_r,i
        rec["wmax"], rec["wmax_rev"] = self.omega_max, self.omega_max_rev
        rec["eta"], rec["pink_sigma"], rec["harmonic_amp"] = p.eta_brake, p.pink_sigma, p.harmonic_amp
        rec["slew"], rec["filt"], rec["noise"] = p.slew, p.filter, p.noise
        self.ar, ar_sigma = kasdin_pink_ar(p.pink_order)
        rec["ar_sigma"] = ar_sigma
        self.normals = np.zeros(0)
        self._left = 0                 # steps of draws left in `normals`
        self.reset()

    def reset(self, omega=None) -> None:
        """Hold every stage at `omega` (default 0: motors stopped)."""
        w0 = np.zeros(4) if omega is None else np.asarray(omega, dtype=float)
        rec = self.rec
        for name in ("r", "y", "out"):
            rec[name] = w0
        rec["yd"] = rec["phase"] = 0.0
        self.hist = np.zeros((4, 2 * self.p.pink_order))
        rec["pos"] = 0
        self._w0 = w0.copy()
        self._dt = None                # the next step refills the delay ring with w0

    def _configure(self, dt: float) -> None:
        self._dt = dt
        n = int(round(self.p.tau_delay / dt)) if self.p.delay else 0
        self.ring = np.tile(self._w0, (n, 1))
        self.rec["ring_i"] = 0
        self.rec["phi"] = [butterworth_zoh(f, dt) for f in self.cutoff_hz.tolist()]

    def prepare(self, dt: float) -> None:
        """Before a step of length dt: configure for dt, fetch the next block of draws."""
        if dt != self._dt:
            self._configure(dt)
        if self.p.noise:
            if self._left == 0:
                self.normals = self._rng.standard_normal(4 * self.DRAW_BLOCK)
                self.rec["draw_i"] = 0
                self._left = self.DRAW_BLOCK
            self._left -= 1

    @property
    def omega(self) -> np.ndarray:
        return self.rec["out"][0].copy()

    @property
    def omega_dot(self) -> np.ndarray:
        return self.rec["yd"][0].copy()

    def step(self, omega_cmd, dt: float) -> np.ndarray:
        """Advance one step of length dt [s]; returns the rotor speeds Ω (4,) [rad/s] at its end.

        Compiled (`step_kernels.esc_step`); the equations are those of `step_reference`.
        """
        self.prepare(dt)
        out = np.empty(8)
        esc_step(np.asarray(omega_cmd, dtype=float), self.rec, self.hist, self.ar, self.ring,
                 self.normals, dt, out)
        return out[:4]

    def step_reference(self, omega_cmd, dt: float) -> np.ndarray:
        """Advance one step of length dt [s]; returns the rotor speeds Ω (4,) [rad/s] at its end.

        A command given at call k first moves the motor in call k + τ_d/dt (transport delay).
        """
        self.prepare(dt)
        p, e = self.p, self.rec[0]
        cmd = [float(x) for x in omega_cmd]
        ring = self.ring
        if len(ring):                                   # transport delay τ_d
            i = int(e["ring_i"])
            u = ring[i].tolist()
            ring[i] = cmd
            e["ring_i"] = (i + 1) % len(ring)
        else:
            u = cmd
        r, y, yd = e["r"].tolist(), e["y"].tolist(), e["yd"].tolist()
        acc, wmax, wmax_rev = e["acc"].tolist(), e["wmax"].tolist(), e["wmax_rev"].tolist()
        eta, phi = p.eta_brake, e["phi"].tolist()
        slew, filt = p.slew, p.filter
        for k in range(4):
            uk = u[k]
            if uk > wmax[k]:
                uk = wmax[k]
            elif uk < -wmax_rev[k]:
                uk = -wmax_rev[k]
            rk = r[k]
            du = uk - rk
            if slew and du != 0.0:                    # Eq. A24
                if rk == 0.0 or (rk > 0.0) == (du > 0.0):      # |Ω| rising: back-EMF bound
                    lim = acc[k] * (1.0 - abs(rk) / (wmax[k] if du > 0.0 else wmax_rev[k]))
                    lim = lim if lim > 0.0 else 0.0
                else:                                           # braking toward zero
                    lim = acc[k] * eta
                lim *= dt
                if du > lim:
                    du = lim
                elif du < -lim:
                    du = -lim
            rn = rk + du
            if filt:
                p11, p12, p21, p22, g1, g2 = phi[k]
                yk, ydk = y[k], yd[k]
                y[k] = p11 * yk + p12 * ydk + g1 * rn
                yd[k] = p21 * yk + p22 * ydk + g2 * rn
            else:
                y[k] = rn
                yd[k] = du / dt
            r[k] = rn
        if p.noise:
            pink = self._pink()
            ph = e["phase"].tolist()
            sp, ah, two_pi = p.pink_sigma, p.harmonic_amp, 2.0 * math.pi
            out = [0.0] * 4
            for k in range(4):
                yk = y[k]
                ph[k] = math.fmod(ph[k] + yk * dt, two_pi)   # ∫Ω dt, the rotor angle
                wm = wmax[k] if yk >= 0.0 else wmax_rev[k]
                q = yk / wm
                out[k] = yk + (1.0 + 3.0 * q * q) * (sp * pink[k] + ah * math.sin(ph[k]))
            e["phase"] = ph
        else:
            out = list(y)
        e["r"], e["y"], e["yd"], e["out"] = r, y, yd, out
        return np.array(out)

    def _pink(self) -> list[float]:
        """One unit-variance sample per rotor of the AR(p) pink process (Kasdin):
        x_t = w_t − Σ_k a_k x_{t−k}, the sum taken newest first."""
        e, hist, a = self.rec[0], self.hist, self.ar.tolist()
        n = self.p.pink_order
        pos, j0 = int(e["pos"]), int(e["draw_i"])
        x = []
        for k in range(4):
            past = hist[k, pos:pos + n].tolist()           # newest first
            acc = 0.0
            for j in range(n):
                acc += past[j] * a[j]
            x.append(float(self.normals[j0 + k]) - acc)
        e["draw_i"] = j0 + 4
        pos = (pos - 1) % n                              # newest first in hist[:, pos:pos+n]
        hist[:, pos] = x
        hist[:, pos + n] = x
        e["pos"] = pos
        sigma = float(e["ar_sigma"])
        return [xk / sigma for xk in x]
