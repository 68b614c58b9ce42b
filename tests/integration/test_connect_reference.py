"""`gcs land --connect` twice against one `sitl up`: the second flight arms with the reference of
the reset world, as the first did, not with the first flight's landing spot (issue 18)."""
import json
import os
import signal
import subprocess
import sys

import pytest
from mcap.reader import make_reader

from landing_contract.ports import free_instance, release_instance

pytestmark = pytest.mark.integration


def reference_at_arming(log) -> list[float]:
    """The controller's position reference in the first cycle flown armed."""
    armed_t, ref = None, {}
    with open(log, "rb") as f:
        for _s, ch, m in make_reader(f).iter_messages(log_time_order=True):
            s = json.loads(m.data) if ch.message_encoding == "json" else None
            if s is None:
                continue
            if ch.topic.endswith("autopilot/status") and s["armed"] and armed_t is None:
                armed_t = s["t"]
            elif ch.topic.endswith("autopilot/control"):
                ref.setdefault(s["t"], s["p_ref"])
            if armed_t is not None and armed_t in ref:
                return ref[armed_t]
    raise AssertionError(f"{log}: never armed")


def test_a_second_connect_flight_takes_the_reset_worlds_reference(tmp_path):
    n = free_instance(45)
    release_instance(n)
    up = subprocess.Popen([sys.executable, "-m", "sitl.cli", "up", "--instance", str(n), "--controller",
                           "baseline"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                          start_new_session=True)
    try:
        up.stdout.readline()
        refs = []
        for k in range(2):
            d = tmp_path / str(k)
            out = subprocess.run([sys.executable, "-m", "gcs.cli", "land", "--connect", "--instance", str(n),
                                  "--controller", "baseline", "--incline", "8", "--speed", "0.8",
                                  "--log-dir", str(d), "--exit-zero"], capture_output=True, text=True,
                                 timeout=240)
            assert out.returncode == 0, out.stdout + out.stderr
            (log,) = d.glob("*.mcap")
            refs.append(reference_at_arming(log))
        print(f"\nreference at arming: first {refs[0]}, second {refs[1]}")
        assert refs[1] == refs[0]
    finally:
        os.killpg(up.pid, signal.SIGINT)
        up.wait(timeout=20)
