"""A flight as Foxglove's well-known schemas show it (the Foxglove SDK's `foxglove.messages`):
the 3D scene (ground, the inclined platform, the vehicle's body, arms, legs and rotors, the legs'
contact forces as arrows), the vehicle's FrameTransform, Log entries and the simulated GPS fix.

Used by the recorder (gcs/recorder.py, protobuf in the MCAP with the SDK's schemas) and by the
live server of `sitl up` (gcs/foxglove_live.py, the SDK's WebSocket server). Frames: "world"
(z up, the simulation's), "vehicle" (body FLU at the nominal CoM).
"""
from __future__ import annotations

import math

import numpy as np
from foxglove import messages as fx

from landing_contract.airframe import Airframe

FORCE_SCALE = 0.05           # [m/N] arrow length per newton of leg normal force
SCENE_PERIOD_S = 0.02        # contact arrows at 50 Hz of simulation time
ROTOR_DIAMETER = 0.20        # [m] drawn, 8-inch class propellers
BODY_SIZE = (0.12, 0.12, 0.05)

GREY = fx.Color(r=0.55, g=0.55, b=0.55, a=1.0)
PLATFORM = fx.Color(r=0.85, g=0.65, b=0.30, a=1.0)
BODY = fx.Color(r=0.15, g=0.15, b=0.20, a=1.0)
ROTOR = fx.Color(r=0.20, g=0.60, b=0.95, a=0.6)
LEG = fx.Color(r=0.30, g=0.30, b=0.30, a=1.0)
FORCE = fx.Color(r=0.95, g=0.20, b=0.15, a=1.0)
#: Log levels for MAVLink STATUSTEXT severities 0..7 (EMERGENCY..DEBUG)
SEVERITY = [fx.LogLevel.Fatal, fx.LogLevel.Fatal, fx.LogLevel.Fatal, fx.LogLevel.Error,
            fx.LogLevel.Warning, fx.LogLevel.Info, fx.LogLevel.Info, fx.LogLevel.Debug]


def stamp(t: float) -> fx.Timestamp:
    sec = int(math.floor(t))
    return fx.Timestamp(sec, min(int(round((t - sec) * 1e9)), 999_999_999))


def quat(w: float, x: float, y: float, z: float) -> fx.Quaternion:
    return fx.Quaternion(x=float(x), y=float(y), z=float(z), w=float(w))


def x_to(direction) -> fx.Quaternion:
    """The rotation taking +x (an arrow's axis) onto `direction`."""
    d = np.asarray(direction, dtype=float)
    d = d / np.linalg.norm(d)
    c = float(d[0])
    axis = np.cross([1.0, 0.0, 0.0], d)
    s = float(np.linalg.norm(axis))
    if s < 1e-9:
        return quat(1, 0, 0, 0) if c > 0 else quat(0, 0, 0, 1)
    axis /= s
    half = math.atan2(s, c) / 2
    return quat(math.cos(half), *(axis * math.sin(half)))


def pose(p, q: fx.Quaternion | None = None) -> fx.Pose:
    return fx.Pose(position=fx.Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                   orientation=q or quat(1, 0, 0, 0))


def world_scene(world: dict, t: float) -> fx.SceneUpdate:
    """Ground and platform (world frame), from the vehicle's world description."""
    c = np.array(world["platform_center"])
    top = np.array(world["platform_top_center"])
    thick = 2.0 * float(np.linalg.norm(top - c))
    a = math.radians(world["incline_deg"])                  # pitched by alpha about world y
    lx, ly = world["platform_size"]
    ground = fx.SceneEntity(timestamp=stamp(t), frame_id="world", id="ground", cubes=[
        fx.CubePrimitive(pose=pose((0.0, 0.0, -0.005)), size=fx.Vector3(x=40.0, y=40.0, z=0.01), color=GREY)])
    platform = fx.SceneEntity(timestamp=stamp(t), frame_id="world", id="platform", cubes=[
        fx.CubePrimitive(pose=pose(c, quat(math.cos(a / 2), 0.0, math.sin(a / 2), 0.0)),
                         size=fx.Vector3(x=lx, y=ly, z=thick), color=PLATFORM)],
        metadata=[fx.KeyValuePair(key="incline_deg", value=f"{world['incline_deg']:g}"),
                  fx.KeyValuePair(key="friction", value=str(world["friction"]))])
    return fx.SceneUpdate(entities=[ground, platform])


def vehicle_scene(af: Airframe, t: float) -> fx.SceneUpdate:
    """Body, arms, legs and rotors in the vehicle frame (frame-locked: it moves with the tf)."""
    rotors, feet = af.rotor_positions(), af.leg_positions()
    arm_d = 0.016
    cyl = [fx.CylinderPrimitive(pose=pose((0, 0, 0), quat(math.cos(math.pi / 4), 0, math.sin(math.pi / 4), 0)),
                                size=fx.Vector3(x=arm_d, y=arm_d, z=2 * af.arm), bottom_scale=1, top_scale=1,
                                color=BODY),
           fx.CylinderPrimitive(pose=pose((0, 0, 0), quat(math.cos(math.pi / 4), math.sin(math.pi / 4), 0, 0)),
                                size=fx.Vector3(x=arm_d, y=arm_d, z=2 * af.arm), bottom_scale=1, top_scale=1,
                                color=BODY)]
    for r, f in zip(rotors, feet):
        cyl.append(fx.CylinderPrimitive(pose=pose((r[0], r[1], 0.02)),
                                        size=fx.Vector3(x=ROTOR_DIAMETER, y=ROTOR_DIAMETER, z=0.005),
                                        bottom_scale=1, top_scale=1, color=ROTOR))
        cyl.append(fx.CylinderPrimitive(pose=pose((f[0], f[1], f[2] / 2)),
                                        size=fx.Vector3(x=0.008, y=0.008, z=abs(f[2])),
                                        bottom_scale=1, top_scale=1, color=LEG))
    spheres = [fx.SpherePrimitive(pose=pose(f), size=fx.Vector3(x=2 * af.leg_radius, y=2 * af.leg_radius,
                                                                z=2 * af.leg_radius), color=LEG) for f in feet]
    body = fx.SceneEntity(timestamp=stamp(t), frame_id="vehicle", id="vehicle", frame_locked=True,
                          cubes=[fx.CubePrimitive(pose=pose((0, 0, 0)), size=fx.Vector3(
                              x=BODY_SIZE[0], y=BODY_SIZE[1], z=BODY_SIZE[2]), color=BODY)],
                          cylinders=cyl, spheres=spheres)
    return fx.SceneUpdate(entities=[body])


def rotate(q_wxyz, v) -> np.ndarray:
    w, x, y, z = (float(c) for c in q_wxyz)
    u = np.array([x, y, z])
    v = np.asarray(v, dtype=float)
    return v + 2.0 * np.cross(u, np.cross(u, v) + w * v)


def contact_scene(truth: dict, world: dict, af: Airframe) -> fx.SceneUpdate:
    """Each leg's normal force as an arrow at its foot (world frame), along the surface normal:
    the platform's for a leg on it, the ground's otherwise. No contact: an empty entity."""
    arrows = []
    n_platform = np.array(world["platform_normal"])
    for i, (foot, f) in enumerate(zip(af.leg_positions(), truth["f_n"])):
        if f <= 1e-3:
            continue
        at = np.asarray(truth["p"], dtype=float) + rotate(truth["q"], foot)
        n = n_platform if truth["on_platform"] >> i & 1 else np.array([0.0, 0.0, 1.0])
        length = max(f * FORCE_SCALE, 0.02)
        arrows.append(fx.ArrowPrimitive(pose=pose(at, x_to(n)), shaft_length=0.8 * length,
                                        shaft_diameter=0.012, head_length=0.2 * length,
                                        head_diameter=0.03, color=FORCE))
    return fx.SceneUpdate(entities=[fx.SceneEntity(timestamp=stamp(truth["t"]), frame_id="world",
                                                   id="contact_forces", arrows=arrows)])


def frame_transform(truth: dict) -> fx.FrameTransform:
    """The vehicle's pose in the world of a vehicle/truth sample (q is w, x, y, z there) as
    Foxglove's FrameTransform: the bus carries the pose once, the recorder and the live server
    derive the 3D panel's transform from it."""
    (px, py, pz), (qw, qx, qy, qz) = truth["p"], truth["q"]
    return fx.FrameTransform(timestamp=stamp(truth["t"]), parent_frame_id="world",
                             child_frame_id="vehicle", translation=fx.Vector3(x=px, y=py, z=pz),
                             rotation=fx.Quaternion(x=qx, y=qy, z=qz, w=qw))


def log(t: float, level, message: str, name: str) -> fx.Log:
    return fx.Log(timestamp=stamp(t), level=level, message=message, name=name)


def statustext_log(t: float, severity: int, text: str) -> fx.Log:
    return log(t, SEVERITY[min(max(int(severity), 0), 7)], text, "autopilot")


def episode_log(sample: dict) -> fx.Log:
    ev, info = sample.get("event"), sample.get("info", {})
    if ev == "impact":
        v = info.get("v") or [0.0, 0.0, 0.0]
        text = f"impact at {math.sqrt(sum(c * c for c in v)):.2f} m/s"
    elif ev == "end":
        ok = info.get("success")
        text = f"episode end: {'success' if ok else 'failure'} ({info.get('reason', '')})"
    else:
        w = info.get("world", {})
        text = (f"episode {sample.get('episode')} start: {w.get('incline_deg', '?')}° "
                f"{w.get('friction', '')} incline")
    level = fx.LogLevel.Error if ev == "end" and not info.get("success") else fx.LogLevel.Info
    return log(sample["t"], level, text, "episode")


def location_fix(t: float, gps) -> fx.LocationFix:
    """GPS_RAW_INT (the simulated fix) as a LocationFix; h_acc / v_acc [mm] as its covariance."""
    h, v = gps.h_acc * 1e-3, gps.v_acc * 1e-3
    return fx.LocationFix(timestamp=stamp(t), frame_id="world", latitude=gps.lat * 1e-7,
                          longitude=gps.lon * 1e-7, altitude=gps.alt * 1e-3,
                          position_covariance=[h * h, 0, 0, 0, h * h, 0, 0, 0, v * v],
                          position_covariance_type=fx.LocationFixPositionCovarianceType.DiagonalKnown)


#: topic suffix -> the message class whose SDK schema its channel carries
CHANNELS = {"scene": fx.SceneUpdate, "vehicle/tf": fx.FrameTransform, "log": fx.Log, "gps": fx.LocationFix}
