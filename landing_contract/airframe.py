"""The paper's nominal quadrotor (Table 1, §2.1.1, §2.2.2, App. B.3).

The vehicle process perturbs these values per flight (App. A.2); the autopilot's controllers
assume them unperturbed. Every number is a default that configuration can override.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np

GRAVITY = 9.81  # [m/s^2]


@dataclass(frozen=True)
class Airframe:
    mass: float = 1.0                 # m_nom [kg], Table 1
    # Base inertia: not given by the paper (App. A.2). Chosen for a 1 kg, 0.24 m-arm "+" frame:
    # four 60 g motor+prop masses at 0.24 m give 2*0.06*0.24^2 = 6.9e-3 about x and y and
    # 13.8e-3 about z; a 0.55 kg central body (battery, electronics) and legs add ~4e-3.
    # Close to published F450-class values (Ixx = Iyy ≈ 0.012, Izz ≈ 0.022 at 1.2 kg).
    ixx: float = 0.011                # [kg m^2]
    iyy: float = 0.011
    izz: float = 0.020
    arm: float = 0.24                 # l [m], rotor and leg radius, "+" layout (§2.2.2)
    h_com: float = 0.24               # CoM height above the leg-contact plane [m] (§2.2.1: h_com ≈ l)
    k_b: float = 5.42e-5              # forward thrust coefficient [N s^2/rad^2] (Eq. 2)
    k_b_rev: float = 2.06e-5          # reverse thrust coefficient
    k_tau: float = 1.05e-6            # forward torque coefficient [N m s^2/rad^2]
    k_tau_rev: float = 0.63e-6
    f_max: float = 8.3                # per-rotor forward thrust limit [N]
    f_min: float = -3.3               # per-rotor reverse thrust limit [N]
    spin: tuple[float, float, float, float] = (1.0, -1.0, 1.0, -1.0)   # s_i (App. B.2)
    j_prop: float = 72.6e-6           # [kg m^2], Table 1
    # Table 1 prints J_motor = 1040e-6 kg m^2: 14x the propeller and ~100x a real rotor bell of
    # this class (2212-2814 motors: ~1e-5 kg m^2). With it, the reaction to rotor acceleration
    # (App. B.2, A12: s_i J_r dΩ/dt, ~10 N m at the ESC's slew rate) swamps every yaw and
    # attitude torque and no controller of the paper's class could fly. We read it as a
    # misplaced decimal, 10.40e-6 kg m^2, so J_r = J_prop + J_motor = 83e-6 kg m^2.
    # Set `j_motor = 1040e-6` in [plant.airframe] to fly the value as printed.
    j_motor: float = 10.40e-6
    leg_radius: float = 0.01          # foot sphere radius [m]

    @property
    def omega_max(self) -> float:
        """Forward rotor speed at f_max [rad/s] (Eq. 2), ≈ 391 rad/s."""
        return math.sqrt(self.f_max / self.k_b)

    @property
    def omega_max_rev(self) -> float:
        """Reverse rotor speed magnitude at f_min [rad/s], ≈ 400 rad/s."""
        return math.sqrt(-self.f_min / self.k_b_rev)

    @property
    def inertia(self) -> np.ndarray:
        return np.diag([self.ixx, self.iyy, self.izz])

    @property
    def c_tau(self) -> float:
        """Static torque-to-thrust ratio c_tau = k_tau / k_b (Eq. A17)."""
        return self.k_tau / self.k_b

    def rotor_positions(self) -> np.ndarray:
        """Rotor hubs in the body frame (FLU, origin at the nominal CoM), order of Eq. A17."""
        l = self.arm
        return np.array([[l, 0.0, 0.0], [0.0, -l, 0.0], [-l, 0.0, 0.0], [0.0, l, 0.0]])

    def leg_positions(self) -> np.ndarray:
        """Landing-gear feet (contact points) in the body frame, under the rotors."""
        p = self.rotor_positions()
        p[:, 2] = -self.h_com
        return p

    @property
    def contact_plane_depth(self) -> float:
        """Depth below the body origin of the plane the feet touch [m]: the foot spheres'
        centres (`leg_positions`) plus their radius, 0.24 + 0.01 m nominal (Eq. 6's h_com)."""
        return -float(self.leg_positions()[:, 2].min()) + self.leg_radius

    def with_overrides(self, **kw) -> "Airframe":
        known = {f.name for f in fields(self)}
        bad = set(kw) - known
        if bad:
            raise KeyError(f"unknown airframe key(s) {sorted(bad)}; known: {sorted(known)}")
        return replace(self, **kw)


def thrust_from_speed(omega: np.ndarray | float, af: Airframe) -> np.ndarray:
    """Eq. 2: F_i = [k_b H(Ω) - k_b,rev H(-Ω)] Ω²."""
    omega = np.asarray(omega, dtype=float)
    return np.where(omega >= 0.0, af.k_b, -af.k_b_rev) * omega * omega


def speed_from_thrust(force: np.ndarray | float, af: Airframe) -> np.ndarray:
    """Inverse of Eq. 2: the signed rotor speed Ω that produces F."""
    force = np.asarray(force, dtype=float)
    return np.where(force >= 0.0, np.sqrt(np.abs(force) / af.k_b),
                    -np.sqrt(np.abs(force) / af.k_b_rev))


def command_from_speed(omega: np.ndarray, af: Airframe) -> np.ndarray:
    """Signed, normalised rotor command of HIL_ACTUATOR_CONTROLS: Ω / Ω_max of its direction."""
    omega = np.asarray(omega, dtype=float)
    return np.clip(np.where(omega >= 0.0, omega / af.omega_max, omega / af.omega_max_rev), -1.0, 1.0)


def speed_from_command(u: np.ndarray, af: Airframe) -> np.ndarray:
    """Inverse of `command_from_speed` (what the ESC is asked for)."""
    u = np.clip(np.asarray(u, dtype=float), -1.0, 1.0)
    return np.where(u >= 0.0, u * af.omega_max, u * af.omega_max_rev)


NOMINAL = Airframe()
