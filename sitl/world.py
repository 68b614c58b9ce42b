"""The PyBullet world: ground, the inclined finite platform, the quadrotor rigid body.

The world composes the physics effects; it owns none of their mathematics. Conventions: world z
up (x north, y west), body FLU with its origin at the nominal CoM (the airframe's geometric
centre, `Airframe.rotor_positions()`), legs `Airframe.leg_positions()` below the rotors.

Solver (§3.1.1, Table 1): fixed 1 ms step, Dantzig LCP (`CONSTRAINT_SOLVER_LCP_DANTZIG`),
2000 iterations. Four engine facts (pybullet 3.2.7) decide the rest:

- Bullet's rigid-body contact path, where each contact's first friction direction is its slip
  direction (so the Dantzig friction box |λ_1|, |λ_2| ≤ μλ_n is the isotropic Coulomb limit of
  a sliding contact), takes a contact only when both bodies are btRigidBody. `createMultiBody`
  makes a btMultiBody unless told otherwise, even of a static box, and a contact with one goes
  through the multibody path: fixed friction axes (√2 μ on the diagonal), no split impulse.
  So the vehicle, the platform and the ground are all `useMaximalCoordinates=True`: the vehicle
  one rigid body with a compound shape (centre box, "+" arms, four foot spheres), the others
  static.
- Dantzig pivoting needs a definite MLCP matrix. Four feet on a plane give 12 rows of rank 6;
  without regularisation it fails and Bullet silently solves the step with its sequential-
  impulse fallback instead. A global CFM of 1e-6 (adding 1e-3 to diagonal entries of ~1–10
  kg⁻¹) makes the problem definite, and Dantzig solves every contact step.
- Split impulse is off: Bullet solves its position pass as a second MLCP, on which Dantzig
  fails, so with split impulse every step falls back. Without it the position correction
  ERP·depth/dt is part of the velocity target and leaves the contact as rebound speed, so the
  contact ERP is 0.01 rather than Table 1's 0.1: the rebound stays within 0.01 of e_res up to
  6 m/s, and a penetration is recovered with a 0.1 s time constant.
- The rigid-body friction rows hold the contact velocity without the step's external torque,
  which Bullet adds after the solve: a moment the feet should hold slips them instead. The
  rotor wrench's moment therefore enters as an angular-velocity increment before the step
  (`apply_rotor_wrench`).

PyBullet reports a body's pose at its inertial frame (the true CoM, principal axes); the world
converts to the airframe's geometric frame for everything it publishes.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as pb

from landing_contract.airframe import GRAVITY, Airframe
from landing_contract.linalg import cross3, matrix_to_quat, quat_to_matrix
from landing_contract.scenario import PLATFORM_THICKNESS, platform_center_height

SURFACES = {
    # Table 1 as corrected in shared/spec/PARAMETERS.md
    "high": {"mu_s": 0.85, "mu_k": 0.60, "e_res": 0.20},
    "low": {"mu_s": 0.30, "mu_k": 0.21, "e_res": 0.27},
}
GLOBAL_CFM = 1e-6       # regularises the four-foot MLCP so that Dantzig solves it (see above)
CONTACT_ERP = 0.01      # position correction per step, kept out of the rebound (see above)
SOLVER_RESIDUAL = 1e-10  # should the fallback still run, it iterates to this squared residual


@dataclass
class Plant:
    """The physical vehicle of one flight (what the controller does not know exactly)."""

    airframe: Airframe
    mass: float
    inertia: np.ndarray          # 3x3 about the true CoM, body axes [kg m^2]
    com_offset: np.ndarray       # true CoM in the body frame [m]

    @classmethod
    def nominal(cls, af: Airframe) -> "Plant":
        return cls(af, af.mass, af.inertia.copy(), np.zeros(3))


@dataclass
class Contacts:
    f_n: np.ndarray              # normal force on each leg, from whatever it stands on [N]
    f_platform: np.ndarray       # the part of f_n the platform carries [N]
    on_platform: int             # bitmask of legs with a platform contact in Bullet's list
    on_ground: bool              # anything touches the ground plane
    body_contact: bool           # the airframe (not a foot) touches something


def sort_contacts_reference(points, R: np.ndarray, p: np.ndarray, legs_b: np.ndarray,
                            tol: float, ground: int, platform: int) -> Contacts:
    """Bullet's contact points (getContactPoints rows: [2] the other body, [5] the point on
    the vehicle, [9] the normal force) sorted onto the feet: a point within `tol` of a foot
    centre (body frame) loads the nearest foot; any other point is an airframe contact."""
    legs_b = np.asarray(legs_b, dtype=float)
    f_n = np.zeros(4)
    f_platform = np.zeros(4)
    on_platform = 0
    on_ground = False
    body_contact = False
    for cp in points:
        other, pos_a, fn = cp[2], cp[5], cp[9]
        pb_body = R.T @ (np.asarray(pos_a) - p)
        d = np.linalg.norm(legs_b - pb_body, axis=1)
        i = int(np.argmin(d))
        is_foot = d[i] < tol
        if other == ground:
            on_ground = True
        if not is_foot:
            body_contact = True
            continue
        f_n[i] += fn
        if other == platform:
            on_platform |= 1 << i
            f_platform[i] += fn
    return Contacts(f_n, f_platform, on_platform, on_ground, body_contact)


def sort_contacts(points, R: np.ndarray, p: np.ndarray, legs_b: list, tol: float,
                  ground: int, platform: int) -> Contacts:
    """`sort_contacts_reference` in plain floats (legs_b as nested lists): the same sums of
    the same normal forces in the same order; the nearest foot by squared distance."""
    f_n = [0.0, 0.0, 0.0, 0.0]
    f_pl = [0.0, 0.0, 0.0, 0.0]
    on_platform = 0
    on_ground = False
    body_contact = False
    if points:
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R.tolist()
        px, py, pz = p.tolist()
        tol2 = tol * tol
        for cp in points:
            other, (ax, ay, az), fn = cp[2], cp[5], cp[9]
            dx, dy, dz = ax - px, ay - py, az - pz
            bx = r00 * dx + r10 * dy + r20 * dz              # Rᵀ (a − p)
            by = r01 * dx + r11 * dy + r21 * dz
            bz = r02 * dx + r12 * dy + r22 * dz
            i, d2 = 0, math.inf
            j = 0
            for lx, ly, lz in legs_b:
                ex, ey, ez = lx - bx, ly - by, lz - bz
                e2 = ex * ex + ey * ey + ez * ez
                if e2 < d2:                                  # the first nearest, as argmin
                    i, d2 = j, e2
                j += 1
            if other == ground:
                on_ground = True
            if not d2 < tol2:
                body_contact = True
                continue
            f_n[i] += fn
            if other == platform:
                on_platform |= 1 << i
                f_pl[i] += fn
    return Contacts(np.array(f_n), np.array(f_pl), on_platform, on_ground, body_contact)


def rot(q_xyzw) -> np.ndarray:
    x, y, z, w = q_xyzw
    return quat_to_matrix((w, x, y, z))


class World:
    def __init__(self, world_cfg: dict, plant: Plant, dt: float = 1e-3):
        self.cfg, self.plant, self.dt = world_cfg, plant, dt
        self.af = plant.airframe
        self.cid = pb.connect(pb.DIRECT)
        self._build()

    # -- construction -------------------------------------------------------------------------
    def _build(self) -> None:
        c = self.cid
        pb.resetSimulation(physicsClientId=c)
        pb.setGravity(0, 0, -GRAVITY, physicsClientId=c)
        pb.setPhysicsEngineParameter(
            fixedTimeStep=self.dt, numSubSteps=0, numSolverIterations=2000,
            constraintSolverType=pb.CONSTRAINT_SOLVER_LCP_DANTZIG, globalCFM=GLOBAL_CFM, useSplitImpulse=0,
            erp=0.1, contactERP=CONTACT_ERP, frictionERP=0.1, solverResidualThreshold=SOLVER_RESIDUAL,
            deterministicOverlappingPairs=1, physicsClientId=c)
        surf = SURFACES[self.cfg["friction"]]
        self.surface = surf
        # ground plane, z = 0
        gshape = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=c)
        self.ground = pb.createMultiBody(0, gshape, useMaximalCoordinates=True, physicsClientId=c)
        pb.changeDynamics(self.ground, -1, lateralFriction=1.0, restitution=0.1, physicsClientId=c)
        # the inclined, finite platform: a box pitched by alpha about world y; its surface
        # rises towards -x, so the downhill direction is +x
        a = math.radians(self.cfg["incline_deg"])
        lx, ly = self.cfg["platform_size"]
        pshape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[lx / 2, ly / 2, PLATFORM_THICKNESS / 2],
                                         physicsClientId=c)
        self.platform_q = pb.getQuaternionFromEuler([0.0, a, 0.0])
        self.platform_center = np.array([self.cfg["platform_x"], 0.0, platform_center_height(self.cfg)])
        self.platform = pb.createMultiBody(0, pshape, basePosition=self.platform_center.tolist(),
                                           baseOrientation=self.platform_q, useMaximalCoordinates=True,
                                           physicsClientId=c)
        self.platform_R = rot(self.platform_q)
        self.normal = self.platform_R[:, 2].copy()
        self.top_center = self.platform_center + self.normal * PLATFORM_THICKNESS / 2
        # Bullet multiplies the two bodies' coefficients: the vehicle's are 1.0, so the
        # platform's values are the surface's own (shared/spec/PARAMETERS.md)
        pb.changeDynamics(self.platform, -1, lateralFriction=surf["mu_s"], restitution=surf["e_res"],
                          rollingFriction=0.0, spinningFriction=0.0, physicsClientId=c)
        self._build_vehicle()

    def _build_vehicle(self) -> None:
        c, af, pl = self.cid, self.af, self.plant
        l, r = af.arm, af.leg_radius
        legs = af.leg_positions()
        types = [pb.GEOM_BOX, pb.GEOM_BOX, pb.GEOM_BOX] + [pb.GEOM_SPHERE] * 4
        half = [[0.06, 0.06, 0.03], [l, 0.012, 0.012], [0.012, l, 0.012]] + [[0, 0, 0]] * 4
        radii = [0, 0, 0] + [r] * 4
        pos = [[0, 0, 0]] * 3 + legs.tolist()
        shape = pb.createCollisionShapeArray(shapeTypes=types, halfExtents=half, radii=radii,
                                             collisionFramePositions=pos, physicsClientId=c)
        # principal axes of the true inertia (full 3x3, App. A) -> PyBullet's diagonal + frame
        evals, evecs = np.linalg.eigh(pl.inertia)
        if np.linalg.det(evecs) < 0:
            evecs[:, 0] *= -1
        self._R_inertial = evecs                         # body <- principal
        q_in = _quat_from_matrix(evecs)                  # x, y, z, w
        self.body = pb.createMultiBody(
            baseMass=pl.mass, baseCollisionShapeIndex=shape,
            baseInertialFramePosition=pl.com_offset.tolist(), baseInertialFrameOrientation=q_in,
            basePosition=[0, 0, af.h_com + r], useMaximalCoordinates=True, physicsClientId=c)
        # mass must be passed with the inertia: alone, localInertiaDiagonal zeroes a
        # maximal-coordinate body's mass (pybullet 3.2.7)
        pb.changeDynamics(self.body, -1, mass=pl.mass, localInertiaDiagonal=evals.tolist(), lateralFriction=1.0,
                          restitution=1.0, rollingFriction=0.0, spinningFriction=0.0,
                          linearDamping=0.0, angularDamping=0.0, physicsClientId=c)
        self._legs_b = legs
        self._legs_b_list = np.asarray(legs, dtype=float).tolist()
        self._com_b = np.asarray(pl.com_offset, dtype=float)
        self._inv_inertia_b = np.linalg.inv(pl.inertia)     # about the true CoM, body axes
        self._rotors_b = af.rotor_positions()
        self.t = 0.0

    # -- state --------------------------------------------------------------------------------
    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Geometric origin position and body rotation matrix (body -> world)."""
        com, q_in = pb.getBasePositionAndOrientation(self.body, physicsClientId=self.cid)
        R = rot(q_in) @ self._R_inertial.T
        return np.asarray(com) - R @ self.plant.com_offset, R

    def set_pose(self, p: np.ndarray, R: np.ndarray, v: np.ndarray | None = None) -> None:
        """Place the geometric origin at p with attitude R (at rest unless v is given)."""
        R_in = R @ self._R_inertial
        com = p + R @ self.plant.com_offset
        pb.resetBasePositionAndOrientation(self.body, com.tolist(), _quat_from_matrix(R_in),
                                           physicsClientId=self.cid)
        v = np.zeros(3) if v is None else v
        pb.resetBaseVelocity(self.body, v.tolist(), [0, 0, 0], physicsClientId=self.cid)

    def velocities(self, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Velocity of the geometric origin (world) and body rates (FLU)."""
        v_com, w_world = pb.getBaseVelocity(self.body, physicsClientId=self.cid)
        w_world = np.asarray(w_world)
        v = np.asarray(v_com) - cross3(w_world, R @ self.plant.com_offset)
        return v, R.T @ w_world

    def read_state(self, out: np.ndarray) -> None:
        """The body's raw state in one read of each kind, into out (13,): the CoM [0:3], the
        inertial frame's quaternion (x, y, z, w) [3:7], the CoM's velocity [7:10] and the
        world angular velocity [10:13] (`pose`/`velocities` convert them; so does the plant)."""
        com, q = pb.getBasePositionAndOrientation(self.body, physicsClientId=self.cid)
        v, w = pb.getBaseVelocity(self.body, physicsClientId=self.cid)
        out[:] = com + q + v + w

    def place_on_platform(self, offset_xy=(0.0, 0.0)) -> None:
        """Rest the vehicle on the platform surface, aligned with it (for tests and resets)."""
        R = self.platform_R
        foot_depth = self.af.h_com + self.af.leg_radius
        p = self.top_center + R @ np.array([offset_xy[0], offset_xy[1], 0.0]) + self.normal * foot_depth
        self.set_pose(p, R)

    def contacts(self, R: np.ndarray, p: np.ndarray) -> Contacts:
        """The last solve's contact points sorted onto the feet (`sort_contacts`, plain floats;
        twin: `sort_contacts_reference`)."""
        pts = pb.getContactPoints(bodyA=self.body, physicsClientId=self.cid)
        return sort_contacts(pts, R, p, self._legs_b_list, self.af.leg_radius * 1.5,
                             self.ground, self.platform)

    # -- stepping -----------------------------------------------------------------------------
    def apply_rotor_wrench(self, thrust: np.ndarray, yaw_torque: np.ndarray, R: np.ndarray,
                           p: np.ndarray, force_b: np.ndarray | None = None,
                           torque_b: np.ndarray | None = None) -> None:
        """Thrust along body +z at each hub, yaw reactions, any extra body torque, and a
        body-frame force at the body origin (drag, flapping), for the next step.

        The resultant force acts at the true CoM; its moment about the CoM enters as the
        angular-velocity increment I⁻¹ M dt that Bullet would add itself (semi-implicit Euler),
        but before the solve. Bullet's rigid-body friction rows leave an external torque out of
        the velocity they hold at zero and add it after the solve, so a moment the feet should
        resist (pitch from a CoM offset under reverse thrust, yaw from the rotors) would slip
        them by Δω × r every step: a steady creep of 0.02-0.03 m/s on the platform.
        """
        cx, cy, _ = self._com_b.tolist()
        f_z = float(np.sum(thrust))
        mx = my = 0.0
        for (hx, hy, _), f in zip(self._rotors_b.tolist(), thrust.tolist()):
            mx += (hy - cy) * f                            # (hub − c) × (0, 0, f)
            my -= (hx - cx) * f
        m_b = np.array([mx, my, float(np.sum(yaw_torque))])
        f_b = np.array([0.0, 0.0, f_z])
        if torque_b is not None:
            m_b += torque_b
        if force_b is not None:                            # at the body origin, −c from the CoM
            f_b += force_b
            m_b += cross3(-self._com_b, force_b)
        self.apply_wrench((R @ f_b).tolist(), (R @ m_b).tolist(), (p + R @ self._com_b).tolist(), R)

    def apply_wrench(self, force: list, torque: list, com: list, R: np.ndarray,
                     w: list | None = None) -> None:
        """A world force at the CoM (`com`, exactly as read: no moment) and a world torque about
        it: the whole wrench of one step (see plant.rotor_wrench_reference). The torque enters
        as the angular-velocity increment R I⁻¹ Rᵀ τ dt before the solve, as in
        `apply_rotor_wrench` (why: its docstring): an external torque would creep the feet.
        w: the world angular velocity as last read (`read_state`), or None to read it."""
        c = self.cid
        pb.applyExternalForce(self.body, -1, force, com, pb.WORLD_FRAME, physicsClientId=c)
        if w is None:
            w = pb.getBaseVelocity(self.body, physicsClientId=c)[1]
        dw = R @ (self._inv_inertia_b @ (R.T @ np.asarray(torque))) * self.dt
        pb.resetBaseVelocity(self.body, angularVelocity=[w[0] + dw[0], w[1] + dw[1], w[2] + dw[2]],
                             physicsClientId=c)

    def step(self) -> None:
        pb.stepSimulation(physicsClientId=self.cid)
        self.t += self.dt

    def close(self) -> None:
        try:
            pb.disconnect(physicsClientId=self.cid)
        except pb.error:
            pass

    # -- geometry for the mission -------------------------------------------------------------
    def describe(self) -> dict:
        return {
            "incline_deg": self.cfg["incline_deg"], "friction": self.cfg["friction"],
            "surface": self.surface, "platform_center": self.platform_center.tolist(),
            "platform_top_center": self.top_center.tolist(), "platform_normal": self.normal.tolist(),
            "platform_size": list(self.cfg["platform_size"]),
        }


def _quat_from_matrix(R: np.ndarray) -> list[float]:
    """Rotation matrix -> PyBullet's quaternion order (x, y, z, w)."""
    w, x, y, z = matrix_to_quat(R)
    return [x, y, z, w]
