"""Vehicle cost per 1 ms step, with every effect on and with each effect off in turn.

    python -m benchmarks.vehicle_step [--steps N] [--profile]

Runs the vehicle model in-process (the PyBullet world with every plant effect of sitl/plant.py,
sensors included: exactly what the vehicle process does per step, without its sockets), in two
phases: hovering in free flight under a fixed hover command (put back at 3 m, level and at rest,
every HOVER_RESET steps, untimed: with the perturbed CoM an open-loop hover tips over within
about a second, and the vehicle would otherwise spend most of the phase lying on the ground),
and resting in contact on a 20°
high-friction incline under full reverse thrust (the baseline's touchdown command: contacts,
LuGre and ground effect all active). Prints the median and p99 µs per step for each
configuration and its ratio to the all-on cost, then where the all-on contact step's time goes
part by part (each part timed alone on the resting vehicle: the PyBullet calls, the kernels and
the Python effects around them), this machine's pure-Python speed (as benchmarks.control_cycle
prints it, to compare figures across machines) and, with --profile, a cProfile of the step.
Figures only; nothing is asserted.
"""
from __future__ import annotations

import argparse
import cProfile
import io
import math
import pstats
import time

import numpy as np

from landing_contract.airframe import NOMINAL, command_from_speed
from landing_contract.hil import sensor_messages
from landing_contract.mavudp import MavUdp
from landing_contract.scenario import PLANT_EFFECTS, defaults, merge
from sitl import step_kernels as sk
from sitl.plant import State, VehicleModel
from sitl.zmp_truth import true_zmp

from .control_cycle import machine_reference


def scenario(effects: dict) -> dict:
    return merge(defaults(), {"world": {"incline_deg": 20.0}, "plant": {"effects": effects}, "seed": 3})


def hover_command() -> np.ndarray:
    omega = math.sqrt(NOMINAL.mass * 9.81 / 4 / NOMINAL.k_b)
    return command_from_speed(np.full(4, omega), NOMINAL)


HOVER_RESET = 200


def hover_start(m: VehicleModel) -> None:
    """The free-flight phase's start: 3 m over the ground, level and at rest."""
    m.world.set_pose(np.array([0.0, 0.0, 3.0]), np.eye(3))
    m.state = m._snapshot(m.state.t, None)


def run(effects: dict, steps: int, phase: str) -> np.ndarray:
    m = VehicleModel(scenario(effects))
    if phase == "contact":
        m.place_on_platform()
        u = np.full(4, -1.0)
    else:
        hover_start(m)
        u = hover_command()
    for _ in range(50):                       # warm up (Newton-Raphson starts, caches)
        m.sense(), m.step(u, True)
    out = np.empty(steps)
    clock = time.perf_counter
    for k in range(steps):
        if phase != "contact" and k % HOVER_RESET == 0:
            hover_start(m)
        t0 = clock()
        m.sense()
        m.step(u, True)
        out[k] = clock() - t0
    m.close()
    return out * 1e6


def io_cost(steps: int) -> float:
    """MAVLink packing of one step's sensor datagram (the vehicle's per-step wire cost)."""
    m = VehicleModel(scenario({}))
    link = MavUdp.ephemeral(1, 200)
    s = m.sense()
    t0 = time.perf_counter()
    for _ in range(steps):
        link.pack(sensor_messages(s))
    dt = (time.perf_counter() - t0) / steps * 1e6
    link.close(), m.close()
    return dt


def parts(steps: int) -> list[tuple[str, float]]:
    """Median µs of each part of the all-on contact step, each repeated alone on the state of a
    vehicle resting on the incline under full reverse thrust."""
    import pybullet as pb
    m = VehicleModel(scenario({}))
    m.place_on_platform()
    u = np.full(4, -1.0)
    for _ in range(300):
        m.sense(), m.step(u, True)
    s, w = m.state, m.world
    raw, vec, res = np.empty(13), np.empty(sk.STATE_SIZE), np.empty(sk.ROTOR_SIZE)
    esc = m.esc
    com = s.vec[sk.STATE_SLICES["com"]].tolist()
    snap = pb.saveState(physicsClientId=w.cid)
    items = [
        ("stepSimulation (PyBullet)", lambda: (pb.restoreState(snap, physicsClientId=w.cid), w.step())),
        ("  restoreState alone (subtract)", lambda: pb.restoreState(snap, physicsClientId=w.cid)),
        ("state read (2 PyBullet calls)", lambda: w.read_state(raw)),
        ("body_state kernel", lambda: sk.body_state(raw, s.vec, m.dt, True, m.geometry, vec)),
        ("State views", lambda: State.of(s.t, vec, 0, lambda R, p: None)),
        ("contacts() (getContactPoints +)", lambda: w.contacts(s.R, s.p)),
        ("  getContactPoints alone", lambda: pb.getContactPoints(bodyA=w.body, physicsClientId=w.cid)),
        ("ESC draws (prepare)", lambda: esc.prepare(m.dt)),
        ("rotor_step kernel", lambda: (esc.rec.__setitem__("draw_i", 0),  # the same draws again
                                       sk.rotor_step(u, True, s.vec, esc.rec, esc.hist, esc.ar, esc.ring,
                                                     esc.normals, m.aero.rec, m.dt, res))),
        ("apply_wrench (3 PyBullet calls)", lambda: w.apply_wrench(res[16:19].tolist(), res[19:22].tolist(), com, s.R)),
        ("LuGre bound (_apply_lugre)", lambda: m._apply_lugre(s)),
        ("  friction to Bullet (changed)", lambda: (setattr(m, "_mu_set", None), m._sync_friction())),
        ("sense()", m.sense),
        ("  IMU", lambda: m.imu.sample(s.f_b, s.w, m.dt)),
        ("  estimator noise", lambda: m.estimator.sample(s.p, s.v, s.q, s.w)),
        ("  true ZMP", lambda: true_zmp(*m._zmp_body, s.w, s.w_dot, s.f_b, m.thrust,
                                        m.airframe.arm, m.airframe.h_com)),
    ]
    out, clock = [], time.perf_counter
    for label, f in items:
        t = np.empty(steps)
        for k in range(steps):
            t0 = clock()
            f()
            t[k] = clock() - t0
        out.append((label, float(np.median(t)) * 1e6))
    m.close()
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--profile", action="store_true", help="profile the all-on contact phase")
    a = ap.parse_args(argv)
    configs = [("all effects on", {})] + [(f"{name} off", {name: False}) for name, on in PLANT_EFFECTS.items() if on]
    configs.append(("compliant_contact on", {"compliant_contact": True}))
    configs.append(("all effects off", {k: False for k in PLANT_EFFECTS}))
    print(f"{'configuration':28s} {'free flight median/p99 [us]':>28s} {'ratio':>6s} {'contact median/p99 [us]':>25s} {'ratio':>6s}")
    base = {}
    for label, eff in configs:
        row = []
        for phase in ("flight", "contact"):
            us = run(eff, a.steps, phase)
            med, p99 = float(np.median(us)), float(np.percentile(us, 99))
            base.setdefault(phase, med)
            row.append(f"{med:12.1f} / {p99:8.1f}   {med / base[phase]:6.2f}")
        print(f"{label:28s} {row[0]:>36s} {row[1]:>33s}")
    print(f"MAVLink packing of the per-step sensor datagram: {io_cost(a.steps):.1f} us")
    print("\nwhere the all-on contact step's time goes (each part alone, median [us]):")
    for label, us in parts(a.steps):
        print(f"  {label:34s} {us:7.1f}")
    py_ns, np_us = machine_reference()
    print(f"this machine: {py_ns:.1f} ns per pure-Python multiply-add, {np_us:.2f} us per "
          f"30x30 numpy matrix-vector product (to compare figures measured on other machines)")
    if a.profile:
        prof = cProfile.Profile()
        prof.runcall(run, {}, a.steps, "contact")
        buf = io.StringIO()
        pstats.Stats(prof, stream=buf).sort_stats("tottime").print_stats(18)
        print("\nwhere the time goes (all effects on, in contact, cProfile tottime):")
        print("\n".join(buf.getvalue().splitlines()[6:]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
