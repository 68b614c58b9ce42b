"""The outcome of a landing, decided from ground truth (§3.1.1, §3.1.2).

One judge, fed one truth sample per physics step, used in two places: the vehicle process
ends an episode with it, and `gcs score` replays a log through it, so a flight and its replay
always agree.

- impact: the first step on which a foot touches the platform;
- failure: tilt over 120° (q_x² + q_y² > 0.75), or separation from the platform: the
  vehicle touches the ground plane, or has no platform contact for `separation_s` after impact;
- stabilised: speed below `settle_speed` and body rates below `settle_rate` for
  `settle_hold_s` on the platform; the stabilisation time is the start of that window;
- no stabilisation within `horizon_s` after impact is an "unsettled" failure (§3.1.1: success
  requires arresting the drift within the 30 s horizon);
- before impact (ours): no touchdown by `max_flight_s`, a "crash" onto the ground, or a
  "flyaway" more than `max_range_m` from where the flight started (a diverging controller
  climbs away; without it the flight ran to `max_flight_s`, a minute and a half of wall time).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

TILT_LIMIT = 0.75   # q_x^2 + q_y^2 at 120° of tilt


@dataclass
class Rules:
    horizon_s: float = 30.0
    settle_speed: float = 0.02
    settle_rate: float = 0.05
    settle_hold_s: float = 2.0
    separation_s: float = 1.0
    max_flight_s: float = 120.0
    max_range_m: float = 50.0

    @classmethod
    def from_episode(cls, ep: dict) -> "Rules":
        known = {k: ep[k] for k in ("horizon_s", "settle_speed", "settle_rate", "settle_hold_s",
                                    "max_flight_s", "max_range_m") if k in ep}
        return cls(**known)


@dataclass
class Outcome:
    done: bool = False
    success: bool = False
    reason: str = ""   # settled | tilt | separation | unsettled | no_touchdown | crash | flyaway
    t_impact: float | None = None
    p_impact: list | None = None
    v_impact: list | None = None
    t_end: float | None = None
    t_stab: float | None = None      # stabilisation time after impact [s]
    drift: float | None = None       # planar drift from impact to rest [m]

    def to_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass
class Judge:
    rules: Rules = field(default_factory=Rules)
    out: Outcome = field(default_factory=Outcome)
    _calm_since: float | None = None
    _calm_p: list | None = None
    _last_contact: float | None = None
    _airborne: bool = False
    _air_since: float | None = None
    _home: tuple | None = None

    def feed(self, t: float, p, q, v, w, on_platform: int, on_ground: bool,
             body_contact: bool = False) -> Outcome:
        o, r = self.out, self.rules
        if o.done:
            return o
        if o.t_impact is None:
            if on_ground or on_platform or body_contact:
                self._air_since = None
            elif self._air_since is None:
                self._air_since = t
            elif t - self._air_since > 0.2:
                self._airborne = True          # a take-off, not a contact-detection blink
            if on_platform:
                o.t_impact, o.p_impact, o.v_impact = t, list(p), list(v)
                self._last_contact = t
            elif self._airborne and (on_ground or body_contact):
                return self._end(t, False, "crash")
            elif t > r.max_flight_s:
                return self._end(t, False, "no_touchdown")
            h = self._home
            if h is None:
                self._home = (p[0], p[1], p[2])
            else:
                dx, dy, dz = p[0] - h[0], p[1] - h[1], p[2] - h[2]
                if dx * dx + dy * dy + dz * dz > r.max_range_m * r.max_range_m:
                    return self._end(t, False, "flyaway")
            return o
        if q[1] * q[1] + q[2] * q[2] > TILT_LIMIT:
            return self._end(t, False, "tilt")
        if on_ground:
            return self._end(t, False, "separation")
        if on_platform:
            self._last_contact = t
        elif t - self._last_contact > r.separation_s:
            return self._end(t, False, "separation")
        speed = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
        rate = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
        if on_platform and speed < r.settle_speed and rate < r.settle_rate:
            if self._calm_since is None:
                self._calm_since, self._calm_p = t, list(p)
            elif t - self._calm_since >= r.settle_hold_s:
                o.t_stab = self._calm_since - o.t_impact
                o.drift = math.hypot(self._calm_p[0] - o.p_impact[0], self._calm_p[1] - o.p_impact[1])
                return self._end(t, True, "settled")
        else:
            self._calm_since = None
        if t - o.t_impact >= r.horizon_s:
            return self._end(t, False, "unsettled")
        return o

    def _end(self, t: float, success: bool, reason: str) -> Outcome:
        o = self.out
        o.done, o.success, o.reason, o.t_end = True, success, reason, t
        return o


J_FAIL = 20_000.0


def penalty(o: Outcome) -> float:
    """Eq. 30: J_succ = 500 min(|d|, 10) + 100 min(max(t, 0), 30); J_fail = 20,000."""
    if not o.success:
        return J_FAIL
    return 500.0 * min(abs(o.drift), 10.0) + 100.0 * min(max(o.t_stab, 0.0), 30.0)
