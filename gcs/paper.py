"""`gcs report DB --paper`: a campaign's figures per controller beside the paper's, as Markdown.

Per controller: landings (success rate), mean and worst J (Eq. 30) and J_total, the measured
impact speed, the failures by reason (tilt = the tip-over of §3.1.1, separation = slid off or
lost the platform, unsettled = no rest within the horizon), settle time and drift of the
landings, and the ZMP estimate error (Table 3: the mean over the flights of each flight's RMSE,
and the worst error of any flight) beside Table 3's figures. Each of the paper's orderings
(§3.1.2, Figs. 4-5, Table 3) whose controllers the campaign flew is then stated with the numbers
and whether it holds in this data.

The ZMP error needs the flight's log (`gcs.score`): it is computed once per log and kept in the
database's table `zmp_scores`.
"""
from __future__ import annotations

import json
import sqlite3
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from .campaign import column_of

ORDER = ("baseline", "no_nn", "no_rules", "proposed")
#: Table 3 (Task 1): mean RMSE and worst error [m] of the ZMP estimate
TABLE3 = {"proposed": (0.1466, 2.8348), "no_rules": (0.1325, 3.5848), "no_nn": (0.1288, 4.0594)}
#: the paper's tasks (§3.1.2) by (friction class, approach)
TASKS = {("high", "vertical"): 1, ("high", "normal"): 2, ("low", "vertical"): 3, ("low", "normal"): 4}
#: Figs. 4-7: J_total per task over the paper's 13 x 21 grid
FIG_J = {
    1: {"baseline": 5373174.3, "no_nn": 3960616.5, "no_rules": 3893482.4, "proposed": 3561785.1},
    2: {"baseline": 13219026.9, "no_nn": 11745780.2, "no_rules": 9112147.0, "proposed": 6936251.2},
    3: {"baseline": 3198607.4, "no_nn": 3639513.4, "no_rules": 4085759.4, "proposed": 4176259.4},
    4: {"baseline": 4575391.2, "no_nn": 4835996.6, "no_rules": 3688971.5, "proposed": 3101938.3},
}
SPREAD = 0.02      # [m] Table 3's spread of mean errors the paper calls negligible (0.018)


@dataclass
class Row:
    task: int | None
    controller: str
    success: bool
    reason: str
    J: float
    v_impact: float | None
    t_stab: float | None
    drift: float | None
    zmp_rmse: float | None
    zmp_max: float | None


def _zmp_of(con: sqlite3.Connection, log: str | None) -> tuple[float | None, float | None]:
    """The flight's (RMSE, worst) ZMP estimate error, scored from its log once and kept."""
    if not log:
        return None, None
    hit = con.execute("SELECT rmse, worst FROM zmp_scores WHERE log = ?", (log,)).fetchone()
    if hit is not None:
        return hit
    if not Path(log).exists():
        return None, None
    from .score import score_log
    s = score_log(log)
    con.execute("INSERT OR REPLACE INTO zmp_scores VALUES (?, ?, ?)", (log, s.zmp_rmse, s.zmp_max))
    con.commit()
    return s.zmp_rmse, s.zmp_max


def rows(con: sqlite3.Connection) -> list[Row]:
    con.execute("CREATE TABLE IF NOT EXISTS zmp_scores (log TEXT PRIMARY KEY, rmse REAL, worst REAL)")
    out = []
    for k, sc, s, reason, J, v, ts, d, log in con.execute(
            "SELECT key, scenario, success, reason, J, v_impact, t_stab, drift, log FROM flights"
            " WHERE error IS NULL ORDER BY key").fetchall():
        scenario = json.loads(sc)
        task = TASKS.get((scenario.get("world", {}).get("friction"), scenario.get("mission", {}).get("approach")))
        out.append(Row(task, column_of(json.loads(k), sc, "controller.variant"), bool(s), reason, J, v, ts, d,
                       *_zmp_of(con, log)))
    return out


def _mean(xs) -> float | None:
    xs = [x for x in xs if x is not None]
    return sum(xs) / len(xs) if xs else None


def _max(xs) -> float | None:
    xs = [x for x in xs if x is not None]
    return max(xs) if xs else None


@dataclass
class Figures:
    n: int
    landed: int
    J_total: float
    J_mean: float
    J_worst: float
    v_impact: float | None
    tilt: int
    separation: int
    unsettled: int
    t_stab: float | None      # mean over the landings [s]
    drift: float | None       # mean over the landings [m]
    drift_max: float | None
    zmp_rmse: float | None    # mean over the flights of each flight's RMSE [m]
    zmp_max: float | None     # worst error of any flight [m]

    @property
    def rate(self) -> float:
        return self.landed / self.n


def figures(rs: list[Row]) -> dict[str, Figures]:
    by: dict[str, list[Row]] = {}
    for r in rs:
        by.setdefault(r.controller, []).append(r)
    out = {}
    for c in sorted(by, key=lambda c: (ORDER.index(c) if c in ORDER else len(ORDER), c)):
        g = by[c]
        ok = [r for r in g if r.success]
        out[c] = Figures(
            len(g), len(ok), sum(r.J for r in g), sum(r.J for r in g) / len(g), max(r.J for r in g),
            _mean(r.v_impact for r in g), sum(r.reason == "tilt" for r in g),
            sum(r.reason == "separation" for r in g), sum(r.reason == "unsettled" for r in g),
            _mean(r.t_stab for r in ok), _mean(r.drift for r in ok), _max(r.drift for r in ok),
            _mean(r.zmp_rmse for r in g), _max(r.zmp_max for r in g))
    return out


def _f(x, spec: str) -> str:
    return "-" if x is None else format(x, spec)


def table(fs: dict[str, Figures]) -> str:
    head = ("| controller | landed | mean J | worst J | J_total | impact [m/s] | tip-overs | separations"
            " | unsettled | settle [s] | drift mean/max [m] | ZMP RMSE [m] | ZMP worst [m] | Table 3 |")
    lines = [head, "|" + "---|" * head.count(" | ") + "---|"]
    for c, f in fs.items():
        t3 = TABLE3.get(c)
        lines.append(
            f"| {c} | {f.landed}/{f.n} ({f.rate:.0%}) | {f.J_mean:,.0f} | {f.J_worst:,.0f} | {f.J_total:,.0f}"
            f" | {_f(f.v_impact, '.2f')} | {f.tilt} | {f.separation} | {f.unsettled} | {_f(f.t_stab, '.2f')}"
            f" | {_f(f.drift, '.3f')}/{_f(f.drift_max, '.3f')} | {_f(f.zmp_rmse, '.3f')} | {_f(f.zmp_max, '.3f')}"
            f" | {'-' if t3 is None else f'{t3[0]:.3f} / {t3[1]:.2f}'} |")
    return "\n".join(lines)


@dataclass
class Ordering:
    claim: str                                   # the paper's ordering, in its words
    source: str                                  # where the paper states it
    needs: tuple[str, ...]                       # the controllers it compares
    test: Callable[[dict[str, Figures]], tuple[bool, str]]   # -> (holds, the numbers)


def _less(metric: str, a: str, b: str, spec: str) -> Callable:
    def test(fs):
        x, y = getattr(fs[a], metric), getattr(fs[b], metric)
        if x is None or y is None:
            return None, f"{metric}: no data"
        rel = f" ({x / y - 1:+.2%})" if y else ""
        return x < y, f"{metric} {a} {x:{spec}} vs {b} {y:{spec}}{rel}"
    return test


def _fewer_tilts(a: str, b: str) -> Callable:
    def test(fs):
        return fs[a].tilt < fs[b].tilt, f"tip-overs {a} {fs[a].tilt}/{fs[a].n} vs {b} {fs[b].tilt}/{fs[b].n}"
    return test


def _more_landed(a: str, b: str) -> Callable:
    def test(fs):
        return fs[a].rate > fs[b].rate, f"landed {a} {fs[a].landed}/{fs[a].n} vs {b} {fs[b].landed}/{fs[b].n}"
    return test


def _negligible(fs):
    xs = {c: fs[c].zmp_rmse for c in TABLE3 if c in fs and fs[c].zmp_rmse is not None}
    if len(xs) < 2:
        return None, "mean ZMP RMSE: no data"
    spread = max(xs.values()) - min(xs.values())
    return spread <= SPREAD, (f"spread {spread:.3f} m (negligible: <= {SPREAD} m): "
                              + ", ".join(f"{c} {x:.3f}" for c, x in xs.items()))


def orderings(task: int) -> list[Ordering]:
    """The paper's orderings for one task: its figure's J_total ranking (each neighbour and
    proposed against baseline; compared as mean J, the same ranking on equal grids), the
    envelopes its text claims, and Table 3's error bounds (§3.1.2: the same hierarchy on every task)."""
    fig = f"Fig. {task + 3}"
    js = FIG_J[task]
    rank = sorted(js, key=js.get)
    pairs = list(zip(rank, rank[1:]))
    if ("proposed", "baseline") not in pairs and ("baseline", "proposed") not in pairs:
        pairs.append(("proposed", "baseline") if js["proposed"] < js["baseline"] else ("baseline", "proposed"))
    out = [Ordering(f"{a} has a lower penalty than {b}", f"{fig}, Task {task}: J_total {js[a]:,.0f} < {js[b]:,.0f}",
                    (a, b), _less("J_mean", a, b, ",.0f")) for a, b in pairs]
    if task in (1, 2):
        out += [Ordering("proposed survives more of the grid than baseline",
                         f"{fig} caption; §3.1.2: baseline's envelope collapses", ("proposed", "baseline"),
                         _more_landed("proposed", "baseline")),
                Ordering("proposed survives more of the grid than no_nn",
                         "§3.1.2: no_nn fails widely across steep inclines", ("proposed", "no_nn"),
                         _more_landed("proposed", "no_nn")),
                Ordering("proposed survives more of the grid than no_rules",
                         "§3.1.2: no_rules slips and rolls over", ("proposed", "no_rules"),
                         _more_landed("proposed", "no_rules"))]
    elif task == 3:
        out.append(Ordering("proposed tips over less than baseline (trading rollover for sliding)",
                            "§3.1.2, Task 3", ("proposed", "baseline"), _fewer_tilts("proposed", "baseline")))
    else:
        out.append(Ordering("proposed survives more of the grid than baseline",
                            "§3.1.2, Task 4: baseline's envelope collapses past 5 m/s", ("proposed", "baseline"),
                            _more_landed("proposed", "baseline")))
    out += [Ordering("proposed's worst ZMP estimate error is below no_rules'", "Table 3: 2.8348 < 3.5848 m",
                     ("proposed", "no_rules"), _less("zmp_max", "proposed", "no_rules", ".3f")),
            Ordering("proposed's worst ZMP estimate error is below no_nn's", "Table 3: 2.8348 < 4.0594 m",
                     ("proposed", "no_nn"), _less("zmp_max", "proposed", "no_nn", ".3f")),
            Ordering("the three ZMP controllers' mean ZMP errors differ negligibly",
                     "Table 3: 0.1288-0.1466 m; §3.1.2", ("proposed", "no_rules", "no_nn"), _negligible)]
    return out


def verdicts(fs: dict[str, Figures], task: int) -> list[tuple[Ordering, bool | None, str]]:
    out = []
    for o in orderings(task):
        missing = [c for c in o.needs if c not in fs]
        if missing:
            out.append((o, None, "not flown: " + ", ".join(missing)))
        else:
            out.append((o, *o.test(fs)))
    return out


def paper_report(con: sqlite3.Connection, title: str = "") -> str:
    rs = rows(con)
    if not rs:
        return "no flights recorded"
    lines = []
    for task in sorted({r.task for r in rs}, key=lambda t: (t is None, t or 0)):
        fs = figures([r for r in rs if r.task == task])
        kind = {t: f"{fr} friction, {ap} approach" for (fr, ap), t in TASKS.items()}
        name = f"Task {task} ({kind[task]})" if task else "no task of the paper's"
        lines += [f"### {title}: {name}", "", table(fs), "",
                  "ZMP RMSE: mean over the flights of each flight's RMSE; worst: of any flight (`gcs score`,"
                  " over the samples on which the platform carries load). Table 3: the paper's mean / worst"
                  " (Task 1).", ""]
        if task is None:
            continue
        lines += ["| the paper's ordering | where | verdict | here |", "|---|---|---|---|"]
        for o, holds, numbers in verdicts(fs, task):
            v = "not tested" if holds is None else ("holds" if holds else "does not hold")
            lines.append(f"| {o.claim} | {o.source} | {v} | {numbers} |")
        lines.append("")
    return "\n".join(lines).rstrip("\n")
