"""The PyBullet world: ground, the inclined finite platform, the quadrotor rigid body.

The world composes the physics effects; it owns none of their mathematics. Conventions: world z
up (x north, y west), body FLU with its origin at the nominal CoM (the airframe's geometric
centre, `Airframe.rotor_positions()`), legs `Airframe.leg_positions()` below the rotors.

Solver (§3.1.1, Table 1): fixed 1 ms step, Dantzig LCP (`CONSTRAINT_SOLVER_LCP_DANTZIG`),
2000 iterations, ERP 0.1, split impulse. Bullet applies split impulse only to maximal-coordinate
rigid bodies (btRigidBody), not to btMultiBody, so the vehicle is created with
`useMaximalCoordinates=True`: one rigid body with a compound collision shape (centre box, the
"+" arms and four foot spheres) so that every solver setting configured here really acts on it.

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
    on_platform: int             # bitmask of legs touching the platform
    on_ground: bool              # anything touches the ground plane
    body_contact: bool           # the airframe (not a foot) touches something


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
            constraintSolverType=pb.CONSTRAINT_SOLVER_LCP_DANTZIG, useSplitImpulse=1,
            splitImpulsePenetrationThreshold=-0.02, erp=0.1, contactERP=0.1, frictionERP=0.1,
            deterministicOverlappingPairs=1, physicsClientId=c)
        surf = SURFACES[self.cfg["friction"]]
        self.surface = surf
        # ground plane, z = 0
        gshape = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=c)
        self.ground = pb.createMultiBody(0, gshape, physicsClientId=c)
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
                                           baseOrientation=self.platform_q, physicsClientId=c)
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
        f_n = np.zeros(4)
        on_platform = 0
        on_ground = False
        body_contact = False
        tol = self.af.leg_radius * 1.5
        for cp in pb.getContactPoints(bodyA=self.body, physicsClientId=self.cid):
            other, pos_a, fn = cp[2], cp[5], cp[9]
            pb_body = R.T @ (np.asarray(pos_a) - p)
            d = np.linalg.norm(self._legs_b - pb_body, axis=1)
            i = int(np.argmin(d))
            is_foot = d[i] < tol
            if other == self.ground:
                on_ground = True
            if not is_foot:
                body_contact = True
                continue
            f_n[i] += fn
            if other == self.platform:
                on_platform |= 1 << i
        return Contacts(f_n, on_platform, on_ground, body_contact)

    # -- stepping -----------------------------------------------------------------------------
    def apply_rotor_wrench(self, thrust: np.ndarray, yaw_torque: np.ndarray, R: np.ndarray,
                           p: np.ndarray, force_b: np.ndarray | None = None,
                           torque_b: np.ndarray | None = None) -> None:
        """Thrust along body +z at each hub; yaw reactions and any extra body torque as a couple."""
        c = self.cid
        z = R[:, 2]
        hubs = p + self._rotors_b @ R.T
        for i in range(4):
            pb.applyExternalForce(self.body, -1, (z * thrust[i]).tolist(), hubs[i].tolist(),
                                  pb.WORLD_FRAME, physicsClientId=c)
        tau_b = np.array([0.0, 0.0, float(np.sum(yaw_torque))])
        if torque_b is not None:
            tau_b = tau_b + torque_b
        pb.applyExternalTorque(self.body, -1, (R @ tau_b).tolist(), pb.WORLD_FRAME, physicsClientId=c)
        if force_b is not None:           # body-frame force at the body origin (drag, flapping)
            pb.applyExternalForce(self.body, -1, (R @ force_b).tolist(), p.tolist(),
                                  pb.WORLD_FRAME, physicsClientId=c)

    def apply_wrench(self, force: list, torque: list, com: list) -> None:
        """A world force at the CoM (`com`, exactly as read: no moment) and a world torque about
        it: the whole wrench of one step in two calls (see plant.rotor_wrench_reference)."""
        pb.applyExternalForce(self.body, -1, force, com, pb.WORLD_FRAME, physicsClientId=self.cid)
        pb.applyExternalTorque(self.body, -1, torque, pb.WORLD_FRAME, physicsClientId=self.cid)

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
