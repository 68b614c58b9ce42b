"""The telemetry bus: one key space, one schema per key, declared once.

Every process publishes its internals on eclipse-zenoh (peer mode, loopback endpoints only,
multicast scouting off) under ``sitl/<instance>/...``; every sample is a JSON object carrying
the simulation time ``t`` [s] and a per-key sequence number ``seq``. High-rate keys travel in
batches (one zenoh put carries up to `BATCH` samples as newline-separated JSON, flushed at the
latest when the publisher goes idle), which keeps the 1 kHz loops cheap; every sample keeps its
own t and seq and the recorder writes each as its own MCAP message. The recorder writes one MCAP
channel per key with the schema declared here. When a publisher closes it sends an
end-of-stream sample on ``<role>/eos`` with the last sequence number of each of its keys, so the
recorder knows whether it has everything.
"""
from __future__ import annotations

import json
import os
import secrets
import time
from pathlib import Path
from typing import Any, Callable

import orjson

from .ports import RUN_DIR, Ports

PREFIX = "sitl"

_num = {"type": "number"}
_vec3 = {"type": "array", "items": _num, "minItems": 3, "maxItems": 3}
_vec4 = {"type": "array", "items": _num, "minItems": 4, "maxItems": 4}
_base = {"t": {"type": "number", "description": "simulation time [s]"},
         "seq": {"type": "integer", "description": "per-key sequence number"}}


def _obj(title: str, props: dict, description: str = "") -> dict:
    return {"title": title, "description": description, "type": "object",
            "properties": {**_base, **props}, "required": ["t", "seq", *props.keys()]}


#: F_grf,z [N] from which the platform carries load (`vehicle/zmp` in_contact), the denominator
#: of Eq. A22 being far enough from 0 for the ZMP to mean a point of the support; the same
#: value is the estimator's default ZMP_FZ_START (Alg. 1: a valid estimate), so the score
#: compares the estimate over the samples where both sides define a ZMP.
ZMP_LOADED_FZ = 2.0

# key suffix (after sitl/<N>/) -> JSON schema of its samples
SCHEMAS: dict[str, dict] = {
    "vehicle/truth": _obj("sitl.VehicleTruth", {
        "p": {**_vec3, "description": "geometric origin (nominal CoM) position, world z-up [m]"},
        "q": {**_vec4, "description": "attitude quaternion w,x,y,z, body FLU -> world"},
        "v": {**_vec3, "description": "velocity of the body origin, world [m/s]"},
        "w": {**_vec3, "description": "body rates, FLU [rad/s]"},
        "omega": {**_vec4, "description": "signed rotor speeds [rad/s]"},
        "thrust": {**_vec4, "description": "rotor thrusts [N]"},
        "f_n": {**_vec4, "description": "normal force on each leg (platform or ground) [N]"},
        "on_platform": {"type": "integer", "description": "bitmask: legs touching the platform"},
        "on_ground": {"type": "integer", "description": "1 if any part touches the ground plane"},
        "body_contact": {"type": "integer", "description": "1 if the airframe (not a foot) touches anything"},
    }, "Ground truth of the vehicle, every physics step."),
    "vehicle/zmp": _obj("sitl.TrueZmp", {
        "x": {**_num, "description": "true ZMP x, body frame, leg plane (Eq. A22) [m]"},
        "y": {**_num, "description": "true ZMP y [m]"},
        "f_grf": {**_vec3, "description": "true ground reaction force, body [N]"},
        "in_contact": {"type": "integer", "description":
                       "1 while the platform carries load: a foot touches it and F_grf,z >= ZMP_LOADED_FZ"},
    }, "Ground-truth ZMP from the true state (App. D.1), every physics step."),
    "vehicle/episode": _obj("sitl.Episode", {
        "event": {"type": "string", "enum": ["start", "impact", "end"]},
        "episode": {"type": "integer", "description": "counts the vehicle's world resets"},
        "info": {"type": "object"},
    }, "Episode events: world and plant at start, first touchdown, end and its reason."),
    "autopilot/status": _obj("sitl.AutopilotStatus", {
        "armed": {"type": "boolean"}, "mode": {"type": "string"}, "controller": {"type": "string"},
        "landed": {"type": "integer", "description": "MAV_LANDED_STATE"},
    }, "Autopilot state, every control cycle."),
    "autopilot/control": _obj("sitl.ControlInternals", {
        "thrust_cmd": {**_vec4, "description": "commanded rotor thrusts [N]"},
        "p_ref": _vec3, "v_ref": _vec3,
        "internals": {"type": "object", "description": "controller-specific values (numbers)"},
    }, "Controller reference, output and internals, every control cycle."),
    "link/stats": _obj("sitl.LinkStats", {
        "side": {"type": "string"}, "sent": {"type": "integer"}, "received": {"type": "integer"},
        "resent": {"type": "integer"}, "period_us_p50": _num, "period_us_p99": _num,
        "missed_deadlines": {"type": "integer"}, "cycles": {"type": "integer"},
        "cycle_us_p50": {**_num, "description": "control-cycle wall time, median so far [us]"},
        "cycle_us_p99": {**_num, "description": "control-cycle wall time, 99th percentile so far [us]"},
        "controller": {"type": "string"},
        "cycle_us_p50_flight": _num, "cycle_us_p99_flight": _num, "cycles_flight": {"type": "integer"},
        "cycle_us_p50_contact": _num, "cycle_us_p99_contact": _num, "cycles_contact": {"type": "integer"},
    }, "Wall-clock link and loop statistics, cumulative, once per simulated second and at exit."),
}
for _role in ("vehicle", "autopilot"):
    SCHEMAS[f"{_role}/eos"] = _obj("sitl.EndOfStream", {
        "last_seq": {"type": "object", "description": "key -> last sequence number sent"}},
        "Sent once when a publisher closes.")


def schema_name(suffix: str) -> str:
    return SCHEMAS[suffix]["title"]


def key(instance: int, suffix: str) -> str:
    return f"{PREFIX}/{instance}/{suffix}"


def suffix_of(instance: int, full_key: str) -> str:
    head = f"{PREFIX}/{instance}/"
    return full_key[len(head):] if full_key.startswith(head) else full_key


def control_key(instance: int, verb: str) -> str:
    """Simulation control queryables (reset, pause, resume, episode rules)."""
    return f"{PREFIX}/{instance}/control/{verb}"


#: verbs of the simulation control that change the simulation: answered only to a query whose
#: zenoh attachment is the stack's token (`state` is open to any reader)
GUARDED = ("reset", "pause", "resume")
#: the vehicle's token comes in this environment variable (set by sitl.stack)
TOKEN_ENV = "SITL_BUS_TOKEN"


def token_file(instance: int) -> Path:
    """Where `sitl up` (or a `gcs land` stack) keeps the instance's control token, readable by
    its user only: a second tool reads it from here."""
    return RUN_DIR / f"stack-{instance}.token"


def new_token(instance: int) -> str:
    """A fresh token for a stack starting on `instance`, written to `token_file` (mode 0600)."""
    token = secrets.token_hex(16)
    RUN_DIR.mkdir(parents=True, exist_ok=True)
    f = token_file(instance)
    f.unlink(missing_ok=True)
    fd = os.open(f, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as out:
        out.write(token + "\n")
    return token


def read_token(instance: int) -> str | None:
    """The instance's token, or None if there is none (or it is not ours to read)."""
    try:
        return token_file(instance).read_text().strip() or None
    except OSError:
        return None


def eos_ack_key(instance: int) -> str:
    """A recorder's queryable: which roles' end-of-stream it has (a JSON list)."""
    return f"{PREFIX}/{instance}/control/recorder/eos"


#: how long a closing publisher waits for the recorders to confirm its end-of-stream [s]
EOS_ACK_S = 1.5


# keys published every cycle travel in batches of this many samples
BATCH = {"vehicle/truth": 20, "vehicle/zmp": 20, "autopilot/status": 20, "autopilot/control": 20}


def encode(sample: dict) -> bytes:
    return orjson.dumps(sample, option=orjson.OPT_SERIALIZE_NUMPY)


def decode(payload: bytes) -> dict:
    return orjson.loads(payload)


def split(payload: bytes) -> list[bytes]:
    """The samples of one put (a batch is newline-separated JSON objects)."""
    return payload.split(b"\n")


def _peer(listen: list[str], connect: list[str]):
    """A zenoh peer on loopback with these endpoints and no scouting."""
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", json.dumps(listen))
    conf.insert_json5("connect/endpoints", json.dumps(connect))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    return zenoh.open(conf)


def open_client(ports: Ports, connect: list[str] | None = None):
    """A zenoh peer of a running stack that binds no bus port of its own (a second tool, a
    test, a live viewer): connects to `connect`, by default every role's port."""
    return _peer([], ports.bus_peers() if connect is None else connect)


def open_session(ports: Ports, role: str):
    """A zenoh peer on loopback: listens on its own port, connects to the other roles' ports."""
    own = {"vehicle": ports.bus_vehicle, "autopilot": ports.bus_autopilot,
           "recorder": ports.bus_recorder}[role]
    others = [ports.bus_endpoint(p) for p in
              (ports.bus_vehicle, ports.bus_autopilot, ports.bus_recorder) if p != own]
    try:
        return _peer([ports.bus_endpoint(own)], others)
    except Exception as e:  # zenoh raises ZError; keep the message short and actionable
        raise RuntimeError(f"cannot open the telemetry bus on {ports.bus_endpoint(own)} ({e}):"
                           f" is another stack using instance {ports.instance}?") from None


class Publisher:
    """Publishes one process's keys with simulation time and per-key sequence numbers."""

    def __init__(self, session, instance: int, role: str):
        import zenoh

        self._zenoh = zenoh
        self.session, self.instance, self.role = session, instance, role
        self._pubs: dict[str, Any] = {}
        self._pending: dict[str, list[bytes]] = {}
        self.seq: dict[str, int] = {}

    def put(self, suffix: str, t: float, fields: dict) -> None:
        pending = self._pending.get(suffix)
        if pending is None:
            if suffix not in SCHEMAS:
                raise KeyError(f"bus key {suffix!r} is not declared in landing_contract.bus.SCHEMAS")
            self._pubs[suffix] = self.session.declare_publisher(
                key(self.instance, suffix),
                congestion_control=self._zenoh.CongestionControl.BLOCK,
                reliability=self._zenoh.Reliability.RELIABLE)
            pending = self._pending[suffix] = []
            self.seq[suffix] = -1
        s = self.seq[suffix] + 1
        self.seq[suffix] = s
        fields["t"] = t
        fields["seq"] = s
        pending.append(encode(fields))
        if len(pending) >= BATCH.get(suffix, 1):
            self._pubs[suffix].put(b"\n".join(pending))
            pending.clear()

    def flush(self) -> None:
        """Send every partial batch now (when going idle, pausing, closing)."""
        for suffix, pending in self._pending.items():
            if pending:
                self._pubs[suffix].put(b"\n".join(pending))
                pending.clear()

    def end_of_stream(self, t: float) -> None:
        """Flush, then the end-of-stream sample: everything this process published for the
        flight is out (at a lockstep episode's end, at disarm, and at close)."""
        self.flush()
        self.put(f"{self.role}/eos", t, {"last_seq": {k: n for k, n in self.seq.items() if n >= 0}})

    def restart(self) -> None:
        """A new episode: flush, and number every key from 0 again, so that an episode's log is
        the same whatever the process published before it (a campaign worker's kept stack)."""
        self.flush()
        for k in self.seq:
            self.seq[k] = -1

    def close(self, t: float) -> None:
        """Flush, send the end-of-stream sample, wait until every recorder has it (or
        EOS_ACK_S), undeclare.

        A fixed pause before closing the session lost the end-of-stream of both processes of a
        flight on a busy machine (seen in CI; the log said `complete: false` with every sample
        in it): the session was closed with the sample still queued."""
        self.end_of_stream(t)
        self._await_eos_ack()
        for p in self._pubs.values():
            try:
                p.undeclare()
            except Exception:
                pass

    def _await_eos_ack(self, timeout: float = EOS_ACK_S, step: float = 0.2) -> bool:
        """Ask the recorders (their `eos_ack_key` queryable) until each lists this role. No
        reply within a query's own time means none is listening; a query that times out
        without a reply is a recorder held up (or none): asked again until `timeout`."""
        end = time.monotonic() + timeout
        while True:
            t0 = time.monotonic()
            left = end - t0
            if left <= 0:
                return False
            try:
                replies = [r.ok for r in self.session.get(eos_ack_key(self.instance),
                                                          timeout=min(step, left))
                           if r.ok is not None]
            except Exception:
                return False
            if replies:
                if all(self.role in json.loads(r.payload.to_bytes()) for r in replies):
                    return True
                time.sleep(0.01)
            elif time.monotonic() - t0 < 0.5 * min(step, left):
                return True                      # answered at once: no recorder listening


def subscribe_all(session, instance: int, callback: Callable[[str, bytes], None]):
    """Subscribe to every key of one stack; callback(suffix, payload)."""
    head = f"{PREFIX}/{instance}/"

    def on_sample(s) -> None:
        k = str(s.key_expr)
        callback(k[len(head):], s.payload.to_bytes())

    return session.declare_subscriber(f"{PREFIX}/{instance}/**", on_sample)
