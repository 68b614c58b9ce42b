"""One lockstep flight's MCAP, read as its users read it: every Foxglove channel against the
Foxglove SDK's published schema definitions (protobuf descriptors shipped in `foxglove-sdk`),
and the GCS link's frames, both ways, as a .tlog that pymavlink's own mavlogdump.py reads."""
from __future__ import annotations

import argparse
import base64
import json
import math
import shutil
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest
from foxglove import messages as fx
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory, unknown_fields
from mcap.reader import make_reader

from gcs.cli import scenario_from_args
from gcs.cli import main as gcs_main
from gcs.flight import Flight
from gcs.score import read_metadata
from landing_contract import geo

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    d = tmp_path_factory.mktemp("flight")
    a = argparse.Namespace(scenario=None, incline=10.0, friction=None, speed=0.8, approach=None,
                           controller="proposed", param=None, seed=3)
    r = Flight(scenario_from_args(a), log_dir=d, verbose=False).run()
    assert r.outcome.done
    return r.log


def sdk_class(name: str):
    """The protobuf class of a Foxglove schema, built from the SDK's own descriptor set."""
    sdk = getattr(fx, name.split(".")[1])().get_schema()
    fds = descriptor_pb2.FileDescriptorSet.FromString(bytes(sdk.data))
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return sdk, message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


def read(path):
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            yield schema, channel, message


def test_every_foxglove_channel_decodes_with_the_sdks_published_schema(log):
    decoded: dict[str, list] = {}
    classes = {}
    for schema, channel, message in read(log):
        if schema is None or not schema.name.startswith("foxglove."):
            continue
        if schema.name not in classes:
            sdk, cls = sdk_class(schema.name)
            assert schema.encoding == sdk.encoding == "protobuf" and channel.message_encoding == "protobuf"
            assert schema.data == bytes(sdk.data), f"{schema.name}: not the SDK's definition"
            classes[schema.name] = cls
        msg = classes[schema.name].FromString(message.data)
        assert len(unknown_fields.UnknownFieldSet(msg)) == 0
        decoded.setdefault(schema.name, []).append((channel.topic, msg))
    assert set(decoded) == {"foxglove.SceneUpdate", "foxglove.FrameTransform", "foxglove.Log",
                            "foxglove.LocationFix"}
    scene = decoded["foxglove.SceneUpdate"]
    ids = {e.id for _, u in scene for e in u.entities}
    assert {"ground", "platform", "vehicle", "contact_forces"} <= ids
    vehicle = next(e for _, u in scene for e in u.entities if e.id == "vehicle")
    assert vehicle.frame_locked and vehicle.frame_id == "vehicle"
    assert len(vehicle.cylinders) == 2 + 4 + 4 and len(vehicle.spheres) == 4   # arms, rotors, legs; feet
    arrows = [a for _, u in scene for e in u.entities if e.id == "contact_forces" for a in e.arrows]
    assert arrows, "no contact force drawn during the landing"
    # an arrow on the platform points along its normal (10°): its x axis, rotated, has n's tilt
    a = arrows[-1].pose.orientation
    x_axis_z = 2 * (a.x * a.z - a.w * a.y)
    assert math.degrees(math.acos(x_axis_z)) == pytest.approx(10.0, abs=0.5)
    tf = decoded["foxglove.FrameTransform"]
    assert {(m.parent_frame_id, m.child_frame_id) for _, m in tf} == {("world", "vehicle")}
    logs = [m.message for _, m in decoded["foxglove.Log"]]
    assert any(t.startswith("touchdown") for t in logs) and any(t.startswith("episode end") for t in logs)
    fix = decoded["foxglove.LocationFix"][0][1]
    assert fix.latitude == pytest.approx(geo.HOME_LAT, abs=1e-3) and fix.position_covariance_type == 2


def test_the_gcs_link_both_ways_exports_to_a_tlog_mavlogdump_reads(log, tmp_path):
    frames = [json.loads(m.data) for _, c, m in read(log) if c.topic.endswith("/mavlink/gcs")]
    ways = Counter(f["direction"] for f in frames)
    assert ways["from_autopilot"] > 100 and ways["to_autopilot"] >= 5
    sent = {f["name"] for f in frames if f["direction"] == "to_autopilot"}
    assert {"MISSION_COUNT", "MISSION_ITEM_INT", "COMMAND_LONG", "PARAM_SET", "HEARTBEAT"} <= sent
    out = tmp_path / "flight.tlog"
    assert gcs_main(["export-tlog", str(log), "-o", str(out)]) == 0
    assert out.stat().st_size == sum(8 + len(base64.b64decode(f["frame"])) for f in frames)
    dump = shutil.which("mavlogdump.py") or str(sys.executable).replace("python", "mavlogdump.py")
    r = subprocess.run([sys.executable, dump, "--format", "json", str(out)], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    rows = [json.loads(ln) for ln in r.stdout.splitlines() if ln.startswith("{")]
    assert len(rows) == len(frames)
    assert Counter(row["meta"]["type"] for row in rows) == Counter(f["name"] for f in frames)
    acks = [row for row in rows if row["meta"]["type"] == "COMMAND_ACK"]
    assert acks and all(row["data"]["result"] == 0 for row in acks)


def resolve(sample, path: str):
    """`a.b[2]` in a JSON sample, as Foxglove's message paths read it; None if absent."""
    for part in path.split("."):
        name, _, idx = part.partition("[")
        if not isinstance(sample, dict) or name not in sample:
            return None
        sample = sample[name]
        if idx:
            sample = sample[int(idx.rstrip("]"))]
    return sample


def test_the_shipped_layout_shows_channels_and_fields_the_log_has(log):
    layout = json.loads((Path(__file__).resolve().parents[2] / "foxglove" / "incline-sitl.json").read_text())
    instance = read_metadata(log)["flight"]["instance"]
    samples: dict[str, list] = {}
    topics = set()
    for _s, c, m in read(log):
        topics.add(c.topic)
        if c.message_encoding == "json" and len(samples.setdefault(c.topic, [])) < 20000:
            samples[c.topic].append(json.loads(m.data))
    cfg = layout["configById"]
    own = lambda t: t.replace("/sitl/0/", f"/sitl/{instance}/")      # noqa: E731
    assert own(cfg["3D!scene"]["followTf"]) == "vehicle" and own(next(iter(cfg["3D!scene"]["topics"]))) in topics
    assert own(cfg["RosOut!log"]["topicToRender"]) in topics and own(cfg["map!gps"]["followTopic"]) in topics
    plotted = [p["value"] for k, v in cfg.items() if k.startswith("Plot!") for p in v["paths"]]
    assert len(plotted) >= 10
    for path in plotted:
        topic, _, field = own(path).partition(".")
        assert topic in samples, f"{topic} not in the log"
        values = [resolve(x, field) for x in samples[topic]]
        assert any(isinstance(v, (int, float)) for v in values), f"{path}: no value in the log"
