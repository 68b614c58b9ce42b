"""The vehicle process: steps the world, talks HIL to the autopilot, publishes the truth.

Lockstep: the vehicle is the time master. Each 1 ms step it sends the sensor sample stamped
with simulation time, waits for the autopilot's HIL_ACTUATOR_CONTROLS answering that stamp,
queues it on the delay line, applies whatever command is due, and steps the physics.
Real time: the same step, paced by the wall clock, without waiting for the answer.

A peer that stops answering for `PEER_TIMEOUT_S` of wall time ends the process with one line
and a non-zero exit code. Simulation control (reset with a scenario, pause, resume, state) is
a zenoh queryable under sitl/<N>/control/.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import queue
import sys
import time

import numpy as np

from landing_contract import bus, hil, hil_codec, realtime
from landing_contract.liveness import PEER_TIMEOUT_S, STARTUP_GRACE_S, PeerClock
from landing_contract.mavlink import incline_landing as d
from landing_contract.mavudp import MavUdp, key_from_env, local
from landing_contract.outcome import Judge, Rules
from landing_contract.ports import PortBusy, Ports
from landing_contract.scenario import ScenarioError, defaults, merge
from landing_contract.signals import stop_on_interrupt_or_terminate

from .link import DelayLine, SensorPath
from .plant import VehicleModel

RESEND_S = 0.2                # lockstep: re-send the sensor sample if no answer by then
DT = 1e-3


class Exit(Exception):
    def __init__(self, code: int, message: str):
        super().__init__(message)
        self.code = code


class Vehicle:
    def __init__(self, ports: Ports, clock: str, scenario: dict, paused: bool):
        self.ports, self.clock = ports, clock
        self.lockstep = clock == "lockstep"
        # pinned: only the autopilot's address (4660 + N) and ids are read, and sent to
        self.link = MavUdp.bind(ports.hil, hil.SYSTEM, hil.COMP_VEHICLE, what="HIL link",
                                peer=local(ports.autopilot_hil),
                                peer_ids=(hil.SYSTEM, hil.COMP_AUTOPILOT), max_frames=4)
        key = key_from_env()
        if key is not None:              # MAVLink 2 signing, as the GCS link (sitl up)
            self.link.sign(key, hil.SIGNING_LINK_ID)
        self.rejected = 0                # actuator commands not applied (not finite, range, stamp)
        self.session = bus.open_session(ports, "vehicle")
        self.pub = bus.Publisher(self.session, ports.instance, "vehicle")
        self.requests: queue.Queue = queue.Queue()
        self.token = os.environ.get(bus.TOKEN_ENV) or None     # None: control open (no stack)
        self.refused = 0                                        # control queries without it
        self._queryables = [
            self.session.declare_queryable(bus.control_key(ports.instance, verb), self._on_query(verb))
            for verb in ("reset", "pause", "resume", "state")]
        self.autopilot = None            # address learned from the first datagram
        self.peer = PeerClock()             # the autopilot's silence on the HIL link
        self.started = time.monotonic()
        self.paused = paused
        self.rt: realtime.Grant | None = None
        self.late_steps = 0
        self.episode = -1
        self.reset(scenario)

    # -- simulation control (zenoh queryable -> main thread) ------------------------------------
    def _on_query(self, verb: str):
        def handler(q) -> None:
            if self.token is not None and verb in bus.GUARDED and (
                    q.attachment is None or q.attachment.to_bytes() != self.token.encode()):
                self.refused += 1                  # only the stack's owner changes the simulation
                q.reply(q.key_expr, json.dumps({"ok": False, "error": f"'{verb}' needs the stack's"
                                                f" token ({bus.token_file(self.ports.instance)})"}).encode())
                return
            payload = q.payload.to_bytes() if q.payload is not None else b""
            box: queue.Queue = queue.Queue()
            self.requests.put((verb, payload, box))
            try:
                ok, reply = box.get(timeout=10.0)
            except queue.Empty:
                ok, reply = False, {"error": "vehicle did not answer"}
            q.reply(q.key_expr, json.dumps({"ok": ok, **reply}).encode())
        return handler

    def _serve_requests(self) -> None:
        while not self.requests.empty():
            verb, payload, box = self.requests.get_nowait()
            try:
                if verb == "reset":
                    sc = json.loads(payload or b"{}")
                    if not isinstance(sc, dict):
                        raise ScenarioError("reset request: the scenario must be a JSON object")
                    self.reset(merge(defaults(), sc, "reset request"))
                    box.put((True, {"world": self.world.describe(), "t": self.t, "episode": self.episode}))
                elif verb == "pause":
                    self.paused = True
                    box.put((True, {"t": self.t}))
                elif verb == "resume":
                    self.paused = False
                    box.put((True, {"t": self.t}))
                else:
                    box.put((True, self.state()))
            except (ScenarioError, ValueError, KeyError, TypeError, AttributeError) as e:
                box.put((False, {"error": str(e)}))

    def state(self) -> dict:
        return {"t": self.t, "paused": self.paused, "clock": self.clock, "episode": self.episode,
                "outcome": self.judge.out.to_dict(), "world": self.world.describe()}

    # -- episode ------------------------------------------------------------------------------
    def reset(self, scenario: dict) -> None:
        if getattr(self, "pub", None) is not None:
            self.pub.flush()        # the last episode's batched samples go out before its start
        if getattr(self, "model", None) is not None:
            self.model.close()
        self.scenario = scenario
        self.episode += 1
        self._ended = False
        self.model = VehicleModel(scenario, DT)
        self.world = self.model.world
        ln = scenario["link"]
        seed = int(scenario["seed"])
        self.delay = DelayLine(ln["esc_delay_ms"] * 1e-3, ln["esc_jitter_ms"] * 1e-3,
                               ln["actuator_loss"], seed, duplication=ln["actuator_duplication"])
        self.sensors = SensorPath(ln["sensor_delay_ms"] * 1e-3, ln["sensor_jitter_ms"] * 1e-3,
                                  ln["sensor_loss"], seed, ln["sensor_duplication"])
        self._delay_us = round(ln["esc_delay_ms"] * 1e3)
        # lockstep: sample t_us -> (frame, its delivery [us]), awaiting an answer
        self._outstanding: dict[int, tuple[bytes, int]] = {}
        self._delivered_at: dict[int, int] = {}                # sample t_us -> its delivery [us]
        self.judge = Judge(Rules.from_episode(scenario["episode"]))
        self.pub.restart()
        self.t = 0.0
        self.command = np.zeros(4)
        self.armed = False
        self._sent_us = -1                      # the newest sample stamp sent this episode
        self.rejected = 0
        if self.autopilot is not None:          # tell the autopilot before anyone else can
            self.link.send([hil.reset_message(0)], self.autopilot)
        self.pub.put("vehicle/episode", 0.0, {"event": "start", "episode": self.episode, "info": {
            "scenario": scenario, "world": self.world.describe(), "plant": self.model.describe_plant()}})

    # -- one physics step ---------------------------------------------------------------------
    def actuate_and_step(self) -> None:
        due = self.delay.pop_due(self.t)
        if due is not None:
            self.command, self.armed = due
        self.model.step(self.command, self.armed)
        self.t = self.model.state.t

    def publish(self) -> None:
        m, s = self.model, self.model.state
        c, t = s.contacts, s.t
        self.pub.put("vehicle/truth", t, {
            "p": s.p, "q": s.q, "v": s.v, "w": s.w, "omega": m.omega, "thrust": m.thrust, "f_n": c.f_n,
            "on_platform": c.on_platform, "on_ground": int(c.on_ground), "body_contact": int(c.body_contact)})
        z = m.zmp
        if z is not None:
            self.pub.put("vehicle/zmp", t, {"x": z.x, "y": z.y, "f_grf": z.f_grf, "in_contact": int(
                c.on_platform != 0 and z.f_grf[2] >= bus.ZMP_LOADED_FZ)})

    def judge_step(self) -> None:
        s = self.model.state
        c = s.contacts
        before = self.judge.out.t_impact
        o = self.judge.feed(s.t, s.p, s.q, s.v, s.w, c.on_platform, c.on_ground, c.body_contact)
        if before is None and o.t_impact is not None:
            self.pub.put("vehicle/episode", self.t, {"event": "impact", "episode": self.episode, "info": {
                "p": o.p_impact, "v": o.v_impact}})
        if o.done and not self._ended:
            self._ended = True
            self.pub.flush()
            self.pub.put("vehicle/episode", self.t, {
                "event": "end", "episode": self.episode, "info": o.to_dict(),
                "link": self.link_counts(), "imu": self.model.imu.counts()})
            if self.lockstep:
                self.paused = True
                self.pub.end_of_stream(self.t)     # the episode's samples are all out

    # -- the link -----------------------------------------------------------------------------
    def _receive(self) -> list:
        """Drain the HIL socket: the actuator messages, oldest first."""
        out = []
        for m, addr, _ in hil_codec.receive(self.link):
            self.peer.heard()
            self.autopilot = addr
            if m.get_type() == "HIL_ACTUATOR_CONTROLS":
                out.append(m)
        return out

    def link_counts(self) -> dict:
        """What the wire did to this episode's datagrams, and what the edge refused (only
        when it refused something: rejected commands, dropped datagrams since the start)."""
        edge = {"actuator_rejected": self.rejected,
                **{f"dropped_{k}": n for k, n in self.link.dropped.items()}}
        counts = {"actuator_lost": self.delay.lost, "actuator_duplicated": self.delay.duplicated,
                  **self.sensors.counts(), **{k: n for k, n in edge.items() if n}}
        if not self.lockstep:                    # wall-clock pacing: steps begun a period late
            counts["late_steps"] = self.late_steps
        if self.link.key is not None:            # the HIL link signed (MAVLink 2 signing)
            counts["hil_signed"] = 1
        return counts

    def _await_answers(self, now_us: int) -> None:
        """Lockstep: before stepping past now, hold every answer that is due by now.

        The answer to the sample delivered at t_d is applied from t_d + τ_d on (the wire's
        delay line), so the vehicle may run up to τ_d ahead of the autopilot: both processes
        compute at once, and the result is the same as waiting for each answer.
        """
        sent = time.monotonic()
        out, d_us = self._outstanding, self._delay_us
        while out and next(iter(out.values()))[1] + d_us <= now_us:
            got = False
            for m in self._receive():
                if out.pop(m.time_usec, None) is not None:
                    self._queue(m)
                    got = True
            if got:
                sent = time.monotonic()
                continue
            self._check_peer()
            if time.monotonic() - sent > RESEND_S:      # a datagram was lost: send again
                for frame, _d in out.values():
                    self.link.send_again(frame, self.autopilot)
                sent = time.monotonic()
            self.link.wait(0.05)

    def _forget_deliveries(self, now_us: int) -> None:
        """Drop delivery times no answer can still refer to (older than a second)."""
        dl, old = self._delivered_at, now_us - 1_000_000
        while dl:
            k = next(iter(dl))                  # insertion order: the oldest delivery first
            if k >= old:
                break
            del dl[k]

    def _check_peer(self) -> None:
        now = time.monotonic()
        silent = self.peer.look()
        if self.autopilot is None:
            if now - self.started > STARTUP_GRACE_S:
                raise Exit(3, f"vehicle: no autopilot appeared on the HIL link (UDP {self.ports.hil})"
                              f" within {STARTUP_GRACE_S:.0f} s; stopping.")
        elif silent > PEER_TIMEOUT_S:
            raise Exit(3, f"vehicle: the autopilot stopped answering on the HIL link"
                          f" ({silent:.1f} s of silence at t = {self.t:.3f} s); stopping.")

    def _heartbeat(self) -> None:
        if self.autopilot is not None:
            self.link.send([d.MAVLink_heartbeat_message(d.MAV_TYPE_GENERIC, d.MAV_AUTOPILOT_INVALID,
                                                        0, 0, d.MAV_STATE_ACTIVE, 3)], self.autopilot)

    def _queue(self, m) -> None:
        """Put an answer on the ESC's delay line; one that is not four finite commands in
        [-1, 1] answering a sample sent is never applied (the ESC holds the last), counted."""
        c = m.controls[:4]
        if not (all(math.isfinite(x) and -1.0 <= x <= 1.0 for x in c)
                and m.time_usec <= self._sent_us):
            self.rejected += 1
            return
        u = np.array(c)
        armed = bool(m.mode & d.MAV_MODE_FLAG_SAFETY_ARMED)
        t_d = self._delivered_at.get(m.time_usec, m.time_usec)    # τ_d runs from the delivery
        self.delay.push(t_d * 1e-6, (u, armed), key=m.time_usec)   # draws: one per sample

    def run(self) -> None:
        last_hb = 0.0
        self.rt = realtime.lockstep("vehicle") if self.lockstep else realtime.acquire("vehicle")
        print(self.rt.line(), file=sys.stderr, flush=True)
        pace = realtime.Deadlines(DT)            # real time: absolute 1 ms deadlines
        while True:
            self._serve_requests()
            now = time.monotonic()
            if self.paused or self.autopilot is None:
                self.pub.flush()
                self._receive()
                self._check_peer()
                if now - last_hb > RESEND_S:
                    self._heartbeat()
                    last_hb = now
                self.link.wait(0.01)
                pace.restart()
                continue
            sample = self.model.sense()
            now_us = sample.t_us
            frame = hil_codec.encode_sensor_step(self.link.mav, sample)
            for t_us, fr, repeated in self.sensors.deliver(now_us, frame, now_us * 1e-6):
                self.link.send_raw(fr, self.autopilot)
                self._sent_us = max(self._sent_us, t_us)
                if repeated:                    # answered or awaited already: nothing to track
                    continue
                if self.lockstep:
                    self._outstanding[t_us] = (fr, now_us)
                if t_us != now_us:
                    self._delivered_at[t_us] = now_us
            if self._delivered_at:
                self._forget_deliveries(now_us)
            if self.lockstep:
                self._await_answers(now_us)
            else:
                for m in self._receive():
                    self._queue(m)
                self._check_peer()
            self.actuate_and_step()
            self.publish()
            self.judge_step()
            if not self.lockstep:
                late = pace.wait()
                if late > DT:
                    self.late_steps += 1             # a step that started a period late

    def close(self) -> None:
        try:
            self.pub.close(self.t)
        finally:
            self.session.close()
            self.model.close()
            self.link.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="sitl vehicle", description="the simulated vehicle process")
    ap.add_argument("--instance", type=int, default=0)
    ap.add_argument("--clock", choices=("lockstep", "realtime"), default="realtime")
    ap.add_argument("--scenario", help="scenario TOML file (default: built-in defaults)")
    ap.add_argument("--paused", action="store_true", help="start paused (lockstep: wait for resume)")
    a = ap.parse_args(argv)
    from landing_contract.scenario import load
    stop_on_interrupt_or_terminate()
    try:
        scenario = load(a.scenario) if a.scenario else defaults()
        scenario["clock"] = a.clock
        v = Vehicle(Ports(a.instance), a.clock, scenario, a.paused)
    except (ScenarioError, PortBusy, RuntimeError, ValueError) as e:
        print(f"vehicle: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:                  # stopped while starting: nothing opened to close
        return 0
    code = 0
    try:
        v.run()
    except Exit as e:
        print(str(e), file=sys.stderr)
        code = e.code
    except KeyboardInterrupt:
        code = 0
    finally:
        v.close()
    return code


if __name__ == "__main__":
    from landing_contract import profiling
    sys.exit(profiling.run_process("vehicle", main))
