"""The 1 kHz control loop: the one place that owns the autopilot's time.

Lockstep: exactly one control cycle per sensor sample, stamped with the sample's simulation
time; between samples the loop serves the GCS link. Real time: a 1 kHz wall-clock tick runs the
cycle on the newest sample and measures its own period, jitter and missed deadlines.
"""
from __future__ import annotations

import math
import select
import sys
import time

import numpy as np

from landing_contract import bus, realtime
from landing_contract.airframe import NOMINAL
from landing_contract.hil import SensorSample
from landing_contract.linalg import quat_to_matrix
from landing_contract.ports import Ports

from . import control
from .control.base import REGISTRY, Estimate, Imu, Inputs
from .gcs_link import GcsLink, ParamTable
from .hil import RESET, HilClient, Sample
from .modes import Modes

DT = 1e-3
CYCLE_HIST_US = 20000
ANSWERS_KEPT = 16            # answers kept for re-sent lockstep samples (the vehicle leads by 2)
STALE_US = 100_000           # a sample up to this far back is a late duplicate, not a reset [us]

_K_B, _K_B_REV = NOMINAL.k_b, NOMINAL.k_b_rev
_OMEGA_MAX, _OMEGA_MAX_REV = NOMINAL.omega_max, NOMINAL.omega_max_rev
_SWITCHES = tuple(tuple(bool(b >> i & 1) for i in range(4)) for b in range(16))   # bitmask -> legs
_FLOAT = {float}


def rotor_commands(thrust: list[float]) -> list[float]:
    """Signed rotor thrusts [N] -> HIL_ACTUATOR_CONTROLS commands, the nominal airframe's
    `command_from_speed(speed_from_thrust(F))` (Eq. 2 inverted, Ω / Ω_max of its direction,
    clipped to ±1) on floats: the same operations per rotor, NaN passes as NaN."""
    out = []
    for f in thrust:
        w = math.sqrt(abs(f) / _K_B) if f >= 0.0 else -math.sqrt(abs(f) / _K_B_REV)
        c = w / _OMEGA_MAX if w >= 0.0 else w / _OMEGA_MAX_REV
        out.append(-1.0 if c < -1.0 else (1.0 if c > 1.0 else c))
    return out


class Autopilot:
    def __init__(self, ports: Ports, clock: str, variant: str, params: dict | None = None):
        control.load_variants()
        if variant not in REGISTRY:
            raise ValueError(f"unknown controller {variant!r}; choose one of {', '.join(sorted(REGISTRY))}")
        self.ports, self.lockstep = ports, clock == "lockstep"
        self.controller = REGISTRY[variant](params or {})
        self.modes = Modes()
        self.hil = HilClient(ports)
        self.params = ParamTable(sorted(REGISTRY), lambda: self.controller, self._switch_variant)
        self.gcs = GcsLink(ports, self.modes, self.params)
        self.gcs.on_arm = self._on_arm
        self.gcs.on_disarm = self._on_disarm
        # before its first sample (lockstep, or a real-time world paused before this process
        # heard its reset) an arming is checked on that sample, before the controller runs
        self.gcs.defer_prearm = True
        self.session = bus.open_session(ports, "autopilot")
        self.pub = bus.Publisher(self.session, ports.instance, "autopilot")
        self.t = 0.0
        self.t_us_last = -1
        self._answers: dict[int, bytes] = {}          # t_us -> actuator frame, the last few
        # 1 µs bins of the cycle time, free flight (no landing-gear switch) and contact
        self.cycle_hist = {"flight": np.zeros(CYCLE_HIST_US, dtype=np.int64),
                           "contact": np.zeros(CYCLE_HIST_US, dtype=np.int64)}
        self.cycles = 0
        self._period: list[float] = []          # real time: wall periods between cycles [us]
        self._period_sent = 0                  # of which already in a published histogram
        self.missed = 0
        self.not_flown = 0                 # real time: samples superseded before a cycle
        self.rt: realtime.Grant | None = None
        self._stats_next = 1.0

    def _switch_variant(self, name: str) -> None:
        self.controller = REGISTRY[name]()

    def _on_arm(self) -> None:
        self.controller.reset()

    def _on_disarm(self) -> None:
        # a flight ends at disarm (as PX4's logger stops): its telemetry is all out
        self.pub.end_of_stream(self.t)

    def reset(self) -> None:
        """The simulation was reset: forget the flight (disarmed, no mission, new controller state)."""
        self.modes = Modes()
        self.gcs.modes = self.modes
        self.gcs.state = {}                          # the last episode's estimate is not this one's
        self.gcs.defer_prearm = True                 # a reset world is paused till its first sample
        self.controller.reset()
        self.pub.restart()
        self.t, self.t_us_last = 0.0, -1
        self._answers.clear()

    # -- one cycle ----------------------------------------------------------------------------
    def cycle(self, s: SensorSample) -> None:
        t0 = time.perf_counter()
        if s.t_us <= self.t_us_last:
            # The lockstep vehicle re-sends the samples it has no answer to after RESEND_S of
            # wall time (sitl/vehicle.py), so on a loaded machine a sample already answered can
            # come again, after a newer one. Answer it again with the same frame (its answer
            # may have been the lost datagram) and leave the flight alone: treating it as a
            # reset disarmed the autopilot mid take-off (seen with a test suite running
            # alongside a campaign). Only a jump back beyond the answers kept is a reset.
            frame = self._answers.get(s.t_us)
            if frame is not None:
                self.hil.resend(frame)
                return
            if self.t_us_last - s.t_us <= STALE_US:
                return                               # a late duplicate: nothing to answer
            self.reset()                             # time went backwards, no reset message
        self.t_us_last = s.t_us
        t = s.t_us * 1e-6
        dt = DT if self.t == 0.0 else min(max(t - self.t, 1e-4), 0.02)
        self.t = t
        R = s.R if type(s) is Sample else quat_to_matrix(s.q)   # the HIL decoder's, same numbers
        est = Estimate(t, s.p, s.v, s.q, s.w, R)
        switches = _SWITCHES[s.switches & 15]
        if self.gcs.prearm_pending:
            self.gcs.check_deferred_prearm({"p": s.p, "v": s.v, "q": s.q, "w": s.w})
        modes = self.modes
        ref = modes.update(t, s.p, s.v, s.switches)
        armed = modes.s.armed
        x = Inputs(est, Imu(s.accel, s.gyro), switches, ref, armed, dt)
        if armed:
            out = self.controller.update(x)
            thrust = np.asarray(out.thrust, dtype=float).tolist()
            internals = out.telemetry
        else:
            thrust, internals = [0.0, 0.0, 0.0, 0.0], {}
        u = rotor_commands(thrust)
        cyc = (time.perf_counter() - t0) * 1e6       # sample in -> command ready (no syscall)
        answers = self._answers
        answers[s.t_us] = self.hil.send_actuators(s.t_us, u, armed, self.lockstep)
        if len(answers) > ANSWERS_KEPT:
            del answers[next(iter(answers))]         # the oldest (insertion order)
        self.cycle_hist["contact" if s.switches else "flight"][min(int(cyc), CYCLE_HIST_US - 1)] += 1
        self.cycles += 1
        self.gcs.state = {"t": t, "p": s.p, "v": s.v, "q": s.q, "w": s.w, "accel": s.accel,
                          "gyro": s.gyro, "mag": s.mag, "thrust": thrust, "u": u, "armed": armed}
        self.gcs.stream(t)
        self.pub.put("autopilot/status", t, {
            "armed": armed, "mode": modes.s.mode, "controller": self.controller.name,
            "landed": modes.s.landed_state})
        if set(map(type, internals.values())) - _FLOAT:     # published as floats, as they are
            internals = {k: float(v) for k, v in internals.items()}
        self.pub.put("autopilot/control", t, {
            "thrust_cmd": thrust, "p_ref": ref.p.tolist(), "v_ref": ref.v.tolist(),
            "internals": internals})
        if t >= self._stats_next:
            self._stats_next = t + 1.0
            self._publish_stats(t)

    def _cycle_percentile(self, q: float, phase: str | None = None) -> float:
        h = sum(self.cycle_hist.values()) if phase is None else self.cycle_hist[phase]
        n = h.sum()
        if n == 0:
            return 0.0
        return float(np.searchsorted(np.cumsum(h), q / 100.0 * n) + 0.5)

    def _publish_stats(self, t: float) -> None:
        """Wall-clock statistics (cumulative over the flight): loop period and cycle cost."""
        new = self._period[self._period_sent:]
        # the periods since the last stats as a sparse 10 µs histogram: summed over a log they
        # give the flight's whole distribution (the percentiles are over the last 1000 periods)
        bins, counts = np.unique(np.asarray(new, dtype=float) // 10, return_counts=True)
        period_hist = {str(int(b) * 10): int(c) for b, c in zip(bins, counts)}
        self._period = self._period[-1000:]
        self._period_sent = len(self._period)
        per = np.array(self._period) if self._period else np.zeros(1)
        stats = {
            "side": "autopilot", "sent": self.hil.link.frames_out, "received": self.hil.link.frames_in,
            "resent": self.hil.resent, "period_us_p50": float(np.percentile(per, 50)),
            "period_us_p99": float(np.percentile(per, 99)), "missed_deadlines": self.missed,
            "not_flown": self.not_flown, "period_hist_us": period_hist, "realtime": self.rt.line() if self.rt else "",
            "cycles": int(self.cycles), "controller": self.controller.name,
            "cycle_us_p50": self._cycle_percentile(50), "cycle_us_p99": self._cycle_percentile(99)}
        for phase, h in self.cycle_hist.items():
            stats[f"cycles_{phase}"] = int(h.sum())
            stats[f"cycle_us_p50_{phase}"] = self._cycle_percentile(50, phase)
            stats[f"cycle_us_p99_{phase}"] = self._cycle_percentile(99, phase)
        self.pub.put("link/stats", t, stats)

    # -- scheduling ---------------------------------------------------------------------------
    def run(self) -> None:
        socks = [self.hil.link.sock, self.gcs.link.sock]
        self.rt = realtime.lockstep("autopilot") if self.lockstep else realtime.acquire("autopilot")
        print(self.rt.line(), file=sys.stderr, flush=True)
        last_cycle = None
        while True:
            ready, _, _ = select.select(socks, [], [], 0.05)
            samples = self.hil.poll()          # before the GCS link: a reset precedes new commands
            if self.lockstep:
                for s in samples:
                    self.reset() if s is RESET else self.cycle(s)
                self.gcs.poll()
                if not ready:
                    self.pub.flush()          # idle (paused, or the peer is gone): send batches
            else:
                # Real time: the vehicle's 1 kHz sensor stream is the clock, as an IMU's
                # data-ready is a flight controller's: one cycle per sample, on its arrival.
                if RESET in samples:
                    self.reset()
                    samples = samples[len(samples) - samples[::-1].index(RESET):]
                if samples:
                    now = time.monotonic()
                    if last_cycle is not None:
                        self._period.append((now - last_cycle) * 1e6)
                        if now - last_cycle > 2 * DT:
                            self.missed += 1
                    last_cycle = now
                    self.not_flown += len(samples) - 1     # superseded while we were late
                    self.cycle(samples[-1])
                elif not ready:
                    last_cycle = None          # no stream (paused, between flights)
                self.gcs.poll()
            self.gcs.tick_wall()
            self.hil.keepalive()
            self.hil.check(self.t)

    def close(self) -> None:
        try:
            self._publish_stats(self.t)       # the whole flight's figures, last
            self.pub.close(self.t)
        finally:
            self.session.close()
            self.gcs.close()
            self.hil.close()
