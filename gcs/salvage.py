"""`gcs salvage LOG`: recover a log whose recorder was killed before it finished the file.

Such a log has no summary and ends inside a record (the chunk being written). Its records are
read in order, as MCAP's stream reader does, up to the first that is not whole; every intact
chunk's schemas, channels and messages, and every metadata record, are written to a complete
MCAP (`<stem>.salvaged.mcap`, or in memory for `gcs score`), with a `salvage` metadata record
saying how much was recovered.
"""
from __future__ import annotations

import io
import json
from dataclasses import dataclass, field
from pathlib import Path

from mcap.records import Channel, Chunk, DataEnd, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer


@dataclass
class Salvage:
    path: Path
    size: int                       # bytes in the file
    read: int = 0                   # bytes of whole records
    chunks: int = 0
    messages: int = 0
    complete: bool = False          # the file was finished (footer read): nothing to salvage
    stopped: str = ""               # why reading stopped before the end
    schemas: dict = field(default_factory=dict)
    channels: dict = field(default_factory=dict)
    records: list = field(default_factory=list)     # Message and Metadata in file order

    def summary(self) -> str:
        if self.complete:
            return f"{self.path} is complete ({self.messages} messages in {self.chunks} chunks)"
        return (f"{self.path}: recovered {self.messages} messages in {self.chunks} intact chunks"
                f" ({self.read} of {self.size} bytes, {self.read / max(self.size, 1):.1%});"
                f" the rest was lost ({self.stopped or 'the file ends inside a record'})")


def read(path: str | Path) -> Salvage:
    path = Path(path)
    out = Salvage(path, path.stat().st_size)
    with open(path, "rb") as f:
        reader = StreamReader(f, emit_chunks=True, record_size_limit=out.size)
        try:
            for rec in reader.records:
                if isinstance(rec, Chunk):
                    inner = breakup_chunk(rec)
                    out.chunks += 1
                    for r in inner:
                        _take(out, r)
                else:
                    _take(out, rec)
                out.read = f.tell()          # the reader reads record by record
                if isinstance(rec, Footer):
                    out.complete = True
                    break
        except Exception as e:            # a truncated or torn record: the end of what is whole
            out.stopped = type(e).__name__ + (f": {e}" if str(e) else "")
    return out


def _take(out: Salvage, r) -> None:
    if isinstance(r, Schema):
        out.schemas[r.id] = r
    elif isinstance(r, Channel):
        out.channels[r.id] = r
    elif isinstance(r, Message):
        out.messages += 1
        out.records.append(r)
    elif isinstance(r, Metadata):
        out.records.append(r)
    elif isinstance(r, DataEnd):
        pass


def write(s: Salvage, dest) -> None:
    """The recovered records as a complete MCAP into `dest` (a path or a binary file)."""
    w = Writer(dest, compression=CompressionType.ZSTD)
    w.start(profile="", library="incline-sitl salvage")
    schema_ids = {sid: w.register_schema(sc.name, sc.encoding, sc.data) for sid, sc in s.schemas.items()}
    channel_ids = {cid: w.register_channel(ch.topic, ch.message_encoding,
                                           schema_ids.get(ch.schema_id, 0), ch.metadata)
                   for cid, ch in s.channels.items()}
    for r in s.records:
        if isinstance(r, Metadata):
            w.add_metadata(r.name, r.metadata)
        elif r.channel_id in channel_ids:
            w.add_message(channel_ids[r.channel_id], r.log_time, r.data, r.publish_time, r.sequence)
    w.add_metadata("salvage", {"source": str(s.path), "messages": str(s.messages),
                               "chunks": str(s.chunks), "bytes_read": str(s.read),
                               "bytes_total": str(s.size), "stopped": s.stopped})
    w.finish()


def salvage_to_memory(path: str | Path) -> tuple[Salvage, io.BytesIO]:
    s = read(path)
    buf = io.BytesIO()
    write(s, buf)
    buf.seek(0)
    return s, buf


def salvaged_path(path: Path) -> Path:
    return path.with_name(path.stem + ".salvaged.mcap")


def main_salvage(path: str | Path) -> tuple[int, str]:
    """(exit code, the line to print) of `gcs salvage LOG`."""
    path = Path(path)
    if not path.exists():
        return 2, f"gcs: no such log {path}"
    s = read(path)
    if s.complete:
        return 0, f"gcs: {s.summary()}; nothing to salvage"
    if not s.channels and not s.records:
        return 2, f"gcs: {path}: nothing could be recovered ({s.stopped or 'not an MCAP file'})"
    dest = salvaged_path(path)
    with open(dest, "wb") as f:
        write(s, f)
    meta = [r for r in s.records if isinstance(r, Metadata) and r.name == "flight"]
    when = json.loads(meta[-1].metadata.get("outcome", "{}")).get("reason", "") if meta else ""
    return 0, f"gcs: {s.summary()}; written to {dest}" + (f" (flight metadata: {when})" if when else "")
