"""The simulated vehicle of one flight: the world composes the paper's plant effects.

Each effect is a separate, separately tested piece; this module only wires them, in the order
of one 1 ms step, and every effect can be switched off from the scenario (`[plant.effects]`),
so users can ablate the plant as well as the controller:

| effect | piece | what switching it off leaves |
|---|---|---|
| perturbation | `perturbation.draw` (App. A, §3.1.1) | the nominal airframe |
| esc | `esc.Esc` (App. E, A24) | rotor speed = command |
| bemt, flapping, drag, gyroscopic | `aero.RotorAero` (App. B.2, A12–A14) | Eq. 2 thrust, k_τΩ² yaw |
| ground_effect | `ground_effect` (A15), heights against the known planes (ray casts where unsure) | no ground effect |
| lugre | `lugre.LuGre` (Eq. 4) | Bullet's Coulomb friction at μ_s |
| imu | `sensors.Imu` (noise, bias walk, ±16 g / ±2000 °/s range, 16 bits, low-pass, 2 ms delay) | ideal IMU |
| estimator_noise | `sensors.EstimatorNoise` + 2 ms delay (§3.1.1) | true state |
| imu (also) | `sensors.Magnetometer` (Earth field rotated into the body, white noise) | noiseless field |
| compliant_contact | surface k, d as Bullet contact stiffness/damping | rigid LCP contact with e_res |

Every effect's parameters (the paper's values, and the documented choices where it gives
none) can be overridden from the scenario: `[plant.params.esc]`, `.aero`, `.ground_effect`,
`.lugre`, `.imu`, `.mag`, `.estimator`, `.perturbation`, with the field names of each effect's
dataclass.

The ESC transport delay τ_d is the HIL link's delay line (`link.DelayLine`, emulated on the
wire, in simulation time), so the ESC model's own ring buffer stays off here: τ_d counts once.

Friction and PyBullet: with `lugre` on, the LuGre bristles (Eq. 4) set, every step, the Coulomb
bound that Bullet's Dantzig LCP enforces on the feet (see `VehicleModel._apply_lugre`): the
LCP resolves normal and tangential contact together, implicitly, and LuGre decides how much
friction there is (presliding, stiction, Stribeck drop to μ_k): friction is counted once. With
`lugre` off, Bullet's Coulomb friction at μ_s (pyramid) acts alone. Bullet is told the bound
only when it changed and the vehicle is near a surface (`_sync_friction`): the same solves.

Float code: contact sorting (`world.sort_contacts`), the LuGre bound, the IMU and estimator
noise and the true ZMP run on Python floats, each with its numpy twin (`*_reference`), equal
bit for bit on the same random streams (tests/unit/test_vehicle_step_floats.py).

Compiled step: the state read, ESC, aero, A15 and the wrench run as the kernels of
`step_kernels` (two calls a step); `body_state_reference` and `VehicleModel.step_reference` are
their readable twins, equal to them bit for bit (tests/unit/test_step_kernels.py).

Random sources: one `SeedSequence(seed)` spawns an independent stream per effect, so switching
one effect off does not change the draws of the others (the magnetometer's is the sixth child:
the first five, and so every flight from before it, draw as they did).
"""
from __future__ import annotations

import collections
import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import pybullet as pb

from landing_contract.airframe import GRAVITY, Airframe, speed_from_command
from landing_contract.hil import SensorSample
from landing_contract.linalg import matrix_to_quat, quat_to_matrix
from landing_contract.scenario import PLANT_EFFECTS, PLATFORM_THICKNESS

from . import ground_effect, perturbation, step_kernels as sk
from .aero import RotorAero, RotorAeroParams
from .esc import Esc, EscParams
from .lugre import LuGre, LuGreParams
from .sensors import (EstimatorNoise, EstimatorNoiseParams, Imu, ImuParams, LimitSwitches, MagParams,
                      Magnetometer)
from .world import Contacts, Plant, World
from .zmp_truth import contact_plane_depth, true_zmp

EFFECTS = PLANT_EFFECTS
# Table 1 (corrected): surface contact stiffness [N/m] and damping [N s/m]
SURFACE_COMPLIANCE = {"high": (20_000.0, 546.0), "low": (20_000.0, 700.0)}
VEHICLE_GROUP = 8            # collision group of the vehicle, so ground-effect rays skip it
FRICTION_REACH = 0.25        # [m] AABB gap beyond which no contact can form in one step (> Bullet's
                             # 0.02 m breaking threshold + 1 ms at 200 m/s)
ESTIMATOR_DELAY = 2e-3       # §3.1.1: the estimator stream is delayed like the IMU


PARAM_TABLES = {    # [plant.params.<name>] -> the effect's parameter dataclass
    "perturbation": perturbation.PerturbationParams, "esc": EscParams, "aero": RotorAeroParams,
    "ground_effect": ground_effect.GroundEffectParams, "lugre": LuGreParams, "imu": ImuParams,
    "mag": MagParams, "estimator": EstimatorNoiseParams,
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
    """Snapshot of the truth after a step (what sensors and the bus read).

    The arrays are views of one state vector `vec` (layout `step_kernels.STATE_FIELDS`), a
    fresh one per step, so a state kept from an earlier step does not change.
    """

    t: float
    p: np.ndarray
    R: np.ndarray
    q: np.ndarray
    v: np.ndarray
    w: np.ndarray
    a: np.ndarray            # acceleration of the body origin over the last step, world
    w_dot: np.ndarray
    contacts: Contacts
    f_b: np.ndarray          # specific force of the body origin, body axes (what an IMU feels)
    vec: np.ndarray
    unknown_heights: int     # ground-effect heights the planes could not give (ray cast them)

    @classmethod
    def of(cls, t: float, vec: np.ndarray, unknown: int, contacts_of) -> "State":
        sl = sk.STATE_SLICES
        R = vec[sl["R"]].reshape(3, 3)
        p = vec[sl["p"]]
        return cls(t, p, R, vec[sl["q"]], vec[sl["v"]], vec[sl["w"]], vec[sl["a"]],
                   vec[sl["w_dot"]], contacts_of(R, p), vec[sl["f_b"]], vec, unknown)


class FixedDelay:
    """`link.DelayLine` with no jitter, loss or duplication, for values pushed in time order:
    the same due times (t + delay, due at now + 1e-9), kept in a FIFO instead of a sorted list."""

    def __init__(self, delay: float):
        self.delay = delay
        self._due: collections.deque = collections.deque()

    def push(self, t_sent: float, value) -> None:
        self._due.append((t_sent + self.delay, value))

    def pop_due(self, now: float, eps: float = 1e-9):
        """The newest value whose due time has come (older due ones are superseded), or None."""
        due, out, limit = self._due, None, now + eps
        while due and due[0][0] <= limit:
            out = due.popleft()[1]
        return out


def geometry_record(world: World, hubs_b: np.ndarray, max_range: float,
                    margin: float = 1e-6) -> np.ndarray:
    """The body frame and the planes below it as the kernels' record (`step_kernels.GEOMETRY`)."""
    g = np.zeros(1, sk.GEOMETRY)
    g["R_inertial"], g["com_offset"], g["hubs"] = world._R_inertial, world.plant.com_offset, hubs_b
    R = world.platform_R
    g["t1"], g["t2"], g["n"] = R[:, 0], R[:, 1], R[:, 2]
    lx, ly = world.cfg["platform_size"]
    g["half"] = (lx / 2, ly / 2, PLATFORM_THICKNESS / 2)
    g["center"], g["top_center"] = world.platform_center, world.top_center
    g["max_range"], g["margin"], g["gravity"] = max_range, margin, GRAVITY
    return g


def body_state_reference(raw, prev, dt: float, with_heights: bool, g) -> tuple[np.ndarray, int]:
    """The state vector (layout `step_kernels.STATE_FIELDS`) from PyBullet's raw read.

    raw (13,): `World.read_state`; prev: the previous state vector, or empty (a = ω̇ = 0);
    g: `geometry_record`. The body frame's origin O is the nominal CoM: R = R_in R_inertialᵀ,
    p = c − R p_c, v = v_c − ω × (R p_c), ω_b = Rᵀ ω, a and ω̇ the differences over the step,
    f_b = Rᵀ (a + g e3), v_xy the horizontal speed, and the ground-effect heights against the
    planes (`ground_effect.plane_heights`). Returns (vector, number of unknown heights).
    `step_kernels.body_state` is its compiled twin.
    """
    raw = [float(x) for x in raw]
    Ri = quat_to_matrix((raw[6], raw[3], raw[4], raw[5])).tolist()
    Rn = g["R_inertial"][0].tolist()
    R = [[Ri[i][0] * Rn[j][0] + Ri[i][1] * Rn[j][1] + Ri[i][2] * Rn[j][2] for j in range(3)]
         for i in range(3)]
    c = g["com_offset"][0].tolist()
    rc = [R[i][0] * c[0] + R[i][1] * c[1] + R[i][2] * c[2] for i in range(3)]
    wx, wy, wz = raw[10:13]
    p = [raw[i] - rc[i] for i in range(3)]
    v = [raw[7] - (wy * rc[2] - wz * rc[1]), raw[8] - (wz * rc[0] - wx * rc[2]),
         raw[9] - (wx * rc[1] - wy * rc[0])]
    w = [R[0][i] * wx + R[1][i] * wy + R[2][i] * wz for i in range(3)]
    q = matrix_to_quat(np.array(R)).tolist()
    if len(prev) == 0:
        a, w_dot = [0.0] * 3, [0.0] * 3
    else:
        pv, pw = prev[sk.STATE_SLICES["v"]].tolist(), prev[sk.STATE_SLICES["w"]].tolist()
        a = [(v[i] - pv[i]) / dt for i in range(3)]
        w_dot = [(w[i] - pw[i]) / dt for i in range(3)]
    ax, ay, az = a[0], a[1], a[2] + float(g["gravity"][0])
    f_b = [R[0][i] * ax + R[1][i] * ay + R[2][i] * az for i in range(3)]
    h, known = [math.inf] * 4, [True] * 4
    if with_heights:
        down = [-R[0][2], -R[1][2], -R[2][2]]
        hubs = [[p[i] + R[i][0] * r[0] + R[i][1] * r[1] + R[i][2] * r[2] for i in range(3)]
                for r in g["hubs"][0].tolist()]
        h, known = (x.tolist() for x in ground_effect.plane_heights(hubs, down, g[0]))
    vec = (p + sum(R, []) + q + v + w + a + w_dot + f_b + h + [1.0 if k else 0.0 for k in known]
           + raw[0:3] + [math.sqrt(v[0] * v[0] + v[1] * v[1])])
    return np.array(vec), sum(not k for k in known)


def rotor_wrench_reference(thrust, force_b, torque_b, s: State, hubs_b) -> tuple[list, list]:
    """The step's wrench as one world force at the CoM c and one world torque about it.

    Thrust F_i along body z at hub i, the body force f_b at O and the body torque τ_b:
    F = Σ F_i R e3 + R f_b, τ = R τ_b + (O − c) × R f_b + Σ (hub_i − c) × F_i R e3 (the
    same wrench PyBullet would sum from each force at its point). Compiled in `rotor_step`.
    """
    R, o, com = s.R.tolist(), s.p.tolist(), s.vec[sk.STATE_SLICES["com"]].tolist()
    fb, tb = [float(x) for x in force_b], [float(x) for x in torque_b]
    fw = [R[i][0] * fb[0] + R[i][1] * fb[1] + R[i][2] * fb[2] for i in range(3)]
    tw = [R[i][0] * tb[0] + R[i][1] * tb[1] + R[i][2] * tb[2] for i in range(3)]
    oc = [o[i] - com[i] for i in range(3)]
    F = list(fw)
    T = [tw[0] + (oc[1] * fw[2] - oc[2] * fw[1]), tw[1] + (oc[2] * fw[0] - oc[0] * fw[2]),
         tw[2] + (oc[0] * fw[1] - oc[1] * fw[0])]
    z = [R[0][2], R[1][2], R[2][2]]
    for r, t in zip(hubs_b.tolist(), [float(x) for x in thrust]):
        rx, ry, rz = (oc[i] + R[i][0] * r[0] + R[i][1] * r[1] + R[i][2] * r[2] for i in range(3))
        f0, f1, f2 = z[0] * t, z[1] * t, z[2] * t
        F = [F[0] + f0, F[1] + f1, F[2] + f2]
        T = [T[0] + (ry * f2 - rz * f1), T[1] + (rz * f0 - rx * f2), T[2] + (rx * f1 - ry * f0)]
    return F, T


class VehicleModel:
    def __init__(self, scenario: dict, dt: float = 1e-3):
        self.dt = dt
        self.effects = eff = effects_of(scenario["plant"])
        seeds = np.random.SeedSequence(scenario["seed"]).spawn(6)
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
        self.mag = Magnetometer(params_of(pc, "mag", **({} if eff["imu"] else {"noise": False})), rng[5])
        self.estimator = EstimatorNoise(params_of(pc, "estimator", noise=eff["estimator_noise"]), rng[3])
        self.est_delay = FixedDelay(ESTIMATOR_DELAY if eff["estimator_noise"] else 0.0)
        self.switches = LimitSwitches()
        self.omega = np.zeros(4)
        self.thrust = np.zeros(4)
        self._legs_b = af.leg_positions()
        self._legs_list = np.asarray(self._legs_b, dtype=float).tolist()
        self._hubs_b = af.rotor_positions()
        self._zmp_depth = contact_plane_depth(af)    # the leg plane of Eq. A22, where the feet touch
        pl = self.world.plant                        # the true body, as floats for Eq. A20–A22
        self._zmp_body = (float(pl.mass), np.asarray(pl.inertia, dtype=float).tolist(),
                          np.asarray(pl.com_offset, dtype=float).tolist())
        self.zmp = None
        self.mu_lugre = None
        self._mu_set = None                                # the friction Bullet holds for the body
        self.friction_reach = FRICTION_REACH
        a = self.aero.rec
        a["ge_on"], a["h_floor_over_r"], a["esc_on"] = self.ge.enabled, self.ge.h_floor_over_r, self.esc is not None
        self._no_esc = (np.zeros(1, sk.ESC), np.zeros((4, 2)), np.zeros(1), np.zeros((0, 4)), np.zeros(0))
        self.geometry = geometry_record(self.world, self._hubs_b, self.ge.max_range)
        self._raw = np.empty(13)
        self._no_prev = np.empty(0)
        self.state = self._snapshot(0.0, None)
        self._lugre_rec = None if self.lugre is None else self.lugre.record(self._legs_b, self._t12)
        self._compile()

    def _compile(self) -> None:
        """Run the rotor kernel once on copies, so that its compilation (a few seconds when its
        on-disk cache is cold, as in a fresh clone) happens here and not in the first step."""
        e = self._no_esc if self.esc is None else (
            self.esc.rec, self.esc.hist, self.esc.ar, np.zeros((0, 4)), np.zeros(8))
        sk.rotor_step(np.zeros(4), False, self.state.vec.copy(), *(x.copy() for x in e),
                      self.aero.rec.copy(), self.dt, np.empty(sk.ROTOR_SIZE))
        if self.lugre is not None:
            sk.lugre_bound(self.state.vec.copy(), np.zeros(4), self.lugre.z.copy(),
                           self._lugre_rec.copy(), self.dt)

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
        self._t12 = np.ascontiguousarray(np.column_stack((self._t1, self._t2)))
        self._platform_aabb = pb.getAABB(w.platform, physicsClientId=c)

    # -- state --------------------------------------------------------------------------------
    def _snapshot(self, t: float, prev: State | None) -> State:
        """One state read, converted by the compiled `step_kernels.body_state`
        (twin: `body_state_reference`), and one contact read."""
        w = self.world
        w.read_state(self._raw)
        vec = np.empty(sk.STATE_SIZE)
        unknown = sk.body_state(self._raw, self._no_prev if prev is None else prev.vec, self.dt,
                                self.ge.enabled, self.geometry, vec)
        return State.of(t, vec, unknown, w.contacts)

    def place_on_platform(self, offset_xy=(0.0, 0.0)) -> None:
        self.world.place_on_platform(offset_xy)
        self.state = self._snapshot(self.state.t, None)

    # -- sensors ------------------------------------------------------------------------------
    def sense(self) -> SensorSample:
        """The sample of the current state: delayed, noisy IMU and estimator, switches."""
        s, dt = self.state, self.dt
        f_true = s.f_b                                               # specific force, body
        acc, gyro = self.imu.sample(f_true, s.w, dt)
        pe, ve, qe, we = self.estimator.sample(s.p, s.v, s.q, s.w)
        self.est_delay.push(s.t, (pe, ve, qe, we))
        pe, ve, qe, we = self.est_delay.pop_due(s.t) or self._est_last
        self._est_last = (pe, ve, qe, we)
        p0, p1, p2, p3 = self.switches.update(s.contacts.f_n)
        bits = p0 | p1 << 1 | p2 << 2 | p3 << 3
        mass, inertia, com = self._zmp_body
        self.zmp = true_zmp(mass, inertia, com, s.w, s.w_dot, f_true, self.thrust, self.airframe.arm,
                            self._zmp_depth)
        return SensorSample(int(round(s.t * 1e6)), acc, gyro, pe, qe, ve, we, bits, self.mag.sample(s.R))

    _est_last = (np.zeros(3), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3))

    # -- one physics step ---------------------------------------------------------------------
    def _ray_heights(self, s: State) -> None:
        """The ray cast (the reference) where the planes cannot tell the height for sure."""
        sl = sk.STATE_SLICES
        hubs = s.p + self._hubs_b @ s.R.T
        h = ground_effect.rotor_heights(self.world.cid, hubs, -s.R[:, 2], self.ge.max_range,
                                        collision_filter_mask=~VEHICLE_GROUP)
        known = s.vec[sl["h_known"]] > 0.5
        s.vec[sl["h"]] = np.where(known, s.vec[sl["h"]], h)
        s.vec[sl["h_known"]] = 1.0
        s.unknown_heights = 0

    def step(self, command: np.ndarray, armed: bool) -> None:
        """One 1 ms step: ESC, A15, aero and the world wrench in the compiled
        `step_kernels.rotor_step` (twin: `step_reference`), then the solver step."""
        s = self.state
        if s.unknown_heights:
            self._ray_heights(s)
        e = self.esc
        if e is not None:
            e.prepare(self.dt)
            esc = e.rec, e.hist, e.ar, e.ring, e.normals
        else:
            esc = self._no_esc
        res = np.empty(sk.ROTOR_SIZE)
        sk.rotor_step(np.asarray(command, dtype=float), bool(armed), s.vec, *esc, self.aero.rec,
                      self.dt, res)
        self._advance(s, res)

    def step_reference(self, command: np.ndarray, armed: bool) -> None:
        """`step` in plain Python, the equations of each effect in its readable form."""
        s, dt, af, a = self.state, self.dt, self.airframe, self.aero.rec
        if s.unknown_heights:
            self._ray_heights(s)
        omega_cmd = speed_from_command(command, af) if armed else np.zeros(4)
        if self.esc is not None:
            omega = self.esc.step_reference(omega_cmd, dt)
            omega_dot = self.esc.omega_dot
        else:
            omega, omega_dot = omega_cmd, (omega_cmd - a["omega"][0]) / dt
        a["omega"] = omega
        ge = None
        if self.ge.enabled:
            sl = sk.STATE_SLICES
            ge = ground_effect.thrust_ratio(s.vec[sl["h"]], self.aero.p.radius, a["v_ind"][0],
                                            float(s.vec[sl["v_xy"]][0]), self.ge.h_floor_over_r)
        R, v = s.R.tolist(), s.v.tolist()
        v_body = [R[0][i] * v[0] + R[1][i] * v[1] + R[2][i] * v[2] for i in range(3)]
        r = self.aero.wrench(omega, omega_dot, v_body, s.w, ge)
        a["v_ind"] = r.v_ind
        force, torque = rotor_wrench_reference(r.thrust, r.force_body, r.torque_body, s, self._hubs_b)
        self._advance(s, np.concatenate([omega, omega_dot, r.thrust, r.v_ind, force, torque]))

    def _advance(self, s: State, res: np.ndarray) -> None:
        """Apply the step's wrench (`res`, layout `step_kernels.ROTOR_FIELDS`), step the solver,
        read the new state, and set the next step's friction bound."""
        out = sk.ROTOR_SLICES
        self.omega, self.thrust = res[out["omega"]], res[out["thrust"]]
        world = self.world
        world.apply_wrench(res[out["force"]].tolist(), res[out["torque"]].tolist(),
                           s.vec[sk.STATE_SLICES["com"]].tolist(), s.R, self._raw[10:13].tolist())
        if self.lugre is not None:
            self._sync_friction()
        world.step()
        self.state = self._snapshot(s.t + self.dt, s)
        if self.lugre is not None:
            self._apply_lugre(self.state)

    def _apply_lugre(self, s: State) -> None:
        """Eq. 4 sets the friction bound of the next LCP solve (compiled: `step_kernels.lugre_bound`,
        twin of `_apply_lugre_reference`).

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
        self.mu_lugre = sk.lugre_bound(s.vec, s.contacts.f_platform, self.lugre.z, self._lugre_rec,
                                       self.dt)

    def _sync_friction(self) -> None:
        """Hand the LuGre bound to Bullet before a solve that may use it: only when it changed
        since it was last set, and only when the vehicle's AABB is within `friction_reach` of
        the platform's AABB or the ground (farther, the next solve has no contact, so it does
        not read the body's friction; the bound is set on the first step that comes near)."""
        mu = self.mu_lugre
        if mu is None or mu == self._mu_set:
            return
        w = self.world
        lo, hi = pb.getAABB(w.body, physicsClientId=w.cid)
        m = self.friction_reach
        plo, phi = self._platform_aabb
        near = lo[2] < m or all(lo[k] < phi[k] + m and hi[k] > plo[k] - m for k in range(3))
        if near:
            pb.changeDynamics(w.body, -1, lateralFriction=mu, physicsClientId=w.cid)
            self._mu_set = mu

    def _apply_lugre_reference(self, s: State) -> float:
        """`_apply_lugre` in plain Python (the bound; Bullet is not told): each foot's velocity
        v + ω × (f_i − p) in the platform's tangent basis (t1, t2), Eq. 4 on the bristles
        (`LuGre.step_list`), and μ = Σ λ_t,i / Σ λ_n,i over the loaded feet, capped by the
        Coulomb ceiling; with no foot loaded, the bound a fresh bristle (ζ = 0) meets."""
        R, (wx, wy, wz) = s.R.tolist(), s.w.tolist()
        ox, oy, oz = (r[0] * wx + r[1] * wy + r[2] * wz for r in R)     # ω in the world frame
        vx, vy, vz = s.v.tolist()
        (t10, t20), (t11, t21), (t12, t22) = self._t12.tolist()
        v_t = []
        for lx, ly, lz in self._legs_list:
            rx, ry, rz = (r[0] * lx + r[1] * ly + r[2] * lz for r in R)   # f_i − p = R l_i
            cx, cy, cz = vx + (oy * rz - oz * ry), vy + (oz * rx - ox * rz), vz + (ox * ry - oy * rx)
            v_t.append((cx * t10 + cy * t11 + cz * t12, cx * t20 + cy * t21 + cz * t22))
        f_n = s.contacts.f_platform.tolist()               # λ_n,i of the last solve [N]
        f_t = self.lugre.step_list(v_t, f_n, self.dt)      # unloaded feet: ζ_i = 0, no force
        p = self.lugre.p
        norm = [math.sqrt(x * x + y * y) for x, y in v_t]
        loaded = [i for i in range(4) if f_n[i] > 0.0]
        if loaded:
            load = ft = speed = 0.0
            for i in loaded:
                load += f_n[i]
                ft += math.sqrt(f_t[i][0] * f_t[i][0] + f_t[i][1] * f_t[i][1])
                speed = max(speed, norm[i])
            return min(ft / load, self._mu_cap(speed))
        speed = max(0.0, *norm)                            # the next touch meets ζ = 0
        return min(self._mu_cap(speed), (p.sigma1 + p.sigma2) * speed)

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
