"""Landing campaigns: a scenario's `[campaign]` axes expanded as a grid, flown unattended.

    [campaign]
    "world.incline_deg"   = [10, 30, 50]                      # a list ...
    "mission.impact_speed" = { start = 0.5, stop = 4.5, num = 5 }   # ... or a linear range
    "controller.variant"  = ["baseline", "proposed"]
    workers = 2                                               # parallel lockstep stacks

Every flight is the scenario with one combination of axis values (the seed stays the
scenario's unless `seed` is an axis, so every controller meets the same plant draw). Flights
run in parallel, one lockstep stack per worker process, each on its own instance's ports; a
worker keeps its stack across its flights and resets it over the bus for each (a fresh stack
only after one failed).
Results go to an SQLite database (embedded, queryable); a campaign that is run again skips the
flights already in it, so an interrupted campaign resumes where it stopped.
"""
from __future__ import annotations

import itertools
import json
import multiprocessing as mp
import os
import sqlite3
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

from landing_contract.mavudp import load_key
from landing_contract.ports import free_instance, release_instance
from landing_contract.scenario import ScenarioError, load, merge, merge_tables

SCHEMA = """
CREATE TABLE IF NOT EXISTS flights (
    key TEXT PRIMARY KEY,          -- JSON of the axis values of this flight
    scenario TEXT NOT NULL,        -- the full scenario flown (JSON)
    success INTEGER, reason TEXT, t_impact REAL, t_stab REAL, drift REAL, J REAL,
    log TEXT, wall_s REAL, sim_s REAL, error TEXT, finished_at TEXT,
    v_impact REAL,                 -- measured impact speed [m/s]
    retried TEXT                   -- why the first attempt failed, if it was flown twice
)"""
COLUMNS = ("key", "scenario", "success", "reason", "t_impact", "t_stab", "drift", "J", "log",
           "wall_s", "sim_s", "error", "finished_at", "v_impact", "retried")


def axes_of(scenario: dict, where: str) -> dict[str, list]:
    camp = {k: v for k, v in scenario.get("campaign", {}).items() if k != "workers"}
    axes = {}
    for key, spec in camp.items():
        if isinstance(spec, dict):
            try:
                values = np.linspace(float(spec["start"]), float(spec["stop"]), int(spec["num"])).tolist()
            except (KeyError, TypeError, ValueError):
                raise ScenarioError(f"{where}: campaign axis '{key}' must be a list or"
                                    " {{ start = .., stop = .., num = .. }}") from None
            values = [round(v, 9) for v in values]
        elif isinstance(spec, list) and spec:
            values = spec
        else:
            raise ScenarioError(f"{where}: campaign axis '{key}' must be a non-empty list or a range table")
        axes[key] = values
    return axes


def override(key: str, value) -> dict:
    """'world.incline_deg', 30 -> {"world": {"incline_deg": 30}}."""
    parts = key.split(".")
    out: dict = {}
    node = out
    for p in parts[:-1]:
        node = node.setdefault(p, {})
    node[parts[-1]] = value
    return out


def expand(scenario: dict, where: str = "campaign") -> list[tuple[dict, dict]]:
    """[(axis values, scenario)] for every point of the grid, each validated before anything flies."""
    axes = axes_of(scenario, where)
    base = {k: v for k, v in scenario.items() if k != "campaign"}
    flights = []
    for combo in itertools.product(*axes.values()):
        point = dict(zip(axes, combo))
        over: dict = {}
        for k, v in point.items():          # one merge: the point is checked whole
            over = merge_tables(over, override(k, v))
        where_point = f"{where} ({', '.join(f'{k} = {v!r}' for k, v in point.items())})"
        flights.append((point, merge(base, over, where_point)))
    return flights


def _die_with(owner: int) -> None:
    """A campaign's worker or helper process: killed by the kernel when the campaign ends, so a
    killed campaign leaves nothing flying (its stacks then end with the worker)."""
    from sitl.stack import die_with_parent
    die_with_parent(owner)


#: a flight whose stack failed is flown once more before it counts as not flown: a lockstep
#: flight is deterministic, so a second attempt gives the flight's own outcome if the first was
#: lost to the machine (seen: both processes of a stack silent for 1.5 s, each reporting the
#: other gone, while a test suite loaded the two cores beside a campaign), and fails the same
#: way if the failure is the flight's
ATTEMPTS = 2


_worker_stack = None          # this worker process's lockstep stack, kept across its flights


def _stack_of_worker(instances, signing_key: str | None = None):
    """The worker's stack: started (paused) at its first flight on an instance it then keeps,
    started again if it died; stopped when the worker exits. `signing_key`: its links sign."""
    global _worker_stack
    from multiprocessing import util

    from sitl.stack import Stack

    st = _worker_stack
    if st is not None and st.dead() is None:
        return st
    if st is not None:
        st.stop()
        inst = st.instance
    else:
        inst = instances.get()
    st = _worker_stack = Stack(inst, "lockstep", paused=True, quiet=True, signing_key=signing_key)
    st.start()
    util.Finalize(st, st.stop, exitpriority=10)
    return st


def _fly(point: dict, scenario: dict, log_dir: str, instances, keep_stack: bool = True,
         signing_key: str | None = None) -> dict:
    from gcs.flight import Flight, FlightError

    first_error = None
    name = "-".join(f"{k.split('.')[-1]}{v}" for k, v in point.items()) + ".mcap"
    for attempt in range(ATTEMPTS):
        try:
            # a failed attempt stops the stack: the next one is flown on a fresh stack
            if keep_stack:
                flight = Flight(scenario, log_dir=log_dir, log_name=name, verbose=False,
                                stack=_stack_of_worker(instances, signing_key), signing_key=signing_key)
            else:                           # a stack of its own, started and stopped
                inst = instances.get()
                flight = Flight(scenario, instance=inst, log_dir=log_dir, log_name=name, verbose=False,
                                signing_key=signing_key)
            try:
                r = flight.run()
            finally:
                if not keep_stack:
                    instances.put(inst)
        except (FlightError, RuntimeError, OSError) as e:
            if attempt + 1 < ATTEMPTS:
                first_error = str(e)
                continue
            return {"success": 0, "reason": "error", "J": None, "error": str(e),
                    "retried": first_error}
        o = r.outcome
        v = None if o.v_impact is None else float(np.linalg.norm(o.v_impact))
        return {"success": int(o.success), "reason": o.reason, "t_impact": o.t_impact,
                "t_stab": o.t_stab, "drift": o.drift, "J": r.J, "log": str(r.log),
                "wall_s": r.wall_s, "sim_s": r.sim_s, "error": None, "v_impact": v,
                "retried": first_error}


class Campaign:
    def __init__(self, path: str | Path, db: str | Path | None = None, workers: int | None = None,
                 log_dir: str | Path = "logs", keep_stacks: bool = True, signing_key: str | None = None):
        """`signing_key`: a key file; every worker's stack and ground station sign with it."""
        if signing_key:
            load_key(signing_key)              # one clear sentence now, before anything flies
        self.signing_key = signing_key
        self.path = Path(path)
        self.scenario = load(self.path)
        self.flights = expand(self.scenario, str(self.path))
        name = self.scenario.get("name") or self.path.stem
        self.db_path = Path(db) if db else Path(log_dir) / "campaigns" / f"{name}.sqlite"
        self.log_dir = Path(log_dir) / "campaigns" / name
        self.workers = workers or int(self.scenario.get("campaign", {}).get("workers", 2))
        self.keep_stacks = keep_stacks

    def connect(self) -> sqlite3.Connection:
        self.db_path.parent.mkdir(parents=True, exist_ok=True)
        con = sqlite3.connect(self.db_path)
        con.execute(SCHEMA)
        have = {row[1] for row in con.execute("PRAGMA table_info(flights)")}
        for col, kind in (("v_impact", "REAL"), ("retried", "TEXT")):
            if col not in have:                     # a database from before the column
                con.execute(f"ALTER TABLE flights ADD COLUMN {col} {kind}")
        return con

    def pending(self, con) -> list[tuple[dict, dict]]:
        done = {row[0] for row in con.execute("SELECT key FROM flights WHERE error IS NULL")}
        return [(p, s) for p, s in self.flights if json.dumps(p, sort_keys=True) not in done]

    def run(self, progress=print, first_instance: int = 60) -> sqlite3.Connection:
        con = self.connect()
        todo = self.pending(con)
        progress(f"campaign {self.path.name}: {len(self.flights)} flights, {len(self.flights) - len(todo)} done,"
                 f" {len(todo)} to fly on {self.workers} worker(s); results in {self.db_path}")
        if not todo:
            return con
        ctx = mp.get_context("spawn")
        from multiprocessing.managers import SyncManager
        manager = SyncManager(ctx=ctx)
        manager.start(_die_with, (os.getpid(),))      # helpers and workers end with the campaign
        instances = manager.Queue()
        claimed = []                       # free ones only: another campaign or stack may run
        for _ in range(self.workers):
            claimed.append(free_instance(claimed[-1] + 1 if claimed else first_instance))
            instances.put(claimed[-1])
        try:
            t0 = time.monotonic()
            with ProcessPoolExecutor(self.workers, mp_context=ctx, initializer=_die_with,
                                     initargs=(os.getpid(),)) as pool:
                futs = {pool.submit(_fly, p, s, str(self.log_dir), instances, self.keep_stacks,
                                    self.signing_key): (p, s)
                        for p, s in todo}
                for n, fut in enumerate(as_completed(futs), 1):
                    p, s = futs[fut]
                    r = fut.result()
                    con.execute(f"INSERT OR REPLACE INTO flights ({', '.join(COLUMNS)})"
                                f" VALUES ({', '.join('?' * len(COLUMNS))})", (
                        json.dumps(p, sort_keys=True), json.dumps(s), r["success"], r["reason"], r.get("t_impact"),
                        r.get("t_stab"), r.get("drift"), r["J"], r.get("log"), r.get("wall_s"), r.get("sim_s"),
                        r["error"], time.strftime("%Y-%m-%dT%H:%M:%S"), r.get("v_impact"),
                        r.get("retried")))
                    con.commit()
                    j = "-" if r["J"] is None else f"{r['J']:.0f}"
                    progress(f"  [{n}/{len(todo)}] {json.dumps(p)}: {r['reason']} J={j}"
                             + (f" ({r['error']})" if r["error"] else "")
                             + (f" (flown twice; the first attempt: {r['retried']})" if r.get("retried") else "")
                             + f"  {time.monotonic() - t0:.0f} s")
        finally:
            manager.shutdown()
            for n in claimed:
                release_instance(n)
        return con


def column_of(point: dict, scenario: str | None, axis: str) -> str:
    """The column a flight goes in: its value on the column axis, or, where the campaign does
    not vary that key, the flight's own scenario value of it (its controller, say)."""
    if axis in point:
        return str(point[axis])
    try:
        value = json.loads(scenario) if scenario else {}
        for part in axis.split("."):
            value = value[part]
    except (KeyError, TypeError, ValueError):
        return "-"
    return str(value)


def report(con: sqlite3.Connection, col_axis="controller.variant") -> str:
    """A table of outcome, J and measured impact speed per grid point (one row per combination of
    every other axis: incline, speed, seed, ...) and per controller, and the totals."""
    have = {row[1] for row in con.execute("PRAGMA table_info(flights)")}
    v_col = "v_impact" if "v_impact" in have else "NULL"        # databases from before it
    rows = []
    for k, s, reason, J, v, sc in con.execute(
            f"SELECT key, success, reason, J, {v_col}, scenario FROM flights WHERE error IS NULL"):
        p = json.loads(k)
        rows.append((p, s, reason, J, v, column_of(p, sc, col_axis)))
    if not rows:
        return "no flights recorded"
    cols = sorted({c for *_, c in rows})
    first = ("world.incline_deg", "mission.impact_speed", "mission.approach", "world.friction", "seed")
    present = sorted(dict.fromkeys(a for p, *_ in rows for a in p if a != col_axis),
                     key=lambda a: (first.index(a) if a in first else len(first), a))
    grid: dict = {}
    for p, s, reason, J, v, c in rows:
        grid.setdefault(tuple(p.get(a) for a in present), {})[c] = (s, reason, J, v)
    head = " ".join(f"{a.split('.')[-1]:>13s}" for a in present)
    lines = [head + "".join(f" {c:>28s}" for c in cols)]
    for key in sorted(grid, key=lambda k: tuple(float(x) if isinstance(x, (int, float)) else 0 for x in k)):
        cells = []
        for c in cols:
            if c in grid[key]:
                s, reason, J, v = grid[key][c]
                at = "      " if v is None else f" @{v:4.1f}"
                cells.append(f" {('ok ' if s else 'FAIL ') + reason[:9]:>13s} {J:8.0f}{at}")
            else:
                cells.append(f" {'-':>28s}")
        lines.append(" ".join(f"{x:>13}" for x in key) + "".join(cells))
    lines.append("(@ measured impact speed, m/s)")
    lines.append("")
    for c in cols:
        js = [J for p, s, r, J, v, col in rows if col == c]
        ok = sum(s for p, s, r, J, v, col in rows if col == c)
        lines.append(f"{c:>12s}: {ok}/{len(js)} landed, J_total = {sum(js):,.1f}, mean J = {sum(js) / len(js):,.1f}")
    errors = [json.loads(k) for (k,) in
              con.execute("SELECT key FROM flights WHERE error IS NOT NULL")]
    if errors:
        lines.append(f"\n{len(errors)} flight(s) not flown to an outcome (the stack failed; '-'"
                     " above, not in the totals); `gcs campaign` with the same file flies them"
                     " again:")
        lines += [f"  {json.dumps(p, sort_keys=True)}" for p in errors]
    if "retried" in have:
        twice = con.execute("SELECT COUNT(*) FROM flights WHERE error IS NULL AND retried IS NOT NULL"
                            ).fetchone()[0]
        if twice:
            lines.append(f"\n{twice} flight(s) flown twice: the first attempt's stack failed"
                         " (the column 'retried' says why)")
    return "\n".join(lines)
