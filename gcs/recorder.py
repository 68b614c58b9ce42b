"""The recorder: one MCAP file per flight, from the telemetry bus and the GCS link.

A channel per bus key (topic ``/sitl/<N>/<key>``, JSON with the JSON schema declared in
`landing_contract.bus`), a channel of raw MAVLink frames from the GCS link, and metadata records:
``flight`` (scenario, seed, software version, outcome, score) and ``integrity`` (samples per
key, sequence gaps, whether every publisher's end-of-stream arrived). Message log times are
simulation time, so Foxglove and replays see the flight's own clock. The file is always
finished, also on errors and Ctrl-C, so a log that was being written is never lost.

A recorder killed outright (SIGKILL, power) loses at most the last FLUSH_S: the open chunk is
closed and written through to the file every FLUSH_S of wall time, and the flight's metadata
is written when the flight starts as well as at its end (`gcs salvage` reads such a log).
"""
from __future__ import annotations

import json
import math
import threading
import time
from pathlib import Path

from mcap.writer import CompressionType, Writer

from landing_contract import bus
from landing_contract.host import host_info
from landing_contract.ports import Ports

LIBRARY = "incline-sitl recorder"
FLUSH_S = 0.5          # [s] wall time between chunks written through to the file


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
    def __init__(self, ports: Ports, path: Path, session=None):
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
        self.events: list[dict] = []
        self.host = host_info()          # here, not at close: a dead stack's stop stays quick
        self._event_cv = threading.Condition(self._lock)
        self.closed = False
        self._pending = 0                # messages in the open chunk
        self._mav_channel = self.w.register_channel(
            topic=f"/sitl/{ports.instance}/mavlink/gcs", message_encoding="mavlink2", schema_id=0,
            metadata={"description": "raw MAVLink 2 frames received on the GCS link"})
        self._mav_seq = 0
        self.own_session = session is None
        self.session = session or bus.open_session(ports, "recorder")
        self._sub = bus.subscribe_all(self.session, ports.instance, self._on_sample)
        self._eos_q = self.session.declare_queryable(bus.eos_ack_key(ports.instance), self._on_eos_query)
        self._flusher = threading.Thread(target=self._flush_loop, name="recorder-flush", daemon=True)
        self._flusher.start()

    def _flush_loop(self) -> None:
        while True:
            time.sleep(FLUSH_S)
            with self._lock:
                if self.closed:
                    return
                self._flush_chunk()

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

    def _on_sample(self, suffix: str, payload: bytes) -> None:
        if suffix.startswith("control/"):
            return
        for raw in bus.split(payload):
            try:
                sample = bus.decode(raw)
            except ValueError:
                continue
            self._write(suffix, raw, sample)

    def _write(self, suffix: str, payload: bytes, sample: dict) -> None:
        t, seq = float(sample.get("t", 0.0)), int(sample.get("seq", 0))
        with self._lock:
            if self.closed:
                return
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
            if suffix.endswith("/eos"):
                self.eos[suffix.split("/")[0]] = sample["last_seq"]
                self.eos_t[suffix.split("/")[0]] = t
            if suffix == "vehicle/episode":
                self.events.append(sample)
                self._event_cv.notify_all()

    def mavlink_frame(self, raw: bytes) -> None:
        with self._lock:
            if self.closed:
                return
            ns = int(round(self.t_latest * 1e9))
            self._mav_seq += 1
            self.w.add_message(self._mav_channel, log_time=ns, publish_time=ns, data=raw,
                               sequence=self._mav_seq & 0xFFFFFFFF)
            self._pending += 1

    def wait_event(self, event: str, timeout: float, episode: int | None = None) -> dict | None:
        end = time.monotonic() + timeout
        with self._lock:
            while True:
                for e in self.events:
                    if e.get("event") == event and episode in (None, e.get("episode")):
                        return e
                left = end - time.monotonic()
                if left <= 0:
                    return None
                self._event_cv.wait(left)

    def latest_event(self, event: str, episode: int | None = None) -> dict | None:
        with self._lock:
            for e in reversed(self.events):
                if e.get("event") == event and episode in (None, e.get("episode")):
                    return e
        return None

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
