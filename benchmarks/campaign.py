"""Campaign throughput: flights per hour, and the paper's whole study projected on this machine.

    python -m benchmarks.campaign [--flights N] [--workers W] [--seed S] [--fresh-too]

Draws N flights at random (seeded) from the union of the paper's four task grids
(scenarios/paper-task1..4.toml: 4 tasks x 4 controllers x 273 = 4,368 flights), flies them as
one campaign (real stacks, lockstep, recording on) with W workers that keep their stack across
flights, and prints the wall time, flights per hour, the mean simulated seconds per flight and
the projected wall time of the whole study (the sample's wall time per flight x 4,368). With
`--fresh-too` the same flights are flown again with a fresh stack per flight (as before workers
kept their stacks), and the ratio is printed. Figures only: nothing here is asserted.
"""
from __future__ import annotations

import argparse
import random
import tempfile
import time
from pathlib import Path

from gcs.campaign import Campaign, expand
from landing_contract.scenario import load

TASKS = [Path(__file__).resolve().parent.parent / "scenarios" / f"paper-task{i}.toml" for i in (1, 2, 3, 4)]


def study() -> list[tuple[dict, dict]]:
    """Every flight of the paper's study: (axis values with the task's name, scenario)."""
    return [({"task": t.stem, **point}, sc) for t in TASKS for point, sc in expand(load(t), str(t))]


def run(flights: list[tuple[dict, dict]], workers: int, keep: bool, where: Path) -> tuple[float, list]:
    """Fly the flights as one campaign; (wall s, [(sim s, success)])."""
    f = where / ("kept.toml" if keep else "fresh.toml")
    f.write_text(f'name = "{f.stem}"\n[campaign]\nworkers = {workers}\n')
    c = Campaign(f, log_dir=where, workers=workers, keep_stacks=keep)
    c.flights = flights                     # the sample, in place of the file's (empty) grid
    t0 = time.monotonic()
    con = c.run(progress=lambda *_: None)
    wall = time.monotonic() - t0
    return wall, con.execute("SELECT sim_s, success FROM flights").fetchall()


def report(what: str, wall: float, rows: list, total: int) -> float:
    n = len(rows)
    sim = sum(r[0] or 0.0 for r in rows)
    per = wall / n
    print(f"{what}: {n} flights in {wall:.1f} s wall ({sum(r[1] or 0 for r in rows)} landed), "
          f"{3600.0 / per:.0f} flights/h, {sim / n:.1f} simulated s per flight "
          f"(campaign real-time factor {sim / wall:.2f}); the paper's study ({total} flights) "
          f"projects to {per * total / 3600.0:.2f} h")
    return per


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flights", type=int, default=8)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=1, help="which flights are drawn")
    ap.add_argument("--fresh-too", action="store_true", help="also fly them with a stack per flight")
    a = ap.parse_args(argv)
    every = study()
    sample = random.Random(a.seed).sample(every, a.flights)
    print(f"{a.flights} of the study's {len(every)} flights (seed {a.seed}), {a.workers} worker(s)")
    with tempfile.TemporaryDirectory() as tmp:
        wall, rows = run(sample, a.workers, True, Path(tmp))
        kept = report("kept stacks", wall, rows, len(every))
        if a.fresh_too:
            wall, rows = run(sample, a.workers, False, Path(tmp))
            fresh = report("a stack per flight", wall, rows, len(every))
            print(f"kept stacks: {fresh / kept:.2f}x the flights per hour of a stack per flight")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
