"""A log survives a killed recorder: SIGKILL `gcs land` (the recorder is in it) mid-flight;
`gcs salvage` and `gcs score` recover at least 99 % of the bus samples published before the
last second, with the flight's metadata, and never a traceback."""
import json
import os
import signal
import subprocess
import sys
import time

import pytest

from benchmarks.edge_probes import listen_arrivals
from gcs.salvage import read
from landing_contract.ports import Ports, free_instance, release_instance

pytestmark = pytest.mark.integration


def test_a_killed_recorders_log_is_salvaged(tmp_path):
    n = free_instance(57)
    release_instance(n)
    ports = Ports(n)
    p = subprocess.Popen([sys.executable, "-m", "gcs.cli", "land", "--instance", str(n), "--controller",
                          "baseline", "--log-dir", str(tmp_path)], stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True)
    seen: dict = {}
    session = None
    try:
        for line in p.stdout:
            if "gcs: flying" in line:
                break
        session, _sub = listen_arrivals(ports, seen)
        time.sleep(2.5)                # mid-flight: a lockstep landing flies ~12 s at ~3x real time
        t_kill = time.monotonic()
        os.kill(p.pid, signal.SIGKILL)
        p.wait()
    finally:
        if p.poll() is None:
            p.kill()
        if session is not None:
            session.close()
    (log,) = tmp_path.glob("*.mcap")
    s = read(log)
    assert not s.complete and s.chunks > 0
    got = {(m_topic(s, r.channel_id), r.sequence) for r in s.records if hasattr(r, "channel_id")}
    before = {k for k, t in seen.items() if t < t_kill - 1.0}
    kept = len(before & got) / len(before)
    print(f"\nsalvage: {s.messages} messages in {s.chunks} chunks; {len(before)} bus samples"
          f" published before the last second, {kept:.2%} of them recovered")
    assert len(before) > 1000 and kept >= 0.99
    flight = [r for r in s.records if getattr(r, "name", "") == "flight"]
    assert flight and json.loads(flight[0].metadata["scenario"])["controller"]["variant"] == "baseline"
    # gcs score on the killed log: a table and what was salvaged, no traceback
    r = subprocess.run([sys.executable, "-m", "gcs.cli", "score", str(log)], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0 and "Traceback" not in r.stderr and "salvaged" in r.stdout
    r = subprocess.run([sys.executable, "-m", "gcs.cli", "salvage", str(log)], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0 and "recovered" in r.stdout
    assert read(log.with_name(log.stem + ".salvaged.mcap")).complete


def m_topic(s, channel_id: int) -> str:
    return s.channels[channel_id].topic.split("/", 3)[3]       # /sitl/<N>/<suffix>
