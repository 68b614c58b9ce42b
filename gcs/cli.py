"""`gcs land | score`: fly landings and score their logs."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from mcap.exceptions import McapError

from landing_contract.mavudp import SigningKeyError
from landing_contract.ports import PortBusy
from landing_contract.scenario import ScenarioError, defaults, load, merge

from .client import LinkError
from .flight import Flight, FlightError


def integrity_note(ig: dict, connect: bool) -> str:
    """What to say about the log's integrity: nothing when it is whole. Against a running
    `sitl up` the processes go on, so no end-of-stream is expected; gaps still count."""
    lost = ig.get("missing_at_end") or ig.get("sequence_gaps")
    if lost:
        return f"; log integrity: samples lost {json.dumps(lost)}"
    if ig.get("complete") or connect:
        return ""
    ended = set(ig.get("end_of_stream", []))
    missing = sorted({"vehicle", "autopilot"} - ended)
    return "; log integrity: no end of stream from " + ", ".join(missing)


def scenario_from_args(a) -> dict:
    base = load(a.scenario) if a.scenario else defaults()
    over: dict = {"world": {}, "mission": {}, "controller": {}}
    if a.incline is not None:
        over["world"]["incline_deg"] = a.incline
    if a.friction is not None:
        over["world"]["friction"] = a.friction
    if a.speed is not None:
        over["mission"]["impact_speed"] = a.speed
    if a.approach is not None:
        over["mission"]["approach"] = a.approach
    if a.controller is not None:
        over["controller"]["variant"] = a.controller
    if a.param:
        params = {}                       # merged onto the scenario's own parameters
        for kv in a.param:
            k, _, v = kv.partition("=")
            try:
                params[k.strip()] = float(v)
            except ValueError:
                raise ScenarioError(f"--param {kv!r}: expected NAME=NUMBER") from None
        over["controller"]["params"] = params
    if a.seed is not None:
        over["seed"] = a.seed
    return merge(base, over, a.scenario or "command line")


def land(a) -> int:
    try:
        sc = scenario_from_args(a)
        flight = Flight(sc, connect=a.connect, instance=a.instance, log_dir=a.log_dir,
                        signing_key=a.signing_key)
        r = flight.run()
    except (ScenarioError, PortBusy, FlightError, LinkError, SigningKeyError) as e:
        print(f"gcs: {e}", file=sys.stderr)
        log = getattr(locals().get("flight"), "log_path", None)
        if log is not None and Path(log).exists():
            print(f"gcs: the log so far is in {log}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("gcs: interrupted; the log so far was kept", file=sys.stderr)
        return 130
    o = r.outcome
    verdict = "SUCCESS" if o.success else "FAILURE"
    detail = (f"stabilised {o.t_stab:.2f} s after impact, drift {o.drift:.3f} m" if o.success
              else f"reason: {o.reason}")
    print(f"gcs: {verdict} ({detail}); J = {r.J:.1f}")
    print(f"gcs: simulated {r.sim_s:.1f} s in {r.wall_s:.1f} s wall (real-time factor {r.rtf:.2f})"
          + integrity_note(r.integrity, a.connect))
    if sc["mission"]["hold_s"] > 0.0:
        print(hold_note(r.log))
    print(f"gcs: log {r.log}")
    return 0 if a.exit_zero or o.success else 1


def hold_note(log: Path) -> str:
    """One line on a flight's hover hold, from its log (gcs/score.py)."""
    from .score import HOLD_SETTLED_S, score_log
    s = score_log(log)
    if s.hold_rms is None:
        return "gcs: hold: no hold found in the log"
    mass = "" if s.mass_error is None else f", mass estimate {s.mass_error:+.2%}"
    return (f"gcs: hold {s.hold_s:.1f} s: position error {s.hold_rms * 1e3:.1f} mm RMS over its"
            f" last {HOLD_SETTLED_S:g} s{mass}")


def score(a) -> int:
    from .score import print_table, score_log
    scores = []
    for p in a.logs:
        try:
            scores.append(score_log(p))
        except FileNotFoundError:
            print(f"gcs: no such log {p}", file=sys.stderr)
            return 2
        except (KeyError, ValueError, McapError, EOFError) as e:
            print(f"gcs: {p} is not a flight log this tool can read ({e})", file=sys.stderr)
            return 2
    if a.json:
        print(json.dumps([{**s.row(), "salvage": s.salvage} for s in scores], indent=1))
    else:
        print_table(scores)
        for s in scores:
            if s.salvage:
                print(f"gcs: salvaged {s.salvage}; scored what it holds")
    return 0


def salvage(a) -> int:
    from .salvage import main_salvage
    code = 0
    for p in a.logs:
        c, line = main_salvage(p)
        print(line, file=sys.stderr if c else sys.stdout)
        code = max(code, c)
    return code


def campaign(a) -> int:
    from .campaign import Campaign, report
    try:
        c = Campaign(a.scenario, db=a.db, workers=a.workers, log_dir=a.log_dir,
                     signing_key=a.signing_key)
        con = c.run()
    except (ScenarioError, SigningKeyError) as e:
        print(f"gcs: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("gcs: interrupted; finished flights are in the database, run again to resume", file=sys.stderr)
        return 130
    print(report(con))
    return 0


def show_report(a) -> int:
    import sqlite3

    from .campaign import report
    if not Path(a.db).exists():
        print(f"gcs: no such campaign database {a.db}", file=sys.stderr)
        return 2
    con = sqlite3.connect(a.db)
    if a.paper:
        from .paper import paper_report
        print(paper_report(con, Path(a.db).stem))
    else:
        print(report(con))
    if a.svg:
        from .heatmap import heatmap_svg
        try:
            Path(a.svg).write_text(heatmap_svg(con))
        except ValueError as e:
            print(f"gcs: no heatmap: {e}", file=sys.stderr)
            return 2
        except OSError as e:
            print(f"gcs: cannot write {a.svg}: {e.strerror}", file=sys.stderr)
            return 2
        print(f"gcs: heatmaps in {a.svg}")
    return 0


def export_tlog(a) -> int:
    from .tlog import export_tlog as export
    try:
        out, n = export(a.log, a.output)
    except FileNotFoundError:
        print(f"gcs: no such log {a.log}", file=sys.stderr)
        return 2
    except (KeyError, ValueError) as e:
        print(f"gcs: {a.log} is not a flight log this tool can read ({e})", file=sys.stderr)
        return 2
    print(f"gcs: {n} MAVLink frames in {out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="gcs", description=__doc__)
    sub = ap.add_subparsers(dest="cmd", required=True)
    ld = sub.add_parser("land", help="fly one landing on the incline and record it")
    ld.add_argument("--scenario", help="scenario TOML file; flags override it")
    ld.add_argument("--incline", type=float, help="incline angle [deg]")
    ld.add_argument("--speed", type=float, help="impact speed [m/s]")
    ld.add_argument("--approach", choices=("vertical", "normal"))
    ld.add_argument("--friction", choices=("high", "low"))
    ld.add_argument("--controller", help="controller variant (baseline, proposed, no_nn, no_rules)")
    ld.add_argument("--param", action="append", metavar="NAME=VALUE", help="controller parameter override")
    ld.add_argument("--seed", type=int)
    ld.add_argument("--connect", action="store_true", help="fly against a running `sitl up` stack")
    ld.add_argument("--instance", type=int, help="stack instance (default: a free one, or 0 with --connect)")
    ld.add_argument("--log-dir", default="logs")
    ld.add_argument("--signing-key", metavar="FILE", help="sign the GCS link with this key"
                    " (the key of `sitl up --signing-key` with --connect)")
    ld.add_argument("--exit-zero", action="store_true", help="exit 0 whatever the outcome")
    sc = sub.add_parser("score", help="replay logs and score them (Eq. 30)")
    sc.add_argument("logs", nargs="+")
    sc.add_argument("--json", action="store_true")
    sv = sub.add_parser("salvage", help="recover the intact part of a log whose recorder was killed")
    sv.add_argument("logs", nargs="+")
    cp = sub.add_parser("campaign", help="fly a scenario's [campaign] grid, resumable, into SQLite")
    cp.add_argument("scenario")
    cp.add_argument("--workers", type=int, help="parallel lockstep stacks (default: the file's, or 2)")
    cp.add_argument("--db", help="results database (default logs/campaigns/<name>.sqlite)")
    cp.add_argument("--log-dir", default="logs")
    cp.add_argument("--signing-key", metavar="FILE", help="sign every worker's stack and ground"
                    " station with this key (MAVLink 2 signing, GCS and HIL links)")
    rp = sub.add_parser("report", help="print a campaign database's results table")
    rp.add_argument("db")
    rp.add_argument("--svg", metavar="FILE", help="also draw its cumulative-penalty heatmaps "
                    "(incline x impact speed, a panel per controller) into FILE")
    rp.add_argument("--paper", action="store_true", help="print, as Markdown, the figures per controller"
                    " beside the paper's (Table 3, Fig. 4) and whether each of its orderings holds")
    tl = sub.add_parser("export-tlog", help="write a log's GCS-link MAVLink frames as a .tlog (MAVProxy, MAVExplorer)")
    tl.add_argument("log")
    tl.add_argument("-o", "--output", help="the .tlog to write (default: the log's name, .tlog)")
    a = ap.parse_args(argv)
    return {"land": land, "score": score, "salvage": salvage, "campaign": campaign,
            "report": show_report, "export-tlog": export_tlog}[a.cmd](a)


if __name__ == "__main__":
    sys.exit(main())
