"""Control-cycle cost in-process: each controller's update() and the loop around it.

    python -m benchmarks.control_cycle [--rounds N] [--controller NAME|all] [--compare DIR]
    python -m benchmarks.control_cycle --record        # re-fly the recorded flights
    python -m benchmarks.control_cycle --check         # does the recording still reproduce?

Replays the sensor stream of real lockstep flights (benchmarks/data/control_cycle.npz: the
HIL_SENSOR and ODOMETRY wire fields and the landing-gear switches of every cycle of the default
landing, 10°, 1 m/s, seed 0, flown by `proposed` and by `baseline`, and the mission each flew)
through the autopilot's own cycle (`autopilot.loop.Autopilot.cycle`: the flight modes replaying
the mission, the controller, the rotor commands, the HIL_ACTUATOR_CONTROLS encoding, the bus
samples encoded as `landing_contract.bus.Publisher` does) with in-process stand-ins for the
sockets and the bus session. `no_nn` and `no_rules` replay the flight of `proposed`, `baseline`
its own. Prints, per controller and phase (free flight / contact: a landing-gear switch
pressed), the median and p99 [µs] of

  update()  the controller alone;
  window    what the loop measures and publishes on link/stats (sample in -> command ready);
  cycle     the whole cycle() call (also encoding and publishing; the GCS link's telemetry
            streams are not in it);

and the HIL decoding of one sensor datagram (pymavlink and `hil.SensorAssembler` before,
`autopilot.hil.SampleDecoder` now). `--compare DIR` loads the `autopilot` package of another
checkout (e.g. an older copy) as well, alternates rounds between the two and prints the ratios,
so both are measured under the same load. Figures only; nothing is asserted.

The replay is open-loop: it measures today's controller only while that controller, fed the
recorded samples, commands what was flown. The recording holds the commands too, and every run
says whether the replay reproduced them; after a controller change it says STALE, and
`--record` re-flies the two flights (a recording made before the change had the replay run the
bounded allocation and OSQP in 90 % of the cycles, which the flight itself did in 18 %).
"""
from __future__ import annotations

import argparse
import gc
import importlib.util
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from landing_contract import bus, hil
from landing_contract.mavlink import incline_landing as d

DATA = Path(__file__).with_name("data") / "control_cycle.npz"
FLIGHTS = ("proposed", "baseline")             # recorded; the other variants fly "proposed"'s
PHASES = ("flight", "contact")
# A replay on another CPU may differ in the last bits (numpy and OpenBLAS pick their kernels by
# CPU); a controller changed since the recording differs by far more than this [N].
REPLAY_TOL_N = 1e-4


def load_autopilot(root: str | None, alias: str):
    """The `autopilot` package (its loop, hil and controllers) of checkout `root` as `alias`
    (None: the one on sys.path)."""
    if root is None:
        import autopilot.control
        import autopilot.loop

        return sys.modules["autopilot"]
    init = Path(root, "autopilot", "__init__.py")
    spec = importlib.util.spec_from_file_location(alias, init, submodule_search_locations=[str(init.parent)])
    pkg = importlib.util.module_from_spec(spec)
    sys.modules[alias] = pkg
    spec.loader.exec_module(pkg)
    for sub in ("control", "loop", "hil"):
        importlib.import_module(f"{alias}.{sub}")
    return pkg


# -- the recorded flights -------------------------------------------------------------------------
def load_flights() -> dict:
    if not DATA.exists():
        raise SystemExit(f"benchmarks.control_cycle: no recorded flights at {DATA}; "
                         f"run `python -m benchmarks.control_cycle --record` once.")
    z = np.load(DATA)
    out = {}
    for name in FLIGHTS:
        out[name] = {k: z[f"{name}_{k}"] for k in ("t_us", "imu", "odo", "switches", "mission", "home")}
        if f"{name}_thrust" in z:                      # the commands flown (recordings since 2026-12)
            out[name]["thrust"] = z[f"{name}_thrust"]
    return out


def samples_of(pkg, flight: dict) -> list:
    """The flight's SensorSamples as the checkout's HIL client hands them to the loop."""
    t_us = flight["t_us"].tolist()
    imu, odo, sw = flight["imu"].tolist(), flight["odo"].tolist(), flight["switches"].tolist()
    mk = getattr(pkg.hil, "_sample", None)
    if mk is not None:
        return [mk(t, tuple(i), (t, *o), s) for t, i, o, s in zip(t_us, imu, odo, sw)]
    asm = hil.SensorAssembler()                        # an older checkout: pymavlink messages
    out = []
    for m in wire_messages(flight):
        s = asm.add(m)
        if s is not None:
            out.append(s)
    return out


def wire_messages(flight: dict) -> list:
    nan21 = [math.nan] + [0.0] * 20
    msgs = []
    for t, i, o, s in zip(flight["t_us"].tolist(), flight["imu"].tolist(), flight["odo"].tolist(),
                          flight["switches"].tolist()):
        msgs += [d.MAVLink_hil_sensor_message(t, *i, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, hil.SENSOR_FIELDS, 0),
                 d.MAVLink_odometry_message(t, d.MAV_FRAME_LOCAL_NED, d.MAV_FRAME_BODY_FRD, *o[:3], o[3:7],
                                            *o[7:], nan21, nan21, 0, d.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100),
                 d.MAVLink_landing_gear_switches_message(t, s)]
    return msgs


def datagrams(flight: dict) -> list[bytes]:
    mav = d.MAVLink(None, srcSystem=hil.SYSTEM, srcComponent=hil.COMP_VEHICLE)
    m = wire_messages(flight)
    return [b"".join(x.pack(mav) for x in m[k:k + 3]) for k in range(0, len(m), 3)]


# -- the loop with in-process stand-ins ----------------------------------------------------------
class _Link:
    """MavUdp without a socket."""

    def __init__(self) -> None:
        self.mav = d.MAVLink(None, srcSystem=hil.SYSTEM, srcComponent=hil.COMP_AUTOPILOT)
        self.frames_out = self.frames_in = 0

    def send(self, msgs, addr) -> bytes:
        self.frames_out += 1
        return b"".join(m.pack(self.mav) for m in msgs)

    def send_raw(self, data, addr) -> None:
        self.frames_out += 1


class _Gcs:
    state: dict = {}
    prearm_pending = False

    def stream(self, t: float) -> None:
        pass


class _Session:
    class _Pub:
        def put(self, payload) -> None:
            pass

    def declare_publisher(self, key, **kw):
        return self._Pub()


def offline_autopilot(pkg, variant: str, flight: dict):
    """`Autopilot` of checkout `pkg` flying `variant` with stand-ins for its links, the mission
    of `flight` loaded, armed and started as the ground station does before a lockstep flight."""
    L = pkg.loop
    ap = L.Autopilot.__new__(L.Autopilot)                 # no sockets: the attributes __init__ sets
    ap.controller = pkg.control.base.REGISTRY[variant]({})
    ap.modes = L.Modes()
    h = pkg.hil.HilClient.__new__(pkg.hil.HilClient)
    h.link, h.vehicle = _Link(), ("127.0.0.1", 9)
    if hasattr(pkg.hil, "ActuatorEncoder"):
        h.encoder = pkg.hil.ActuatorEncoder(h.link.mav)
    ap.hil, ap.gcs = h, _Gcs()
    ap.pub = bus.Publisher(_Session(), 0, "autopilot")
    ap.lockstep = True
    ap.t, ap.t_us_last = 0.0, -1
    ap.cycle_hist = {ph: np.zeros(L.CYCLE_HIST_US, dtype=np.int64) for ph in PHASES}
    ap.cycles, ap._period, ap.missed, ap._stats_next = 0, [], 0, math.inf
    ap._answers = {}                                      # (checkouts since the re-send cache)
    m = ap.modes
    m.s.mission = [pkg.modes.Item(int(r[0]), tuple(r[1:5]), r[5], r[6], r[7]) for r in flight["mission"].tolist()]
    m.arm(True, flight["home"].copy())
    ap.controller.reset()
    m.start_mission(0)
    return ap


def fly(pkg, variant: str, flight: dict, samples: list) -> dict:
    """One replay of the whole flight -> per phase arrays of µs: update, window, cycle."""
    ap = offline_autopilot(pkg, variant, flight)
    ctl = ap.controller
    upd, clock = ctl.update, time.perf_counter
    last = [0.0]

    thrust = []

    def timed_update(x):
        t0 = clock()
        out = upd(x)
        last[0] = clock() - t0
        thrust.append((x.est.t, out.thrust))
        return out

    ctl.update = timed_update
    n = len(samples)
    u_us, c_us, phase = np.zeros(n), np.zeros(n), np.zeros(n, dtype=bool)
    gc.collect()
    for k, s in enumerate(samples):
        t0 = clock()
        ap.cycle(s)
        c_us[k] = clock() - t0
        u_us[k] = last[0]
        phase[k] = s.switches != 0
    hist = ap.cycle_hist
    return {"update": (u_us * 1e6, phase), "cycle": (c_us * 1e6, phase), "window": hist,
            "thrust": thrust}


def replay_check(flight: dict, thrust: list) -> str:
    """Whether the replay commanded what the recorded flight did: a replay is only a measure of
    today's controller if, fed the same samples, it flies the same (a stale recording drives the
    controller open-loop into states the flight never had, e.g. saturated allocations)."""
    rec = flight.get("thrust")
    if rec is None:
        return "the recording has no commands to check against (re-record with --record)"
    by_t = {round(t, 6): F for t, F in thrust}
    dev, worst_t, n = 0.0, None, 0
    for t_us, F in zip(flight["t_us"].tolist(), rec.tolist()):
        mine = by_t.get(round(t_us * 1e-6, 6))
        if mine is None or math.isnan(F[0]):
            continue
        n += 1
        d_max = max(abs(a - b) for a, b in zip(mine, F))
        if d_max > dev:
            dev, worst_t = d_max, t_us * 1e-6
    if n == 0:
        return "no cycle of the replay matches a recorded command (re-record with --record)"
    if dev <= REPLAY_TOL_N:
        return f"replays its recorded flight ({n} cycles, max |ΔF| {dev:.1e} N)"
    return (f"STALE: differs from its recorded flight by up to {dev:.3g} N (first worst at "
            f"t = {worst_t:.3f} s); the controller changed since the recording, so these figures "
            f"are of states it no longer flies: re-record with --record")


def hist_percentile(h: np.ndarray, q: float) -> float:
    n = h.sum()
    return float(np.searchsorted(np.cumsum(h), q / 100.0 * n) + 0.5) if n else 0.0


def decode_cost(pkg, grams: list[bytes]) -> float:
    """µs per sensor datagram: the checkout's HIL client decoding and assembling a sample."""
    clock = time.perf_counter
    if hasattr(pkg.hil, "SampleDecoder"):
        dec = pkg.hil.SampleDecoder()
        out: list = []
        t0 = clock()
        for g in grams:
            dec.add_frames(dec.frames(g), out)
        return (clock() - t0) / len(grams) * 1e6
    mav = d.MAVLink(None)
    mav.robust_parsing = True
    asm = hil.SensorAssembler()
    t0 = clock()
    for g in grams:
        for m in mav.parse_buffer(g) or []:
            asm.add(m)
    return (clock() - t0) / len(grams) * 1e6


def machine_reference(rounds: int = 3) -> tuple[float, float]:
    """This machine's speed at what the cycle is made of, to compare figures across machines:
    (ns per pure-Python float multiply-add in a loop, µs per small numpy call, a 30x30
    matrix-vector product)."""
    clock = time.perf_counter
    best_py = best_np = math.inf
    V, x = np.ones((30, 30)), np.ones(30)
    for _ in range(rounds):
        acc, a, t0 = 0.0, 1.000001, clock()
        for _k in range(200_000):
            acc = acc * a + 1.0
        best_py = min(best_py, (clock() - t0) / 200_000 * 1e9)
        t0 = clock()
        for _k in range(20_000):
            np.dot(x, V)
        best_np = min(best_np, (clock() - t0) / 20_000 * 1e6)
    return best_py, best_np


# -- recording ------------------------------------------------------------------------------------
def record() -> int:
    """Fly the default landing with `proposed` and `baseline` (real stack, lockstep) and store
    their sensor streams (AUTOPILOT_RECORD, see autopilot/__main__.py)."""
    from gcs.flight import Flight
    from landing_contract.scenario import defaults, merge

    arrays = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in FLIGHTS:
            rec = os.path.join(tmp, f"{name}.npz")
            os.environ["AUTOPILOT_RECORD"] = rec
            sc = merge(defaults(), {"world": {"incline_deg": 10.0, "friction": "high"},
                                    "mission": {"impact_speed": 1.0, "approach": "vertical"},
                                    "controller": {"variant": name}, "seed": 0})
            r = Flight(sc, log_dir=tmp, log_name=f"{name}.mcap", verbose=False).run()
            for _ in range(100):                       # the autopilot writes it as it exits
                if os.path.exists(rec):
                    break
                time.sleep(0.1)
            z = np.load(rec)
            print(f"{name}: {r.outcome.reason}, {len(z['t_us'])} cycles")
            arrays.update({f"{name}_{k}": z[k] for k in ("t_us", "imu", "odo", "switches", "mission", "home")})
            cmd = logged_thrust(Path(tmp, f"{name}.mcap"))
            arrays[f"{name}_thrust"] = np.array([cmd.get(round(t * 1e-6, 6), [math.nan] * 4)
                                                 for t in z["t_us"].tolist()], dtype=float)
    del os.environ["AUTOPILOT_RECORD"]
    DATA.parent.mkdir(exist_ok=True)
    np.savez_compressed(DATA, **arrays)
    print(f"wrote {DATA} ({DATA.stat().st_size / 1e6:.2f} MB)")
    return 0


def logged_thrust(log: Path) -> dict[float, list]:
    """t -> thrust_cmd of every autopilot/control sample in a flight's MCAP log."""
    from mcap.reader import make_reader

    out = {}
    with open(log, "rb") as f:
        for _s, ch, m in make_reader(f).iter_messages():
            if ch.topic.endswith("/autopilot/control"):
                s = json.loads(m.data)
                out[round(s["t"], 6)] = s["thrust_cmd"]
    return out


def check() -> int:
    """Replay each recorded flight once with the controller that flew it; 0 if all reproduce."""
    pkg = load_autopilot(None, "autopilot")
    pkg.control.load_variants()
    flights, bad = load_flights(), 0
    for name in FLIGHTS:
        run = fly(pkg, name, flights[name], samples_of(pkg, flights[name]))
        verdict = replay_check(flights[name], run["thrust"])
        bad += not verdict.startswith("replays")
        print(f"replay check, {name}: {verdict}")
    return 1 if bad else 0


# -- main -----------------------------------------------------------------------------------------
def stats(res: list[dict], key: str, ph: str) -> tuple[float, float]:
    if key == "window":
        h = sum(r["window"][ph] for r in res)
        return hist_percentile(h, 50), hist_percentile(h, 99)
    v = np.concatenate([r[key][0][r[key][1] == (ph == "contact")] for r in res])
    return (float(np.median(v)), float(np.percentile(v, 99))) if v.size else (0.0, 0.0)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3, help="replays of each flight per version")
    ap.add_argument("--controller", default="all")
    ap.add_argument("--compare", metavar="DIR", help="another checkout to measure against")
    ap.add_argument("--record", action="store_true", help="re-fly and store the input flights")
    ap.add_argument("--check", action="store_true",
                    help="only replay each recorded flight once; exit 1 unless each reproduces")
    a = ap.parse_args(argv)
    if a.record:
        return record()
    if a.check:
        return check()
    flights = load_flights()
    versions = {"now": load_autopilot(None, "autopilot")}
    if a.compare:
        versions = {"base": load_autopilot(a.compare, "autopilot_base"), **versions}
    names = sorted(versions["now"].control.load_variants())
    for pkg in versions.values():
        pkg.control.load_variants()
    controllers = names if a.controller == "all" else [a.controller]
    samples = {(v, f): samples_of(pkg, flights[f]) for v, pkg in versions.items() for f in FLIGHTS}
    res = {(v, c): [] for v in versions for c in controllers}
    for _ in range(a.rounds):                          # interleaved: both versions see one load
        for c in controllers:
            f = c if c in flights else "proposed"
            for v, pkg in versions.items():
                res[(v, c)].append(fly(pkg, c, flights[f], samples[(v, f)]))
    lengths = ", ".join(f"{f} ({len(flights[f]['t_us'])} cycles)" for f in FLIGHTS)
    print(f"{a.rounds} replay(s) of the flights of {lengths}; [µs] median / p99")
    cols = ("update", "window", "cycle")
    head = f"{'controller':>10s} {'phase':>8s}" + "".join(f" {c + ' ' + v:>20s}" for c in cols for v in versions)
    if a.compare:
        head += "".join(f" {c + ' ratio':>14s}" for c in cols)
    print(head)
    for c in controllers:
        for ph in PHASES:
            row = f"{c:>10s} {ph:>8s}"
            med = {}
            for key in cols:
                for v in versions:
                    p50, p99 = stats(res[(v, c)], key, ph)
                    med[(key, v)] = p50
                    row += f" {p50:9.1f} / {p99:8.1f}"
            if a.compare:
                row += "".join(f" {med[(k, 'now')] / med[(k, 'base')]:14.2f}" if med[(k, 'base')] else f" {'-':>14s}"
                               for k in cols)
            print(row)
    for c in controllers:
        if c in flights:
            print(f"replay check, {c}: {replay_check(flights[c], res[('now', c)][0]['thrust'])}")
    grams = datagrams(flights["proposed"])
    dec = {v: min(decode_cost(pkg, grams) for _ in range(a.rounds)) for v, pkg in versions.items()}
    line = "HIL decoding of one sensor datagram: " + ", ".join(f"{v} {us:.1f} µs" for v, us in dec.items())
    if a.compare:
        line += f" (ratio {dec['now'] / dec['base']:.2f})"
    print(line)
    py_ns, np_us = machine_reference(a.rounds)
    print(f"this machine: {py_ns:.1f} ns per pure-Python multiply-add, {np_us:.2f} µs per "
          f"30x30 numpy matrix-vector product (to compare figures measured on other machines)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
