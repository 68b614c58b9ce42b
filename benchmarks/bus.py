"""Bus and recorder cost: what publishing every channel at 1 kHz costs each process per step,
and how fast the recorder can write it.

    python -m benchmarks.bus [--steps N]

Opens real zenoh sessions on a free instance (the vehicle's, the autopilot's and the recorder's
ports) and a real `Recorder` writing an MCAP file, then publishes N steps of each process's
per-step samples as the processes do (the vehicle: truth, tf, zmp; the autopilot: status,
control; same fields, numpy arrays where the processes have them), as fast as it can. It
prints the publishing cost per step for each process (median and p99 over blocks of 100 steps,
µs) and as a share of the step budgets (vehicle 60 µs, autopilot 30 µs), then how long the
recorder needed to have every sample written: its throughput in simulated seconds per wall
second, i.e. the fastest lockstep flight it keeps up with. Figures only: nothing is asserted.
"""
from __future__ import annotations

import argparse
import multiprocessing as mp
import tempfile
import time
from pathlib import Path

import numpy as np

from gcs.recorder import Recorder
from landing_contract import bus
from landing_contract.ports import Ports, free_instance, release_instance

BUDGET_US = {"vehicle": 60.0, "autopilot": 30.0}


def vehicle_step(pub, t: float, x: dict) -> None:
    """The vehicle's per-step puts (sitl/vehicle.py `publish`), on a drawn state `x`."""
    p, q = x["p"], x["q"]
    pub.put("vehicle/truth", t, {
        "p": p, "q": q, "v": x["v"], "w": x["w"], "omega": x["omega"], "thrust": x["thrust_np"],
        "f_n": x["f_n"], "on_platform": 0, "on_ground": 0, "body_contact": 0})
    pub.put("vehicle/zmp", t, {"x": x["zx"], "y": x["zy"], "f_grf": 0.0, "in_contact": 0})


def autopilot_step(pub, t: float, x: dict) -> None:
    """The autopilot's per-step puts (autopilot/loop.py `cycle`), on drawn values `x`."""
    pub.put("autopilot/status", t, {"armed": True, "mode": "AUTO.MISSION", "controller": "proposed",
                                    "landed": 2})
    pub.put("autopilot/control", t, {
        "thrust_cmd": x["thrust"], "p_ref": x["p_ref"], "v_ref": x["v_ref"], "internals": x["internals"]})


def draws(n: int, rng) -> list[dict]:
    """n sets of per-step values (drawn before the clock starts: the draws are not the cost)."""
    out = []
    for _ in range(n):
        q = rng.normal(size=4)
        out.append({"p": rng.normal(size=3), "q": q / np.linalg.norm(q), "v": rng.normal(size=3),
                    "w": rng.normal(size=3), "omega": rng.normal(size=4), "f_n": np.zeros(4),
                    "zx": float(rng.normal()), "zy": float(rng.normal()),
                    "thrust_np": rng.normal(size=4),
                    "thrust": rng.normal(size=4).tolist(), "p_ref": rng.normal(size=3).tolist(),
                    "v_ref": rng.normal(size=3).tolist(),
                    "internals": {f"k{i}": float(v) for i, v in enumerate(rng.normal(size=24))}})
    return out


def publish(role: str, instance: int, steps: int, out, ready, start) -> None:
    """One process's publishing, in a process of its own (as the vehicle's and autopilot's)."""
    ports = Ports(instance)
    session = bus.open_session(ports, role)
    pub = bus.Publisher(session, ports.instance, role)
    step = vehicle_step if role == "vehicle" else autopilot_step
    pool = draws(100, np.random.default_rng(0))
    step(pub, 0.0, pool[0])                           # declare the publishers first
    ready.put(role)
    start.wait()
    blocks = []
    t0 = time.perf_counter()
    for k in range(1, steps):
        step(pub, k * 1e-3, pool[k % 100])
        if k % 100 == 0:
            t1 = time.perf_counter()
            blocks.append((t1 - t0) / 100 * 1e6)
            t0 = t1
    pub.flush()
    done = time.monotonic()
    pub.close(steps * 1e-3)
    out.put((role, blocks, dict(pub.seq), done))
    session.close()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000)
    a = ap.parse_args(argv)
    inst = free_instance(80)
    ports = Ports(inst)
    with tempfile.TemporaryDirectory() as tmp:
        rec = Recorder(ports, Path(tmp) / "bus.mcap")
        ctx = mp.get_context("spawn")
        q, ready, start = ctx.Queue(), ctx.Queue(), ctx.Event()
        procs = [ctx.Process(target=publish, args=(r, inst, a.steps, q, ready, start))
                 for r in ("vehicle", "autopilot")]
        for pr in procs:
            pr.start()
        for _ in procs:
            ready.get(timeout=60)
        time.sleep(1.0)                                # the sessions meet the recorder
        t0 = time.monotonic()
        start.set()
        out = {}
        for _ in procs:
            role, blocks, seq, done = q.get(timeout=300)
            out[role], out[role + "_done"] = (np.array(blocks), seq), done
        for pr in procs:
            pr.join()
        expected = {k: n for r in ("vehicle", "autopilot") for k, n in out[r][1].items()
                    if not k.endswith("/eos")}
        while any(rec.last_seq.get(k, -1) < n for k, n in expected.items()) and time.monotonic() - t0 < 120:
            time.sleep(0.005)
        t_rec = time.monotonic() - t0
        rec.close()
        size = (Path(tmp) / "bus.mcap").stat().st_size
    release_instance(inst)
    sim = a.steps * 1e-3
    print(f"{a.steps} steps ({sim:.0f} simulated s) of every per-step channel, both processes at once")
    for role in ("vehicle", "autopilot"):
        b = out[role][0]
        p50, p99 = np.percentile(b, 50), np.percentile(b, 99)
        print(f"  {role:9s} publishing: {p50:6.2f} / {p99:6.2f} us per step (median / p99 of 100-step"
              f" blocks) = {100 * p50 / BUDGET_US[role]:.1f} % of its {BUDGET_US[role]:.0f} us step budget")
    pub_wall = max(out["vehicle_done"], out["autopilot_done"]) - t0
    print(f"  published in {pub_wall:.2f} s wall ({sim / pub_wall:.1f}x real time); the recorder had"
          f" every sample written after {t_rec:.2f} s: it keeps up with {sim / t_rec:.1f}x real time"
          f" ({size / 1e6:.1f} MB MCAP, {size / sim / 1e3:.0f} kB per simulated s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
