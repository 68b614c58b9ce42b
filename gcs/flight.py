"""One landing flight, end to end: stack, world, mission, flight, outcome, log.

1. start a lockstep stack, paused (unless `connect`: use the running `sitl up` stack);
2. connect the recorder to the bus, reset the world with the scenario (zenoh queryable);
3. over the GCS link: choose the controller (CTRL_VARIANT and gains are MAVLink parameters),
   upload the mission (take off, fly above the platform, NAV_INCLINE_LAND at the impact speed
   along the approach), arm, start the mission;
4. resume the simulation; the vehicle's episode judge ends the flight (stabilised, failed, or
   the 30 s horizon), in simulation time, so a lockstep flight is deterministic;
5. stop the stack, wait for every publisher's end-of-stream, write the metadata, score.

Every way out (a dead process, a silent peer, Ctrl-C) finishes the log and says why in one line.
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from landing_contract import bus
from landing_contract.airframe import Airframe
from landing_contract.hil import flip
from landing_contract.liveness import PeerClock
from landing_contract.mavudp import load_key
from landing_contract.mavlink import incline_landing as d
from landing_contract.outcome import Outcome, penalty
from landing_contract.ports import Ports, free_instance, release_instance
from landing_contract.controllers import CTRL_VARIANT, variant_names
from landing_contract.plant_match import EFFECT_PARAMS
from landing_contract.scenario import platform_rise, validate

from .client import GroundStation, LinkError
from .events import EpisodeEvents
from .recorder import Recorder, unused_path

STARTUP_TIMEOUT_S = 60.0
# No truth sample (or no HEARTBEAT) for this long while flying: the stack is gone or hung. A
# process that dies is seen at once (its exit), and each process reports a dead peer itself
# within 1.5 s (landing_contract.liveness); this is for a stack that hangs without dying, so it
# allows the few seconds a loaded machine may stall a whole stack (its bus back-pressured by the
# recorder, or both processes starved) -- at 1.5 s such a stall ended the flight.
SILENCE_S = 4.0


class FlightError(RuntimeError):
    pass


@dataclass
class FlightResult:
    outcome: Outcome
    J: float
    log: Path
    wall_s: float
    sim_s: float
    integrity: dict = field(default_factory=dict)

    @property
    def rtf(self) -> float:
        return self.sim_s / self.wall_s if self.wall_s > 0 else float("nan")


def mission_items(scenario: dict, world: dict, af: Airframe) -> list[tuple]:
    """Take off, fly above the platform, NAV_INCLINE_LAND (all local NED)."""
    m = scenario["mission"]
    top = np.array(world["platform_top_center"])
    n = np.array(world["platform_normal"])
    alpha = math.radians(world["incline_deg"])
    # body origin when the uphill foot of a level vehicle touches above the platform centre
    touch = top + np.array([0.0, 0.0, af.h_com + af.leg_radius + af.arm * math.tan(alpha)])
    direction = np.array([0.0, 0.0, -1.0]) if m["approach"] == "vertical" else -n
    speed = m["impact_speed"]
    # the transit clears the platform's uphill edge (it faces the take-off point) by 0.7 m
    edge = world["platform_center"][2] + platform_rise(world)
    cruise = max(m["altitude"], touch[2] + m["gate_height"], touch[2] + speed * speed / 10.0 + 0.7,
                 edge + 0.7)
    above = np.array([touch[0], touch[1], cruise])
    tn, an, dn = flip(touch), flip(above), flip(direction)
    return [
        (d.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0.0, 0.0, -max(m["altitude"], edge + 0.7)),
        (d.MAV_CMD_NAV_WAYPOINT, m["hold_s"], 0, 0, 0, *an),
        (d.MAV_CMD_NAV_INCLINE_LAND, speed, *dn, *tn),
    ]


class Flight:
    def __init__(self, scenario: dict, connect: bool = False, instance: int | None = None,
                 log_dir: str | Path = "logs", log_name: str | None = None, verbose: bool = True,
                 signing_key: str | None = None, stack=None):
        """`stack`: a lockstep stack (sitl.stack.Stack, started paused) that the flight uses and
        leaves running, reset over the bus (a campaign worker's); else the flight starts its own,
        or, with `connect`, flies the running `sitl up`'s."""
        validate(scenario)           # whole, before any process, socket or log file exists
        self.scenario, self.connect, self.verbose = scenario, connect, verbose
        self.signing_key = signing_key                      # a key file: the GCS link is signed
        self._key = load_key(signing_key) if signing_key else None
        self.kept = stack
        if stack is not None:
            instance = stack.instance
        self.instance = instance if instance is not None else (0 if connect else free_instance())
        self.ports = Ports(self.instance)
        stamp = time.strftime("%Y%m%d-%H%M%S")
        name = log_name or (f"{stamp}-{scenario['controller']['variant']}-a{scenario['world']['incline_deg']:g}"
                            f"-v{scenario['mission']['impact_speed']:g}-{scenario['world']['friction']}"
                            f"-{scenario['mission']['approach']}-s{scenario['seed']}.mcap")
        self.log_path = unused_path(Path(log_dir) / name)
        self.stack = None
        self.rec: Recorder | None = None
        self.gs: GroundStation | None = None
        self.clock = "lockstep"              # the stack's, as the vehicle reports it
        self.events = EpisodeEvents()

    def say(self, msg: str) -> None:
        if self.verbose:
            print(msg, flush=True)

    def _check_alive(self) -> None:
        if self.stack is None:
            return
        dead = self.stack.dead()
        if dead is None:
            return
        name, code, line = dead
        why = [line or (f"the {name} process was killed (signal {-code})" if code < 0
                        else f"the {name} process exited (code {code})")]
        # the survivor notices its silent peer within 1.5 s: let it say so itself
        others = [n for n in self.stack.procs if n != name]
        end = time.monotonic() + 1.7
        while time.monotonic() < end and any(self.stack.procs[n].poll() is None for n in others):
            time.sleep(0.02)
        for n in others:
            if self.stack.procs[n].poll() is not None and self.stack.last_error(n):
                why.append(self.stack.last_error(n))
        raise FlightError("; ".join(why))

    def _query(self, verb: str, payload: dict | None = None, timeout: float = 5.0) -> dict:
        body = json.dumps(payload or {}).encode()
        token = self.stack.token if self.stack is not None else bus.read_token(self.instance)
        for r in self.rec.session.get(bus.control_key(self.instance, verb), payload=body, timeout=timeout,
                                      attachment=token):
            if r.ok is not None:
                reply = json.loads(r.ok.payload.to_bytes())
                if not reply.get("ok"):
                    raise FlightError(f"the vehicle refused '{verb}': {reply.get('error')}")
                return reply
        raise FlightError(f"the vehicle did not answer '{verb}' on the bus")

    def _wait_bus(self) -> dict:
        end = time.monotonic() + STARTUP_TIMEOUT_S
        while time.monotonic() < end:
            self._check_alive()
            try:
                return self._query("state", timeout=0.5)
            except FlightError:
                time.sleep(0.1)
        raise FlightError(f"the vehicle did not appear on the bus (instance {self.instance})"
                          f" within {STARTUP_TIMEOUT_S:.0f} s" + ("; is `sitl up` running?" if self.connect else ""))

    def run(self) -> FlightResult:
        sc = self.scenario
        try:
            if self.kept is not None:
                self.stack = self.kept
                self._check_alive()
            elif not self.connect:
                from sitl.stack import Stack, StackBusy
                stack = Stack(self.instance, "lockstep", sc["controller"]["variant"], paused=True,
                              quiet=True, signing_key=self.signing_key)
                try:
                    note = stack.start()
                except StackBusy as e:
                    raise FlightError(str(e)) from None
                self.stack = stack
                if note:
                    self.say(f"gcs: {note}")
            # the log starts with the flight's episode (a running stack's idling is not in it)
            self.rec = Recorder(self.ports, self.log_path, gated=True, on_episode=self.events.feed)
            self.log_path = self.rec.path     # taken meanwhile by another flight: the next name
            self.rec.start_metadata(self._flight_meta({"outcome": {"done": False, "reason": "in flight"}}))
            state = self._wait_bus()
            self.clock = state.get("clock", "lockstep")
            if self.connect or self.kept is not None:
                self._query("pause")
            self.rec.expect_episode(after=int(state.get("episode", -1)))
            reply = self._query("reset", sc)
            world, self.episode = reply["world"], reply["episode"]
            self.gs = GroundStation(self.ports, on_frame=self.rec.mavlink_frame, key=self._key,
                                    on_sent=self.rec.mavlink_sent)
            self.gs.wait_heartbeat(STARTUP_TIMEOUT_S, self._check_alive)
            self._configure_controller()
            af = Airframe().with_overrides(**sc["plant"]["airframe"])
            self.gs.upload_mission(mission_items(sc, world, af))
            self.gs.command(d.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            self.gs.command(d.MAV_CMD_MISSION_START, 0, 0)
            self.say(f"gcs: flying {sc['controller']['variant']} onto a {world['incline_deg']:g}° "
                     f"{world['friction']}-friction incline at {sc['mission']['impact_speed']:g} m/s "
                     f"({sc['mission']['approach']} approach, seed {sc['seed']}, instance {self.instance})")
            t0 = time.monotonic()
            self._query("resume")
            end = self._fly()
            wall = time.monotonic() - t0
            o = Outcome(**end["info"])
            result = FlightResult(o, penalty(o), self.log_path, wall, float(end["t"]))
            self._finish(result)
            return result
        except BaseException as e:
            self._abort(e)
            raise
        finally:
            release_instance(self.instance)     # a no-op unless free_instance claimed it here

    def _configure_controller(self) -> None:
        c = self.scenario["controller"]
        self.gs.set_param(CTRL_VARIANT, variant_names().index(c["variant"]))   # checked by validate
        for name, value in c["params"].items():
            got = self.gs.set_param(name, value)
            if not math.isclose(got, value, rel_tol=1e-6, abs_tol=1e-9):
                raise FlightError(f"the autopilot did not accept parameter {name} = {value}")
        for effect, params in EFFECT_PARAMS.items():
            if self.scenario["plant"]["effects"].get(effect, True):
                continue
            for name, value in params.items():
                if name in c["params"] or self.gs.get_param(name) is None:
                    continue                        # the scenario's own, or not this variant's
                self.gs.set_param(name, value)
                self.say(f"gcs: {effect} is off in the plant: {name} = {value:g} to match it")

    def _fly(self) -> dict:
        announced = False
        last_n, truth = -1, PeerClock()        # the vehicle's telemetry on the bus
        last_hb, autopilot = 0.0, PeerClock()  # the autopilot's HEARTBEAT on the GCS link
        while True:
            self._check_alive()
            self.gs.poll(0.05)
            end = self.events.latest("end", self.episode)
            if end is not None:
                return end
            imp = self.events.latest("impact", self.episode)
            if not announced and imp is not None:
                self.say(f"gcs: impact at t = {imp['t']:.3f} s, speed "
                         f"{np.linalg.norm(imp['info']['v']):.2f} m/s")
                announced = True
            t, n = self.rec.t_latest, self.rec.count.get("vehicle/truth", 0)
            if n != last_n:
                last_n = n
                truth.heard()
            silent = truth.look()
            if silent > SILENCE_S:
                time.sleep(0.3)          # a dying stack's own message is the clearest one
                self._check_alive()
                raise FlightError(f"the vehicle went silent at t = {t:.3f} s (no telemetry for"
                                  f" {silent:.1f} s)")
            hb = self.gs.last_heartbeat
            if hb != last_hb:
                last_hb = hb
                autopilot.heard()
            if hb and autopilot.look() > SILENCE_S:
                raise FlightError(f"the autopilot went silent (no HEARTBEAT for"
                                  f" {SILENCE_S:.0f} s)")

    def _stop_stack(self) -> None:
        if self.stack is not None:
            self.stack.stop()
            self.stack = None

    def _finish(self, result: FlightResult) -> None:
        if self.kept is not None:
            # the stack stays: the vehicle paused at the episode's end and sent its end of
            # stream; the autopilot sends its own at disarm
            self.stack = None
            self.gs.command(d.MAV_CMD_COMPONENT_ARM_DISARM, 0)
            self.rec.wait_eos(("vehicle", "autopilot"), 3.0, since=result.sim_s - 0.1)
        self._stop_stack()
        if self.connect:
            try:
                self.gs.command(d.MAV_CMD_COMPONENT_ARM_DISARM, 0)
            except LinkError:
                pass
        elif self.kept is None:
            self.rec.wait_eos(("vehicle", "autopilot"), 3.0)
        result.integrity = self.rec.integrity()
        self._close_log({"outcome": result.outcome.to_dict(), "J": result.J,
                         "rtf": result.rtf, "wall_s": result.wall_s})

    def _close_log(self, extra: dict) -> None:
        if self.gs is not None:
            self.gs.close()
            self.gs = None
        if self.rec is not None:
            self.rec.close(self._flight_meta(extra))

    def _flight_meta(self, extra: dict) -> dict:
        sc = self.scenario
        clock = getattr(self, "clock", "realtime" if self.connect else "lockstep")
        return {"scenario": sc, "seed": str(sc["seed"]), "instance": str(self.instance),
                "clock": clock, **extra}

    def _abort(self, e: BaseException) -> None:
        try:
            self._stop_stack()
        finally:
            why = "interrupted" if isinstance(e, KeyboardInterrupt) else str(e)
            self._close_log({"outcome": {"done": False, "reason": "aborted: " + why}})
