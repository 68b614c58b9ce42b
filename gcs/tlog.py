"""`gcs export-tlog LOG`: a flight log's GCS-link frames as a .tlog (MAVProxy's, QGC's and
MAVExplorer's telemetry log: each frame preceded by its wall time, microseconds since the
Unix epoch, 64-bit big-endian), both directions, in the order they passed."""
from __future__ import annotations

import base64
import json
import struct
from pathlib import Path

from mcap.reader import make_reader

from .recorder import MAVLINK_TOPIC


def export_tlog(log: str | Path, out: str | Path | None = None) -> tuple[Path, int]:
    """(the .tlog written, frames in it). `out` defaults to the log's name with .tlog."""
    log = Path(log)
    out = Path(out) if out is not None else log.with_suffix(".tlog")
    rows = []
    with open(log, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            if channel.topic.endswith("/" + MAVLINK_TOPIC) and channel.message_encoding == "json":
                rec = json.loads(message.data)
                rows.append((message.log_time, message.sequence, rec["wall_us"], base64.b64decode(rec["frame"])))
    rows.sort(key=lambda r: (r[0], r[1]))
    with open(out, "wb") as f:
        for _t, _seq, wall_us, frame in rows:
            f.write(struct.pack(">Q", wall_us) + frame)
    return out, len(rows)
