"""Real-time benchmark: does a live stack fly every sample on time, quiet and beside a CPU hog?

    python -m benchmarks.realtime [--hold S] [--controller NAME] [--hog|--both] [--instance N]

Starts `sitl up` (both processes on the wall clock at 1 kHz), flies `gcs land --connect` with a
hover hold of S seconds before the landing (a flight of about S + 15 s), and prints, from the
flight's log: the samples the vehicle sent and the autopilot flew, the samples never flown
(superseded before a cycle), missed deadlines (a gap of more than 2 ms between two cycles), the
loop period's p50/p99/max over the whole flight, the vehicle's steps begun a period late, the
impact speed and the outcome, and the line each process printed about the real-time class it
got. `--hog` runs one CPU-bound process beside the stack, `--both` runs quiet then hog.
Figures only: nothing here is asserted.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from gcs.flight import Flight
from landing_contract.ports import free_instance, release_instance
from landing_contract.scenario import defaults, merge


def read_log(log: Path) -> tuple[list[dict], dict | None]:
    """The autopilot's link/stats samples and the vehicle's episode end event."""
    stats, end = [], None
    with open(log, "rb") as f:
        for _s, ch, m in make_reader(f).iter_messages():
            if ch.topic.endswith("/link/stats"):
                s = json.loads(m.data)
                if s.get("side") == "autopilot":
                    stats.append(s)
            elif ch.topic.endswith("/vehicle/episode"):
                e = json.loads(m.data)
                if e.get("event") == "end":
                    end = e
    return stats, end


def period_figures(stats: list[dict]) -> dict:
    """Whole-flight period distribution from the per-second sparse histograms."""
    hist: dict[int, int] = {}
    for s in stats[1:]:                    # the first covers the time before the flight
        for b, c in s.get("period_hist_us", {}).items():
            hist[int(b)] = hist.get(int(b), 0) + c
    if not hist:
        return {"p50": float("nan"), "p99": float("nan"), "max": float("nan"), "n": 0}
    bins = np.array(sorted(hist))
    cum = np.cumsum([hist[b] for b in bins])
    n = int(cum[-1])

    def q(x):
        return float(bins[np.searchsorted(cum, x * n)] + 5)    # bin centre [us]
    return {"p50": q(0.5), "p99": q(0.99), "max": float(bins[-1] + 5), "n": n}


def stderr_lines(instance: int) -> list[str]:
    from sitl.stack import Stack
    st = Stack(instance)
    out = []
    for name in ("vehicle", "autopilot"):
        try:
            out += [ln for ln in st.errfile(name).read_text().splitlines() if "real time:" in ln]
        except OSError:
            pass
    return out


def fly(controller: str, hold: float, hog: bool, instance: int, log_dir: Path) -> dict:
    up = subprocess.Popen([sys.executable, "-m", "sitl.cli", "up", "--instance", str(instance),
                           "--controller", controller],
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    hogs = []
    try:
        for _ in range(4):
            up.stdout.readline()
        if hog:
            hogs.append(subprocess.Popen([sys.executable, "-c", "while True: pass"]))
        sc = merge(defaults(), {"mission": {"hold_s": hold}, "controller": {"variant": controller}}, "benchmark")
        f = Flight(sc, connect=True, instance=instance, log_dir=log_dir, verbose=False)
        t0 = time.monotonic()
        r = f.run()
        wall = time.monotonic() - t0
        lines = stderr_lines(instance)
    finally:
        for h in hogs:
            h.kill()
            h.wait()
        if up.poll() is None:
            os.killpg(up.pid, signal.SIGINT)
            up.wait(timeout=15)
    stats, end = read_log(r.log)
    first, last = stats[0], stats[-1]
    sent = (end or {}).get("link", {})
    return {
        "controller": controller, "hog": hog, "wall_s": wall, "outcome": r.outcome, "J": r.J,
        "cycles": last["cycles"] - first["cycles"], "received": last["received"] - first["received"],
        "not_flown": last.get("not_flown", 0) - first.get("not_flown", 0),
        "missed": last["missed_deadlines"] - first["missed_deadlines"],
        "period": period_figures(stats), "late_steps": sent.get("late_steps"),
        "rt": lines, "log": r.log}


def report(x: dict) -> None:
    o = x["outcome"]
    what = "with one CPU hog beside the stack" if x["hog"] else "quiet machine"
    print(f"\n{x['controller']}, {what}: {x['wall_s']:.1f} s wall; log {x['log']}")
    for ln in x["rt"]:
        print(f"  {ln}")
    n, rec = x["cycles"], max(x["received"], 1)
    p = x["period"]
    print(f"  samples received {x['received']}, flown {n}, never flown {x['not_flown']} "
          f"({100.0 * x['not_flown'] / rec:.2f} %)")
    print(f"  missed deadlines {x['missed']} ({100.0 * x['missed'] / max(n, 1):.3f} %); "
          f"loop period p50 {p['p50']:.0f} us, p99 {p['p99']:.0f} us, max {p['max']:.0f} us "
          f"over {p['n']} periods")
    if x["late_steps"] is not None:
        print(f"  vehicle steps begun a period late: {x['late_steps']}")
    speed = float(np.linalg.norm(o.v_impact)) if o.v_impact is not None else None
    print(f"  outcome {'SUCCESS' if o.success else 'FAILURE ' + str(o.reason)}, J {x['J']:.1f}"
          + (f", impact {speed:.2f} m/s" if speed is not None else ""))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controller", default="proposed")
    ap.add_argument("--hold", type=float, default=45.0, help="hover hold before the landing [s]")
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--hog", action="store_true", help="one CPU-bound process beside the stack")
    g.add_argument("--both", action="store_true", help="quiet, then with the hog")
    ap.add_argument("--instance", type=int, default=None)
    a = ap.parse_args(argv)
    if a.instance is None:
        instance = free_instance(50)
        release_instance(instance)          # `sitl up` claims it itself
    else:
        instance = a.instance
    runs = [False, True] if a.both else [a.hog]
    with tempfile.TemporaryDirectory() as tmp:
        for hog in runs:
            report(fly(a.controller, a.hold, hog, instance, Path(tmp)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
