"""The simulated vehicle of one flight: the world composes the paper's plant effects.

Each effect is a separate, separately tested piece; this module only wires them, in the order
of one 1 ms step, and every effect can be switched off from the scenario (`[plant.effects]`),
so users can ablate the plant as well as the controller:

| effect | piece | what switching it off leaves |
|---|---|---|
| perturbation | `perturbation.draw` (App. A, §3.1.1) | the nominal airframe |
| esc | `esc.Esc` (App. E, A24) | rotor speed = command |
| bemt, flapping, drag, gyroscopic | `aero.RotorAero` (App. B.2, A12–A14) | Eq. 2 thrust, k_τΩ² yaw |
| ground_effect | `ground_effect` (A15), batched ray casts | no ground effect |
| lugre | `lugre.LuGre` (Eq. 4) | Bullet's Coulomb friction at μ_s |
| imu | `sensors.Imu` (noise, bias walk, ±16 g / ±2000 °/s range, 16 bits, low-pass, 2 ms delay) | ideal IMU |
| estimator_noise | `sensors.EstimatorNoise` + 2 ms delay (§3.1.1) | true state |
| compliant_contact | surface k, d as Bullet contact stiffness/damping | rigid LCP contact with e_res |

Every effect's parameters (the paper's values, and the documented choices where it gives
none) can be overridden from the scenario: `[plant.params.esc]`, `.aero`, `.ground_effect`,
`.lugre`, `.imu`, `.estimator`, `.perturbation`, with the field names of each effect's dataclass.

The ESC transport delay τ_d is the HIL link's delay line (`link.DelayLine`, emulated on the
wire, in simulation time), so the ESC model's own ring buffer stays off here: τ_d counts once.

Friction and PyBullet: with `lugre` on, the LuGre bristles (Eq. 4) set, every step, the Coulomb
bound that Bullet's Dantzig LCP enforces on the feet (see `VehicleModel._apply_lugre`): the
LCP resolves normal and tangential contact together, implicitly, and LuGre decides how much
friction there is (presliding, stiction, Stribeck drop to μ_k): friction is counted once. With
`lugre` off, Bullet's Coulomb friction at μ_s (pyramid) acts alone.

Random sources: one `SeedSequence(seed)` spawns an independent stream per effect, so switching
one effect off does not change the draws of the others.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import pybullet as pb

from landing_contract.airframe import GRAVITY, Airframe, speed_from_command
from landing_contract.hil import SensorSample
from landing_contract.linalg import cross3, matrix_to_quat
from landing_contract.scenario import PLANT_EFFECTS

from . import ground_effect, perturbation
from .aero import RotorAero, RotorAeroParams
from .esc import Esc, EscParams
from .link import DelayLine
from .lugre import LuGre, LuGreParams
from .sensors import EstimatorNoise, EstimatorNoiseParams, Imu, ImuParams, LimitSwitches
from .world import Contacts, Plant, World
from .zmp_truth import contact_plane_depth, true_zmp

EFFECTS = PLANT_EFFECTS
# Table 1 (corrected): surface contact stiffness [N/m] and damping [N s/m]
SURFACE_COMPLIANCE = {"high": (20_000.0, 546.0), "low": (20_000.0, 700.0)}
VEHICLE_GROUP = 8            # collision group of the vehicle, so ground-effect rays skip it
ESTIMATOR_DELAY = 2e-3       # §3.1.1: the estimator stream is delayed like the IMU


PARAM_TABLES = {    # [plant.params.<name>] -> the effect's parameter dataclass
    "perturbation": perturbation.PerturbationParams, "esc": EscParams, "aero": RotorAeroParams,
    "ground_effect": ground_effect.GroundEffectParams, "lugre": LuGreParams, "imu": ImuParams,
    "estimator": EstimatorNoiseParams,
}


def params_of(plant_cfg: dict, name: str, base=None, **fixed):
    """The effect's parameters: its defaults (or `base`), the scenario's overrides, then `fixed`."""
    cls = PARAM_TABLES[name]
    over = dict(plant_cfg.get("params", {}).get(name, {}))
    known = {f.name for f in dataclasses.fields(cls)}
    bad = sorted(set(over) - known)
    if bad:
        raise ValueError(f"unknown key(s) {', '.join('plant.params.' + name + '.' + b for b in bad)};"
                         f" expected one of {', '.join(sorted(known))}")
    for k, v in over.items():
        if isinstance(v, list):
            over[k] = tuple(v)
    base = base if base is not None else cls()
    return dataclasses.replace(base, **over, **fixed)


def effects_of(plant_cfg: dict) -> dict[str, bool]:
    eff = dict(EFFECTS)
    for k, v in plant_cfg.get("effects", {}).items():
        if k not in EFFECTS:
            raise KeyError(f"unknown plant effect {k!r}; known: {', '.join(EFFECTS)}")
        eff[k] = bool(v)
    if not plant_cfg.get("perturb", True):
        eff["perturbation"] = False
    return eff


@dataclass
class State:
    """Snapshot of the truth after a step (what sensors and the bus read)."""

    t: float
    p: np.ndarray
    R: np.ndarray
    q: np.ndarray
    v: np.ndarray
    w: np.ndarray
    a: np.ndarray            # acceleration of the body origin over the last step, world
    w_dot: np.ndarray
    contacts: Contacts


class VehicleModel:
    def __init__(self, scenario: dict, dt: float = 1e-3):
        self.dt = dt
        self.effects = eff = effects_of(scenario["plant"])
        seeds = np.random.SeedSequence(scenario["seed"]).spawn(5)
        rng = [np.random.default_rng(s) for s in seeds]
        af = Airframe().with_overrides(**scenario["plant"]["airframe"])
        self.airframe = af
        pc = scenario["plant"]
        unknown = set(pc.get("params", {})) - set(PARAM_TABLES)
        if unknown:
            raise ValueError(f"unknown plant.params table(s) {sorted(unknown)}; expected {', '.join(PARAM_TABLES)}")
        self.draw = (perturbation.draw(af, rng[0], params_of(pc, "perturbation"))
                     if eff["perturbation"] else perturbation.nominal(af))
        if scenario["plant"]["com_offset"]:           # a fixed CoM offset (e.g. closed-loop tests)
            self.draw.com_offset = np.asarray(scenario["plant"]["com_offset"], dtype=float)
        plant = Plant(af, self.draw.mass, np.asarray(self.draw.inertia), np.asarray(self.draw.com_offset))
        wcfg = scenario["world"]
        self.world = World(wcfg, plant, dt)
        self._configure_contact(wcfg["friction"], pc)
        self.esc = Esc(params_of(pc, "esc", delay=False), af, rng[1]) if eff["esc"] else None
        self.aero = RotorAero(params_of(pc, "aero", bemt=eff["bemt"], flapping=eff["flapping"], drag=eff["drag"],
                                        gyroscopic=eff["gyroscopic"]), af,
                              j_rotor=self.esc.j_rotor if self.esc else None)
        self.ge = params_of(pc, "ground_effect", enabled=eff["ground_effect"])
        imu = params_of(pc, "imu")
        self.imu = Imu(imu if eff["imu"] else
                       dataclasses.replace(imu, noise=False, bias=False, lpf=False, delayed=False,
                                           saturate=False, quantize=False), rng[2])
        self.estimator = EstimatorNoise(params_of(pc, "estimator", noise=eff["estimator_noise"]), rng[3])
        self.est_delay = DelayLine(ESTIMATOR_DELAY if eff["estimator_noise"] else 0.0)
        self.switches = LimitSwitches()
        self.omega = np.zeros(4)
        self.thrust = np.zeros(4)
        self._v_ind = np.zeros(4)
        self._legs_b = af.leg_positions()
        self._hubs_b = af.rotor_positions()
        self._zmp_depth = contact_plane_depth(af)    # the leg plane of Eq. A22, where the feet touch
        self.zmp = None
        self.mu_lugre = None
        self.state = self._snapshot(0.0, None)

    # -- set-up -------------------------------------------------------------------------------
    def _configure_contact(self, friction: str, pc: dict) -> None:
        w, c = self.world, self.world.cid
        if self.effects["lugre"]:
            # the LCP carries the friction (see _apply_lugre): the platform's coefficient is
            # 1, the vehicle's is set from the bristles every step (Bullet multiplies them)
            self.lugre = LuGre(params_of(pc, "lugre", base=LuGreParams.for_surface(friction)))
            pb.changeDynamics(w.platform, -1, lateralFriction=1.0, physicsClientId=c)
        else:
            self.lugre = None
        if self.effects["compliant_contact"]:
            k, d = SURFACE_COMPLIANCE[friction]
            pb.changeDynamics(w.platform, -1, contactStiffness=k, contactDamping=d, physicsClientId=c)
        pb.setCollisionFilterGroupMask(w.body, -1, VEHICLE_GROUP, -1, physicsClientId=c)
        t = w.platform_R
        self._t1, self._t2, self._n = t[:, 0].copy(), t[:, 1].copy(), t[:, 2].copy()

    # -- state --------------------------------------------------------------------------------
    def _snapshot(self, t: float, prev: State | None) -> State:
        w = self.world
        p, R = w.pose()
        v, om = w.velocities(R)
        if prev is None:
            a, w_dot = np.zeros(3), np.zeros(3)
        else:
            a, w_dot = (v - prev.v) / self.dt, (om - prev.w) / self.dt
        return State(t, p, R, matrix_to_quat(R), v, om, a, w_dot, w.contacts(R, p))

    def place_on_platform(self, offset_xy=(0.0, 0.0)) -> None:
        self.world.place_on_platform(offset_xy)
        self.state = self._snapshot(self.state.t, None)

    # -- sensors ------------------------------------------------------------------------------
    def sense(self) -> SensorSample:
        """The sample of the current state: delayed, noisy IMU and estimator, switches."""
        s, dt = self.state, self.dt
        f_true = s.R.T @ (s.a + np.array([0.0, 0.0, GRAVITY]))      # specific force, body
        acc, gyro = self.imu.sample(f_true, s.w, dt)
        pe, ve, qe, we = self.estimator.sample(s.p, s.v, s.q, s.w)
        self.est_delay.push(s.t, (pe, ve, qe, we))
        pe, ve, qe, we = self.est_delay.pop_due(s.t) or self._est_last
        self._est_last = (pe, ve, qe, we)
        pressed = self.switches.update(s.contacts.f_n)
        bits = sum(1 << i for i, b in enumerate(pressed) if b)
        self.zmp = true_zmp(self.world.plant.mass, self.world.plant.inertia, self.world.plant.com_offset,
                            s.w, s.w_dot, f_true, self.thrust, self.airframe.arm, self._zmp_depth)
        return SensorSample(int(round(s.t * 1e6)), acc, gyro, pe, qe, ve, we, bits)

    _est_last = (np.zeros(3), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3))

    # -- one physics step ---------------------------------------------------------------------
    def step(self, command: np.ndarray, armed: bool) -> None:
        s, dt, af, world = self.state, self.dt, self.airframe, self.world
        omega_cmd = speed_from_command(command, af) if armed else np.zeros(4)
        if self.esc is not None:
            omega = self.esc.step(omega_cmd, dt)
            omega_dot = self.esc.omega_dot
        else:
            omega, omega_dot = omega_cmd, (omega_cmd - self.omega) / dt
        self.omega = omega
        v_body = s.R.T @ s.v
        ge = None
        if self.ge.enabled:
            hubs = s.p + self._hubs_b @ s.R.T
            h = ground_effect.rotor_heights(world.cid, hubs, -s.R[:, 2], self.ge.max_range,
                                            collision_filter_mask=~VEHICLE_GROUP)
            ge = ground_effect.thrust_ratio(h, self.aero.p.radius, self._v_ind,
                                            math.hypot(s.v[0], s.v[1]), self.ge.h_floor_over_r)
        res = self.aero.wrench(omega, omega_dot, v_body, s.w, ge)
        self.thrust, self._v_ind = res.thrust, res.v_ind
        world.apply_rotor_wrench(res.thrust, np.zeros(4), s.R, s.p, force_b=res.force_body,
                                 torque_b=res.torque_body)
        world.step()
        self.state = self._snapshot(s.t + dt, s)
        if self.lugre is not None:
            self._apply_lugre(self.state)

    def _apply_lugre(self, s: State) -> None:
        """Eq. 4 sets the friction bound of the next LCP solve.

        A foot is loaded when the last solve pressed it onto the platform (λ_n,i > 0); Bullet
        also lists touching feet it gave no force and feet still inside the contact margin
        after a rebound, and those carry no friction. The bristles ζ_i of each loaded foot
        integrate its slip velocity (from the last solve) exactly; an unloaded foot's bristle
        relaxes to 0 (`LuGre.step` with λ_n = 0), so it meets the surface again with a fresh
        bristle. Eq. 4 gives each loaded foot's friction λ_t,i = λ_n,i |σ0 ζ + σ1 ζ̇ + σ2 v|.
        Bullet takes one friction coefficient per body pair, not per foot, so the bound of
        the next solve is the load-weighted coefficient μ = Σ λ_t,i / Σ λ_n,i: with the last
        solve's load distribution the LCP's total friction limit is the sum of the feet's own
        Eq. 4 limits. The Dantzig LCP resolves the tangential force implicitly together with
        the normal force (impacts included), so friction is counted once: Bullet supplies the
        direction and the sticking force, LuGre the limit. Sticking builds bristle deflection
        until μ carries the load (presliding); slipping lowers it along the Stribeck curve
        to μ_k. Applying the LuGre force explicitly instead is unstable here: the bristle
        stiffness σ0 λ_n (~30 kN/m per foot under reverse thrust) against a foot's effective
        mass is beyond what a 1 ms explicit coupling can carry, and an impact's one-step
        normal impulse would turn into a tangential kick on the next step.
        """
        f_n = s.contacts.f_platform                        # λ_n,i of the last solve [N]
        w_world = s.R @ s.w
        feet = s.p + self._legs_b @ s.R.T
        v_t = np.zeros((4, 2))
        for i in range(4):
            v_cp = s.v + cross3(w_world, feet[i] - s.p)
            v_t[i, 0], v_t[i, 1] = v_cp @ self._t1, v_cp @ self._t2
        f_t = self.lugre.step(v_t, f_n, self.dt)           # unloaded feet: ζ_i = 0, no force
        loaded = [i for i in range(4) if f_n[i] > 0.0]
        if loaded:
            load = sum(float(f_n[i]) for i in loaded)
            mu = sum(math.hypot(f_t[i, 0], f_t[i, 1]) for i in loaded) / load
            speed = max(math.hypot(v_t[i, 0], v_t[i, 1]) for i in loaded)
            mu = min(mu, self._mu_cap(speed))
        else:                                              # nothing loaded: the next touch meets
            speed = float(np.max(np.hypot(v_t[:, 0], v_t[:, 1])))   # a fresh bristle, ζ = 0,
            mu = min(self._mu_cap(speed), (self.lugre.p.sigma1 + self.lugre.p.sigma2) * speed)
        self.mu_lugre = mu
        pb.changeDynamics(self.world.body, -1, lateralFriction=mu, physicsClientId=self.world.cid)

    def _mu_cap(self, speed: float) -> float:
        """Coulomb ceiling of the LuGre coefficient: μ_s plus the viscous part."""
        return self.lugre.p.mu_s + self.lugre.p.sigma2 * speed

    def describe_plant(self) -> dict:
        return {"draw": self.draw.to_dict(), "effects": self.effects,
                "esc": None if self.esc is None else {
                    "cutoff_hz": self.esc.cutoff_hz.tolist(), "omega_max": self.esc.omega_max.tolist(),
                    "j_rotor": self.esc.j_rotor.tolist()}}

    def close(self) -> None:
        self.world.close()
