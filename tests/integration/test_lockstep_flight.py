"""Real processes, real sockets: lockstep landings flown by `gcs`, recorded, replayed, scored."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from gcs.flight import Flight
from gcs.score import score_log
from landing_contract.scenario import defaults, merge

pytestmark = pytest.mark.integration

# channels written from wall-clock quantities (raw GCS-link frames with 1 Hz wall-time
# heartbeats, and what is drawn from them: the GPS fix and the STATUSTEXT in the log, stamped as
# they arrived; link timing statistics): everything else must be bit-identical for one seed
WALL_CLOCK_TOPICS = ("/mavlink/gcs", "/link/stats", "/gps", "/log")


def scenario(**kw):
    s = merge(defaults(), {"world": {"incline_deg": 10.0, "friction": "high"},
                           "mission": {"impact_speed": 1.0, "approach": "vertical"},
                           "controller": {"variant": "baseline"}, "seed": 11})
    return merge(s, kw)


def payloads(path: Path) -> dict[str, list[bytes]]:
    out: dict[str, list[bytes]] = {}
    with open(path, "rb") as f:
        for _s, ch, m in make_reader(f).iter_messages(log_time_order=False):
            if ch.topic.endswith(WALL_CLOCK_TOPICS):
                continue
            out.setdefault(ch.topic.split("/", 3)[-1], []).append(m.data)
    return out


@pytest.fixture(scope="module")
def two_flights(tmp_path_factory):
    d = tmp_path_factory.mktemp("logs")
    results = [Flight(scenario(), log_dir=d, log_name=f"run{i}.mcap", verbose=False).run() for i in (1, 2)]
    return results


def test_lands_on_10_degree_high_friction_incline_at_1_m_s(two_flights):
    r = two_flights[0]
    assert r.outcome.success, r.outcome
    assert r.outcome.reason == "settled"
    v = r.outcome.v_impact
    speed = (v[0] ** 2 + v[1] ** 2 + v[2] ** 2) ** 0.5
    assert speed == pytest.approx(1.0, abs=0.1), "the mission must reach the requested impact speed"
    assert r.integrity["complete"], r.integrity


def test_replayed_score_agrees_with_the_flight(two_flights):
    r = two_flights[0]
    s = score_log(r.log)
    assert s.outcome.success and s.outcome.reason == r.outcome.reason
    assert s.outcome.t_impact == pytest.approx(r.outcome.t_impact)
    assert s.J == pytest.approx(r.J)


def test_same_seed_gives_identical_recorded_payloads(two_flights):
    a, b = (payloads(r.log) for r in two_flights)
    assert set(a) == set(b) and "vehicle/truth" in a and "autopilot/control" in a
    for topic in a:
        assert len(a[topic]) == len(b[topic]), topic
        assert a[topic] == b[topic], f"{topic} differs between two runs with the same seed"


def test_defaults_set_explicitly_fly_the_same_flight(two_flights, tmp_path):
    """Every parameter of the controller written out in the scenario at its default (the stack
    sets them over MAVLink, as float32): the same flight, bit for bit."""
    from autopilot.control import load_variants
    defaults_ = dict(load_variants()["baseline"].defaults)
    r = Flight(scenario(controller={"variant": "baseline", "params": defaults_}), log_dir=tmp_path,
               log_name="explicit.mcap", verbose=False).run()
    assert payloads(r.log)["vehicle/truth"] == payloads(two_flights[0].log)["vehicle/truth"]
    assert r.J == two_flights[0].J


def end_event(path: Path) -> dict:
    with open(path, "rb") as f:
        ends = [json.loads(m.data) for _s, ch, m in make_reader(f).iter_messages()
                if ch.topic.endswith("vehicle/episode") and json.loads(m.data)["event"] == "end"]
    return ends[-1]


def test_a_jittery_lossy_link_flies_and_stays_deterministic(two_flights, tmp_path):
    """[link] on both paths (latency experiments): actuator commands 2-6 ms late, a fifth of
    them lost and a tenth duplicated; sensor samples 3-5 ms late (overtaken ones dropped), a
    tenth lost and a tenth duplicated (the autopilot answers a repeated sample from its cache).
    The flight still lands, differs from the clean one, two runs of it are bit-identical, and
    the end event counts what the wire did."""
    sc = scenario(link={"esc_jitter_ms": 4.0, "actuator_loss": 0.2, "sensor_delay_ms": 3.0,
                        "sensor_jitter_ms": 2.0, "sensor_loss": 0.1,
                        "actuator_duplication": 0.1, "sensor_duplication": 0.1})
    runs = [Flight(sc, log_dir=tmp_path, log_name=f"jit{i}.mcap", verbose=False).run() for i in (1, 2)]
    assert runs[0].outcome.success, runs[0].outcome
    a, b = payloads(runs[0].log), payloads(runs[1].log)
    assert a["vehicle/truth"] == b["vehicle/truth"] and runs[0].J == runs[1].J
    assert a["vehicle/truth"] != payloads(two_flights[0].log)["vehicle/truth"]
    link = end_event(runs[0].log)["link"]
    n = link["sensor_delivered"] + link["sensor_lost"] + link["sensor_overtaken"]
    assert link["sensor_lost"] == pytest.approx(0.1 * n, rel=0.1)
    assert link["sensor_overtaken"] > 0 and link["actuator_lost"] > 0
    assert link["actuator_duplicated"] > 0 and link["sensor_repeated"] > 0
    # the autopilot flew every delivered sample once, repeated ones not again, nothing else
    assert len(a["autopilot/control"]) == link["sensor_delivered"]
    assert end_event(two_flights[0].log)["link"] == {
        "actuator_lost": 0, "actuator_duplicated": 0,
        "sensor_delivered": len(payloads(two_flights[0].log)["vehicle/truth"]),
        "sensor_lost": 0, "sensor_overtaken": 0, "sensor_duplicated": 0, "sensor_repeated": 0}


def test_log_has_channels_schemas_and_metadata(two_flights):
    with open(two_flights[0].log, "rb") as f:
        r = make_reader(f)
        summary = r.get_summary()
        topics = {c.topic: c for c in summary.channels.values()}
        meta = {m.name: dict(m.metadata) for m in r.iter_metadata()}
    for key in ("vehicle/truth", "vehicle/episode", "autopilot/status", "autopilot/control"):
        ch = next(c for t, c in topics.items() if t.endswith(key))
        assert summary.schemas[ch.schema_id].encoding == "jsonschema"
    tf = next(c for t, c in topics.items() if t.endswith("vehicle/tf"))
    assert summary.schemas[tf.schema_id].name == "foxglove.FrameTransform"
    assert summary.schemas[tf.schema_id].encoding == "protobuf"          # the Foxglove SDK's
    flight = meta["flight"]
    assert json.loads(flight["scenario"])["seed"] == 11 and flight["seed"] == "11"
    assert json.loads(flight["outcome"])["success"] is True and "version" in flight
    assert json.loads(meta["integrity"]["complete"]) is True
    assert meta["host"]["numpy"] and meta["host"]["cpu"] and "math_env" in meta["host"]


def test_gcs_score_cli_prints_per_flight_rows_and_total(two_flights):
    logs = [str(r.log) for r in two_flights]
    out = subprocess.run([sys.executable, "-m", "gcs.cli", "score", *logs], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.count("success") == 2 and "J_total" in out.stdout


def test_a_stall_of_the_whole_stack_is_not_a_dead_peer(tmp_path):
    """Both processes stopped for 2.5 s mid-flight (as a loaded machine, or a recorder that
    back-pressures the bus, stalls them together): neither may take the other for dead, and
    the flight goes on and lands. Before landing_contract.liveness both stopped at once."""
    run_dir = Path(os.environ["SITL_RUN_DIR"])
    inst = 36
    p = subprocess.Popen([sys.executable, "-m", "gcs.cli", "land", "--incline", "10", "--speed", "1",
                          "--controller", "baseline", "--instance", str(inst), "--log-dir",
                          str(tmp_path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = p.stdout.readline()
        assert "flying" in line, line + p.stderr.read()
        time.sleep(2.0)                                  # mid-flight: taking off
        pids = json.loads((run_dir / f"stack-{inst}.json").read_text())
        for name in ("vehicle", "autopilot"):
            os.kill(pids[name], signal.SIGSTOP)
        time.sleep(2.5)
        for name in ("vehicle", "autopilot"):
            os.kill(pids[name], signal.SIGCONT)
        out, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, out + err
    assert "SUCCESS" in out and "Traceback" not in err


@pytest.mark.parametrize("victim, survivor, words", [
    ("vehicle", "autopilot", "the vehicle went silent"),
    ("autopilot", "vehicle", "the autopilot stopped answering"),
])
def test_killing_one_process_mid_flight_stops_the_other_and_gcs_within_2_s(tmp_path, victim, survivor, words):
    run_dir = Path(os.environ["SITL_RUN_DIR"])
    inst = 37 if victim == "vehicle" else 38
    p = subprocess.Popen([sys.executable, "-m", "gcs.cli", "land", "--incline", "10", "--speed", "1",
                          "--instance", str(inst), "--log-dir", str(tmp_path)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = p.stdout.readline()
        assert "flying" in line, line + p.stderr.read()
        time.sleep(2.0)                                  # mid-flight: taking off
        pids = json.loads((run_dir / f"stack-{inst}.json").read_text())
        os.kill(pids[victim], signal.SIGKILL)
        killed = time.monotonic()
        p.wait(timeout=10)
        gcs_s = time.monotonic() - killed
        err = p.stderr.read()
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode != 0
    assert gcs_s < 2.0, f"gcs took {gcs_s:.2f} s"
    assert "gcs: " in err and victim in err and "Traceback" not in err
    survivor_err = (run_dir / f"stack-{inst}-{survivor}.err").read_text()
    assert words in survivor_err, survivor_err
    assert "Traceback" not in survivor_err
    assert list(tmp_path.glob("*.mcap")), "the partial log must be kept"
