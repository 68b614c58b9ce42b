"""Replay logs and score them (§3.1.2, Eq. 30; Table 3) from the MCAP file alone.

The truth channel is fed through the same `landing_contract.outcome.Judge` the vehicle used to
end the flight, with the episode rules stored in the log, so a replay reproduces the flight's
verdict and can re-score old logs under other rules.

ZMP estimate error (Table 3): where the controller published its filtered ZMP estimate
(internals `zmp_x`, `zmp_y`), it is compared with the vehicle's ground-truth ZMP (App. D.1)
passed through an identical FHAN filter (r = 6100, h = 0.127), over the samples after the
impact on which the truth says the platform carries load (`in_contact`: F_grf,z at or above
`landing_contract.bus.ZMP_LOADED_FZ`; nearer 0 N the ZMP of Eq. A22 is no point of the
support): RMSE and worst error of the planar distance. As the estimator's (Alg. 1), the
truth's filter starts at rest on the first loaded sample of each contact.

Hold (a flight whose mission hovers above the platform first, `[mission] hold_s` > 0): the RMS
of the vehicle's true position against the controller's position reference over the last
HOLD_SETTLED_S of the hold, and the mass estimate m̂ at the hold's end against the plant's
drawn mass (§2.3.5: m̂ is locked by then). The hold is the longest stretch of the flight with a
constant position reference before the approach; it starts when the reference arrives, so the
arrival transient is inside it and only its end counts.
"""
from __future__ import annotations

import io
import json
import math
from dataclasses import dataclass
from pathlib import Path

from mcap.reader import make_reader

from landing_contract.fhan import TrackingDifferentiator
from landing_contract.outcome import Judge, Outcome, Rules, penalty


FHAN_R, FHAN_H = 6100.0, 0.127       # Table 1: the ZMP FHAN filter
HOLD_SETTLED_S = 4.0                 # the last seconds of a hold that count as settled


@dataclass
class Score:
    path: Path
    outcome: Outcome
    J: float
    scenario: dict
    zmp_rmse: float | None = None
    zmp_max: float | None = None
    hold: tuple[float, float] | None = None   # the hold's start and end [s] (with `hold_s`)
    hold_rms: float | None = None      # truth p - p_ref, RMS over its settled end [m]
    mass_error: float | None = None    # m̂ / m - 1 at the hold's end
    salvage: str | None = None         # a killed recorder's log: what was recovered

    @property
    def hold_s(self) -> float | None:
        return None if self.hold is None else self.hold[1] - self.hold[0]

    def row(self) -> dict:
        o = self.outcome
        return {"log": str(self.path), "impact_s": o.t_impact, "outcome": "success" if o.success else "failure",
                "reason": o.reason, "t_stab_s": o.t_stab, "drift_m": o.drift, "J": self.J,
                "zmp_rmse_m": self.zmp_rmse, "zmp_max_m": self.zmp_max, "hold_s": self.hold_s,
                "hold_rms_m": self.hold_rms, "mass_error": self.mass_error}


def zmp_error(true_zmp: dict[float, tuple], estimate: dict[float, tuple], t_from: float,
              t_to: float) -> tuple[float | None, float | None]:
    """RMSE and worst planar error of the estimate against the FHAN-filtered truth, over the
    samples (t -> (x, y, loaded)) on which the truth is loaded."""
    td = None
    errs = []
    for t in sorted(true_zmp):
        x, y, loaded = true_zmp[t]
        if not loaded or t < t_from or t > t_to:
            td = None                      # the filters run under load only
            continue
        if td is None:                     # from rest at the first loaded sample
            td = TrackingDifferentiator(FHAN_R, FHAN_H, 1e-3, n=2)
            td.reset([x, y])
        fx = td.step([x, y])[0]
        est = estimate.get(t)
        if est is not None:
            errs.append(math.hypot(fx[0] - est[0], fx[1] - est[1]))
    if not errs:
        return None, None
    return math.sqrt(sum(e * e for e in errs) / len(errs)), max(errs)


def hold_window(t: list[float], p_ref: list[list[float]]) -> tuple[int, int]:
    """Indices [i0, i1) of the longest stretch of a constant position reference."""
    best, start = (0, 0), None
    for i in range(1, len(t) + 1):
        same = i < len(t) and all(abs(a - b) < 1e-9 for a, b in zip(p_ref[i], p_ref[i - 1]))
        if same and start is None:
            start = i - 1
        elif not same and start is not None:
            if i - start > best[1] - best[0]:
                best = (start, i)
            start = None
    return best


def hold_figures(control: list[tuple[float, list[float], float | None]],
                 truth: dict[float, list[float]], mass: float | None,
                 settled_s: float = HOLD_SETTLED_S
                 ) -> tuple[tuple[float, float] | None, float | None, float | None]:
    """((start, end) of the hold [s], RMS of truth p - p_ref over its last `settled_s` [m],
    m̂/m - 1 at its end) from the controller's (t, p_ref, m̂) and the truth's t -> p."""
    t = [c[0] for c in control]
    i0, i1 = hold_window(t, [c[1] for c in control])
    if i1 - i0 < 2:
        return None, None, None
    t0, t1 = t[i0], t[i1 - 1]
    sq = [sum((a - b) ** 2 for a, b in zip(truth[round(tc, 6)], ref))
          for tc, ref, _m in control[i0:i1] if tc >= t1 - settled_s and round(tc, 6) in truth]
    rms = math.sqrt(sum(sq) / len(sq)) if sq else None
    m_hat = control[i1 - 1][2]
    err = m_hat / mass - 1.0 if (m_hat is not None and mass) else None
    return (t0, t1), rms, err


def read_metadata(path) -> dict:
    """name -> the last metadata record of that name (a path or a binary file)."""
    with (open(path, "rb") if isinstance(path, (str, Path)) else path) as f:
        r = make_reader(f)
        out = {}
        for m in r.iter_metadata():
            out[m.name] = dict(m.metadata)
        return out


def _finished(path: Path) -> bool:
    """The file ends with an MCAP footer and magic (a recorder that was killed leaves none)."""
    magic = b"\x89MCAP0\r\n"
    with open(path, "rb") as f:
        if f.read(8) != magic:
            raise ValueError("not an MCAP file")
        f.seek(0, 2)
        if f.tell() < 16:
            return False
        f.seek(-8, 2)
        return f.read(8) == magic


def score_log(path: str | Path, rules: Rules | None = None) -> Score:
    """Replay a log and score it; a log whose recorder was killed is salvaged first (in memory,
    gcs/salvage.py) and what it holds is scored: `Score.salvage` says how much."""
    path = Path(path)
    if not _finished(path):
        from .salvage import salvage_to_memory
        info, buf = salvage_to_memory(path)
        score = _score(path, lambda: io.BytesIO(buf.getvalue()), rules)
        score.salvage = info.summary()
        return score
    return _score(path, lambda: open(path, "rb"), rules)


def _score(path: Path, opener, rules: Rules | None) -> Score:
    meta = read_metadata(opener()).get("flight", {})
    scenario = json.loads(meta["scenario"]) if "scenario" in meta else {}
    if rules is None:
        rules = Rules.from_episode(scenario.get("episode", {}))
    judge = Judge(rules)
    true_zmp: dict[float, tuple] = {}
    estimate: dict[float, tuple] = {}
    hold = scenario.get("mission", {}).get("hold_s", 0.0) > 0.0
    control: list[tuple] = []            # (t, p_ref, m̂) of a flight with a hold
    truth_p: dict[float, list[float]] = {}
    mass = None
    with opener() as f:
        r = make_reader(f)
        for _schema, channel, message in r.iter_messages(log_time_order=True):
            topic = channel.topic
            if topic.endswith("/vehicle/truth"):
                if judge.out.done:
                    continue
                s = json.loads(message.data)
                if hold:
                    truth_p[round(s["t"], 6)] = s["p"]
                judge.feed(s["t"], s["p"], s["q"], s["v"], s["w"], s["on_platform"], bool(s["on_ground"]),
                           bool(s.get("body_contact", 0)))
            elif topic.endswith("/vehicle/zmp"):
                s = json.loads(message.data)
                true_zmp[round(s["t"], 6)] = (s["x"], s["y"], s["in_contact"])
            elif topic.endswith("/autopilot/control"):
                s = json.loads(message.data)
                i = s.get("internals", {})
                if "zmp_x" in i and i.get("contact"):
                    estimate[round(s["t"], 6)] = (i["zmp_x"], i["zmp_y"])
                if hold:
                    control.append((s["t"], s["p_ref"], i.get("m_hat")))
            elif hold and topic.endswith("/vehicle/episode"):
                s = json.loads(message.data)
                if s.get("event") == "start":
                    mass = s.get("info", {}).get("plant", {}).get("draw", {}).get("mass")
    o = judge.out
    if not o.done:
        o.reason = o.reason or "incomplete"
    rmse = worst = None
    if o.t_impact is not None and estimate:
        rmse, worst = zmp_error(true_zmp, estimate, o.t_impact, o.t_end or float("inf"))
    score = Score(path, o, penalty(o) if o.done else penalty(Outcome()), scenario, rmse, worst)
    if hold and o.t_impact is not None:           # the hold is before the approach's impact
        control = [c for c in control if c[0] < o.t_impact]
    if hold and control:
        score.hold, score.hold_rms, score.mass_error = hold_figures(control, truth_p, mass)
    return score


def fmt(x, spec: str) -> str:
    if x is not None:
        return format(x, spec)
    align = "<" if spec.startswith("<") else ">"
    width = "".join(ch for ch in spec.lstrip("<>").split(".")[0] if ch.isdigit())
    return format("-", align + width)


def print_table(scores: list[Score]) -> float:
    w = max([len(s.path.name) for s in scores] + [3])
    holds = any(s.hold_rms is not None for s in scores)
    print(f"{'log':{w}s} {'impact[s]':>9s} {'outcome':>8s} {'reason':>12s} {'t_stab[s]':>9s} {'drift[m]':>8s}"
          f" {'J':>9s} {'ZMP rmse/max [m]':>17s}" + (f" {'hold RMS [mm]':>13s} {'m̂ error':>8s}" if holds else ""))
    total = 0.0
    for s in scores:
        o = s.outcome
        total += s.J
        print(f"{s.path.name:{w}s} {fmt(o.t_impact, '9.3f')} {('success' if o.success else 'failure'):>8s}"
              f" {o.reason:>12s} {fmt(o.t_stab, '9.3f')} {fmt(o.drift, '8.3f')} {s.J:9.1f}"
              f" {fmt(s.zmp_rmse, '8.3f')}/{fmt(s.zmp_max, '<8.3f')}"
              + (f" {fmt(None if s.hold_rms is None else s.hold_rms * 1e3, '13.1f')}"
                 f" {fmt(None if s.mass_error is None else s.mass_error, '+8.2%')}" if holds else ""))
    print(f"J_total = {total:.1f} over {len(scores)} flight(s)")
    return total
