"""Lockstep flight benchmark: real-time factor and the autopilot's control-cycle time.

    python -m benchmarks.flight [--flights N] [--controller NAME|all] [--incline DEG] [--speed M_S]
                                [--signing-key FILE] [--instance N]

Flies N lockstep landings per controller with `gcs` (real processes, real sockets, full plant,
recording on), and prints per flight: simulated seconds, wall seconds of the flight phase, the
real-time factor, and the autopilot's control-cycle wall time (sample in to command ready),
median and p99, in free flight and in contact (a landing-gear switch pressed), as published
on the bus (link/stats) and recorded in the log. Figures only: nothing here is asserted.
"""
from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from mcap.reader import make_reader

from gcs.flight import Flight
from landing_contract.scenario import defaults, merge


def last_stats(log: Path) -> dict:
    """The autopilot's last link/stats sample (the whole flight's figures); only that channel
    is read (the summary's index), not the log's every message."""
    stats = {}
    with open(log, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = [c.topic for c in summary.channels.values() if c.topic.endswith("/link/stats")] \
            if summary is not None else None
        for _s, _ch, m in reader.iter_messages(topics=topics):
            st = json.loads(m.data)
            if st.get("side") == "autopilot":
                stats = st
    return stats


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flights", type=int, default=1)
    ap.add_argument("--controller", default="baseline")
    ap.add_argument("--incline", type=float, default=10.0)
    ap.add_argument("--speed", type=float, default=1.0)
    ap.add_argument("--friction", default="high")
    ap.add_argument("--signing-key", metavar="FILE", help="sign the stack's links (MAVLink 2 signing)")
    ap.add_argument("--instance", type=int, help="stack instance (default: a free one)")
    a = ap.parse_args(argv)
    from autopilot.control import load_variants
    controllers = sorted(load_variants()) if a.controller == "all" else [a.controller]
    print(f"{'controller':>10s} {'flight':>6s} {'sim[s]':>7s} {'wall[s]':>7s} {'RTF':>5s}"
          f" {'free flight p50/p99 [us]':>25s} {'contact p50/p99 [us]':>21s}  outcome")
    summary = []
    with tempfile.TemporaryDirectory() as tmp:
        for ctl in controllers:
            rtfs = []
            for i in range(a.flights):
                sc = merge(defaults(), {"world": {"incline_deg": a.incline, "friction": a.friction},
                                        "mission": {"impact_speed": a.speed},
                                        "controller": {"variant": ctl}, "seed": i})
                r = Flight(sc, log_dir=tmp, log_name=f"bench-{ctl}-{i}.mcap", verbose=False,
                           signing_key=a.signing_key, instance=a.instance).run()
                st = last_stats(r.log)
                rtfs.append(r.rtf)
                fl = f"{st.get('cycle_us_p50_flight', 0):.1f} / {st.get('cycle_us_p99_flight', 0):.1f}"
                co = f"{st.get('cycle_us_p50_contact', 0):.1f} / {st.get('cycle_us_p99_contact', 0):.1f}"
                print(f"{ctl:>10s} {i:6d} {r.sim_s:7.2f} {r.wall_s:7.2f} {r.rtf:5.2f} {fl:>25s} {co:>21s}  {r.outcome.reason}")
            summary.append((ctl, sum(rtfs) / len(rtfs)))
    for ctl, rtf in summary:
        print(f"{ctl}: mean real-time factor {rtf:.2f} (simulated s per wall s) over {a.flights} flight(s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
