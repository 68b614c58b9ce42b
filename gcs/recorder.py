"""The recorder: one MCAP file per flight, from the telemetry bus and the GCS link.

A channel per bus key (topic ``/sitl/<N>/<key>``, JSON with the JSON schema declared in
`landing_contract.bus`), the GCS link's MAVLink frames both ways (``mavlink/gcs``: JSON with
each frame's decoded fields and its raw bytes, so Foxglove shows it and `gcs export-tlog`
rebuilds a .tlog), Foxglove's well-known schemas in protobuf with the Foxglove SDK's schema
definitions (``scene`` SceneUpdate, ``vehicle/tf`` FrameTransform, ``log`` Log of STATUSTEXT and
episode events, ``gps`` LocationFix of the simulated fix; gcs/foxglove_scene.py), and metadata
records:
``flight`` (scenario, seed, software version, outcome, score) and ``integrity`` (samples per
key, sequence gaps, whether every publisher's end-of-stream arrived). Message log times are
simulation time, so Foxglove and replays see the flight's own clock. The file is always
finished, also on errors and Ctrl-C, so a log that was being written is never lost.

A recorder killed outright (SIGKILL, power) loses at most the last FLUSH_S: the open chunk is
closed and written through to the file every FLUSH_S of wall time, and the flight's metadata
is written when the flight starts as well as at its end (`gcs salvage` reads such a log).

The bus's callback only queues a sample; one writer thread decodes and writes them in arrival
order and closes the chunks. A callback that waited for the writer (a chunk being compressed)
held up zenoh's receive path, filled the publishers' queues and, with congestion control
BLOCK, stalled the vehicle's and autopilot's loops on their next put.
"""
from __future__ import annotations

import base64
import collections
import json
import math
import threading
import time
from pathlib import Path
from typing import Callable

from mcap.writer import CompressionType, Writer

from landing_contract import bus
from landing_contract.airframe import Airframe
from landing_contract.mavlink import incline_landing as dialect

from . import foxglove_scene as fox
from landing_contract.host import host_info
from landing_contract.ports import Ports

LIBRARY = "incline-sitl recorder"
FLUSH_S = 0.5          # [s] wall time between chunks written through to the file
MAVLINK_TOPIC = "mavlink/gcs"
MAVLINK_SCHEMA = {
    "title": "sitl.MavlinkFrame", "type": "object",
    "description": "one MAVLink 2 frame on the GCS link, as received or sent by this ground station",
    "properties": {
        "t": {"type": "number", "description": "simulation time when it passed [s]"},
        "wall_us": {"type": "integer", "description": "wall time, Unix epoch [us] (the .tlog's stamp)"},
        "direction": {"type": "string", "enum": ["from_autopilot", "to_autopilot"]},
        "name": {"type": "string"}, "msgid": {"type": "integer"},
        "sysid": {"type": "integer"}, "compid": {"type": "integer"},
        "fields": {"type": "object", "description": "the decoded fields (non-finite numbers as null)"},
        "frame": {"type": "string", "contentEncoding": "base64", "description": "the raw frame"},
    },
    "required": ["t", "wall_us", "direction", "name", "msgid", "frame"],
}


def _finite(x):
    """JSON has no NaN: non-finite numbers as null, bytes as hex, recursively."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, (bytes, bytearray)):
        return bytes(x).hex()
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    return x


def version() -> str:
    try:
        from importlib.metadata import version as v
        return v("incline-sitl")
    except Exception:
        return "0+unknown"


def unused_path(path: Path) -> Path:
    """`path`, or `<stem>-2<suffix>`, `-3`, ... if a file is there already: a flight flown again
    under the same name (a campaign's re-fly of a point, two flights started within a second)
    never writes over the log of the earlier one."""
    n = 2
    out = path
    while out.exists():
        out = path.with_name(f"{path.stem}-{n}{path.suffix}")
        n += 1
    return out


def open_new(path: Path):
    """(file, path): `unused_path(path)` created exclusively, so that two flights started at the
    same moment under one name (two `gcs land` within a second) never share a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    while True:
        out = unused_path(path)
        try:
            return open(out, "xb"), out
        except FileExistsError:       # taken between the look and the open: the next one
            continue


class Recorder:
    def __init__(self, ports: Ports, path: Path, session=None, gated: bool = False,
                 on_episode: Callable[[dict], None] | None = None):
        """gated: record nothing until `expect_episode` names the episode running now, then from
        the next one's start on;
        on_episode: called with each episode event recorded (gcs/events.py)."""
        self.ports = ports
        self._f, self.path = open_new(Path(path))
        self.w = Writer(self._f, compression=CompressionType.ZSTD)
        self.w.start(profile="", library=LIBRARY)
        self._lock = threading.Lock()
        self._channels: dict[str, int] = {}
        self.count: dict[str, int] = {}
        self.last_seq: dict[str, int] = {}
        self.gaps: dict[str, int] = {}
        self.eos: dict[str, dict] = {}
        self.eos_t: dict[str, float] = {}
        self.t_latest = 0.0
        self.on_episode = on_episode
        self.host = host_info()          # here, not at close: a dead stack's stop stays quick
        self.closed = False
        self._pending = 0                # messages in the open chunk
        sid = self.w.register_schema(name=MAVLINK_SCHEMA["title"], encoding="jsonschema",
                                     data=json.dumps(MAVLINK_SCHEMA).encode())
        self._mav_channel = self.w.register_channel(
            topic=f"/sitl/{ports.instance}/{MAVLINK_TOPIC}", message_encoding="json", schema_id=sid,
            metadata={"description": "the GCS link's MAVLink 2 frames, both directions"})
        self._mav_seq = 0
        self._mav_parser = {d: dialect.MAVLink(None) for d in ("from_autopilot", "to_autopilot")}
        for parser in self._mav_parser.values():
            parser.robust_parsing = True
        self._fox: dict[str, tuple[int, int]] = {}       # suffix -> (channel, sequence)
        self._world: dict | None = None
        self._airframe = Airframe()
        self._next_scene = 0.0
        self._gate: dict[str, int] | None = {} if gated else None     # see expect_episode
        self._before: dict[str, int] = {}
        self._gate_after = math.inf if gated else -1   # no start opens the gate before it is named
        self._inbox: collections.deque = collections.deque()     # (key, payload) from the bus
        self._wake = threading.Event()
        self.own_session = session is None
        self.session = session or bus.open_session(ports, "recorder")
        self._sub = bus.subscribe_all(self.session, ports.instance, self._on_sample)
        self._eos_q = self.session.declare_queryable(bus.eos_ack_key(ports.instance), self._on_eos_query)
        self._writer = threading.Thread(target=self._write_loop, name="recorder-writer", daemon=True)
        self._writer.start()

    def _write_loop(self) -> None:
        """Write what the bus queued, as it comes; close the open chunk every FLUSH_S."""
        next_flush = time.monotonic() + FLUSH_S
        while True:
            self._wake.wait(FLUSH_S)
            self._wake.clear()
            with self._lock:
                if self.closed:
                    return
                self._drain()
                now = time.monotonic()
                if now >= next_flush:
                    next_flush = now + FLUSH_S
                    self._flush_chunk()

    def _drain(self) -> None:
        """Decode and write every queued bus sample, oldest first (caller holds the lock)."""
        inbox = self._inbox
        while inbox:
            suffix, payload = inbox.popleft()
            for raw in bus.split(payload):
                try:
                    sample = bus.decode(raw)
                except ValueError:
                    continue
                self._write(suffix, raw, sample)

    def _flush_chunk(self) -> None:
        """Close the open chunk and write it through to the file (caller holds the lock)."""
        if not self._pending:
            return
        finalize = getattr(self.w, "_Writer__finalize_chunk", None)   # mcap's own, private
        if finalize is not None:
            finalize()
        self._f.flush()
        self._pending = 0

    def start_metadata(self, metadata: dict) -> None:
        """The flight's metadata as it starts (the end's `close` writes it again, complete)."""
        with self._lock:
            meta = {"version": version(), "recorded_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                    **{k: v if isinstance(v, str) else json.dumps(v) for k, v in metadata.items()}}
            self.w.add_metadata("flight", meta)
            self.w.add_metadata("host", self.host)
            self._f.flush()

    def _on_eos_query(self, q) -> None:
        """A closing publisher asks whether its end-of-stream is in (landing_contract.bus)."""
        with self._lock:
            have = sorted(self.eos)
        q.reply(q.key_expr, json.dumps(have).encode())

    def _channel(self, suffix: str) -> int:
        ch = self._channels.get(suffix)
        if ch is None:
            schema = bus.SCHEMAS.get(suffix)
            sid = 0
            if schema is not None:
                sid = self.w.register_schema(name=schema["title"], encoding="jsonschema",
                                             data=json.dumps(schema).encode())
            ch = self.w.register_channel(topic=f"/sitl/{self.ports.instance}/{suffix}",
                                         message_encoding="json", schema_id=sid)
            self._channels[suffix] = ch
        return ch

    def _fox_write(self, suffix: str, t: float, msg) -> None:
        """A Foxglove well-known message (protobuf, the SDK's schema); under the lock."""
        ch = self._fox.get(suffix)
        if ch is None:
            sc = fox.CHANNELS[suffix]().get_schema()
            sid = self.w.register_schema(name=sc.name, encoding=sc.encoding, data=bytes(sc.data))
            ch = (self.w.register_channel(topic=f"/sitl/{self.ports.instance}/{suffix}",
                                          message_encoding="protobuf", schema_id=sid), 0)
        ch = self._fox[suffix] = (ch[0], ch[1] + 1)
        ns = int(round(t * 1e9))
        self.w.add_message(ch[0], log_time=ns, publish_time=ns, data=bytes(msg.encode()),
                           sequence=ch[1] & 0xFFFFFFFF)
        self._pending += 1

    def _on_sample(self, suffix: str, payload: bytes) -> None:
        """The bus's callback: queue the sample for the writer (never waits for it)."""
        if suffix.startswith("control/"):
            return
        self._inbox.append((suffix, payload))
        self._wake.set()

    def expect_episode(self, after: int = -1) -> None:
        """Record nothing until the next episode starts (a reset is coming): a running stack's
        samples from before it (the vehicle idling since `sitl up`, at its own times) would
        otherwise sort in among the flight's, and a replay judged a ground contact at t = 3.9 s
        of the flight's time line a crash. Samples published before the start event but
        delivered after it are dropped by their sequence numbers. `after`: the episode running
        now; only a later one's start opens the gate."""
        with self._lock:
            self._drain()                   # what arrived before is judged by the old gate
            self._gate = {} if self._gate is None else self._gate
            self._gate_after = after

    def _write(self, suffix: str, payload: bytes, sample: dict) -> None:
        """One bus sample into the log (caller holds the lock)."""
        t, seq = float(sample.get("t", 0.0)), int(sample.get("seq", 0))
        if self._gate is not None:
            if (suffix == "vehicle/episode" and sample.get("event") == "start"
                    and int(sample.get("episode", 0)) > self._gate_after):
                self._before, self._gate = self._gate, None
                self._before.pop(suffix, None)        # its stream restarts with this event
            else:
                self._gate[suffix] = max(self._gate.get(suffix, -1), seq)
                return
        elif suffix in self._before:
            # every key is numbered from 0 again at an episode (bus.Publisher.restart): a
            # number past the last one before the start is the old episode's, arriving late
            if seq > self._before[suffix]:
                return
            del self._before[suffix]
        last = self.last_seq.get(suffix, seq - 1)      # a stream may be joined mid-way
        if seq <= last:                                # or restarted (a new episode)
            last = seq - 1
        if seq > last + 1:
            self.gaps[suffix] = self.gaps.get(suffix, 0) + (seq - last - 1)
        self.last_seq[suffix] = seq
        self.count[suffix] = self.count.get(suffix, 0) + 1
        self.t_latest = t
        ns = int(round(t * 1e9))
        self.w.add_message(self._channel(suffix), log_time=ns, publish_time=ns, data=payload,
                           sequence=seq & 0xFFFFFFFF)
        self._pending += 1
        if suffix == "vehicle/truth":                # Foxglove's FrameTransform, protobuf
            self._fox_write("vehicle/tf", t, fox.frame_transform(sample))
            if self._world is not None and t >= self._next_scene:
                self._next_scene = t + fox.SCENE_PERIOD_S
                self._fox_write("scene", t, fox.contact_scene(sample, self._world, self._airframe))
        elif suffix == "vehicle/episode":
            self._on_episode(t, sample)
        if suffix.endswith("/eos"):
            self.eos[suffix.split("/")[0]] = sample["last_seq"]
            self.eos_t[suffix.split("/")[0]] = t
        if suffix == "vehicle/episode" and self.on_episode is not None:
            self.on_episode(sample)

    def _on_episode(self, t: float, sample: dict) -> None:
        """Scene of a new episode (world and vehicle), and every event as a Log entry."""
        if sample.get("event") == "start":
            info = sample.get("info", {})
            self._world = info.get("world")
            try:
                over = info.get("scenario", {}).get("plant", {}).get("airframe", {})
                self._airframe = Airframe().with_overrides(**over)
            except (TypeError, ValueError, AttributeError):
                self._airframe = Airframe()
            self._next_scene = 0.0
            if self._world is not None:
                self._fox_write("scene", t, fox.world_scene(self._world, t))
            self._fox_write("scene", t, fox.vehicle_scene(self._airframe, t))
        self._fox_write("log", t, fox.episode_log(sample))

    def mavlink_frame(self, raw: bytes, direction: str = "from_autopilot", message=None) -> None:
        """A frame that passed on the GCS link (received, or sent with `mavlink_sent`);
        `message`: the frame as the ground station decoded it (else it is decoded here)."""
        m = message
        if m is None:
            try:
                msgs = self._mav_parser[direction].parse_buffer(raw) or []
            except Exception:                     # a hostile frame is logged raw, undecoded
                msgs = []
            m = next((x for x in msgs if x.get_type() != "BAD_DATA"), None)
        with self._lock:
            if self.closed:
                return
            t = self.t_latest
            ns = int(round(t * 1e9))
            self._mav_seq += 1
            fields = {}
            if m is not None:
                fields = m.to_dict()
                fields.pop("mavpackettype", None)
            rec = {"t": t, "wall_us": int(time.time() * 1e6), "direction": direction,
                   "name": m.get_type() if m is not None else "UNDECODED",
                   "msgid": m.get_msgId() if m is not None else -1,
                   "sysid": m.get_srcSystem() if m is not None else 0,
                   "compid": m.get_srcComponent() if m is not None else 0,
                   "fields": _finite(fields), "frame": base64.b64encode(raw).decode()}
            try:
                data = bus.encode(rec)
            except TypeError:                     # text orjson refuses (a lone surrogate)
                data = json.dumps(rec).encode()
            self.w.add_message(self._mav_channel, log_time=ns, publish_time=ns, data=data,
                               sequence=self._mav_seq & 0xFFFFFFFF)
            self._pending += 1
            if m is None or direction != "from_autopilot":
                return
            kind = m.get_type()
            if kind == "STATUSTEXT":
                self._fox_write("log", t, fox.statustext_log(t, m.severity, m.text))
            elif kind == "GPS_RAW_INT" and m.fix_type >= 2:
                t_fix = m.time_usec * 1e-6                   # the autopilot's simulation time
                self._fox_write("gps", t_fix, fox.location_fix(t_fix, m))

    def mavlink_sent(self, data: bytes) -> None:
        """What this ground station sent (one datagram: one or more frames)."""
        self.mavlink_frame(data, "to_autopilot")

    def wait_eos(self, roles: tuple[str, ...], timeout: float, since: float = -math.inf) -> bool:
        """Wait until every role's end-of-stream (stamped at `since` or later) arrived and its
        last samples are in."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self._lock:
                if all(self.eos_t.get(r, -math.inf) >= since for r in roles) and all(
                        self.last_seq.get(k, -1) >= n for r in roles for k, n in self.eos[r].items()):
                    return True
            time.sleep(0.02)
        return False

    def integrity(self) -> dict:
        with self._lock:
            missing = {}
            for role, last in self.eos.items():
                for k, n in last.items():
                    lost = n - self.last_seq.get(k, -1)
                    if lost > 0:
                        missing[k] = lost
            return {"samples": dict(self.count), "sequence_gaps": dict(self.gaps),
                    "end_of_stream": sorted(self.eos), "missing_at_end": missing,
                    "complete": not self.gaps and not missing and {"vehicle", "autopilot"} <= set(self.eos)}

    def close(self, metadata: dict | None = None) -> Path:
        if self.closed:
            return self.path
        for entity in (self._sub, self._eos_q):
            try:
                entity.undeclare()
            except Exception:
                pass
        with self._lock:
            self._drain()                    # the samples queued before the subscriber went
            self.closed = True
            meta = {"version": version(), "recorded_at": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
            for k, v in (metadata or {}).items():
                meta[k] = v if isinstance(v, str) else json.dumps(v)
            self.w.add_metadata("flight", meta)
            self.w.add_metadata("host", self.host)
        self.w.add_metadata("integrity", {k: json.dumps(v) for k, v in self.integrity().items()})
        self.w.finish()
        self._f.close()
        if self.own_session:
            self.session.close()
        return self.path
