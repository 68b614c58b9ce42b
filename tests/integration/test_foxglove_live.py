"""`sitl up` live in Foxglove: a real client of Foxglove's WebSocket protocol (what the Foxglove
app speaks) connects to ws://127.0.0.1:8765+N, sees the channels advertised with Foxglove's
well-known schemas, subscribes, and decodes what arrives with the Foxglove SDK's descriptors.
Real time: run under the heavy lock."""
from __future__ import annotations

import json
import struct
import time

import pytest
import websocket
from foxglove import messages as fx
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from gcs.foxglove_live import port

from .stacks import sitl_up

pytestmark = pytest.mark.integration
INSTANCE = 45


@pytest.fixture(scope="module")
def stack():
    with sitl_up(INSTANCE, banner_lines=5) as s:
        yield s


def sdk_class(name: str):
    sdk = getattr(fx, name.split(".")[1])().get_schema()
    pool = descriptor_pool.DescriptorPool()
    for f in descriptor_pb2.FileDescriptorSet.FromString(bytes(sdk.data)).file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


def test_a_foxglove_client_sees_the_scene_and_the_vehicle_live(stack):
    _, banner = stack
    url = f"ws://127.0.0.1:{port(INSTANCE)}"
    assert url in "".join(banner)
    ws = None
    end = time.monotonic() + 20
    while ws is None:
        try:
            ws = websocket.create_connection(url, subprotocols=["foxglove.sdk.v1"], timeout=5)
        except OSError:
            if time.monotonic() > end:
                raise
            time.sleep(0.2)
    try:
        channels = {}
        while not {"scene", "vehicle/tf", "vehicle/truth", "gps"} <= {c["topic"].split("/", 3)[3]
                                                                      for c in channels.values()}:
            msg = ws.recv()
            if isinstance(msg, str):
                m = json.loads(msg)
                if m["op"] == "advertise":
                    channels.update({c["id"]: c for c in m["channels"]})
        by_topic = {c["topic"]: c for c in channels.values()}
        scene = by_topic[f"/sitl/{INSTANCE}/scene"]
        tf = by_topic[f"/sitl/{INSTANCE}/vehicle/tf"]
        assert scene["schemaName"] == "foxglove.SceneUpdate" and scene["encoding"] == "protobuf"
        assert tf["schemaName"] == "foxglove.FrameTransform"
        assert by_topic[f"/sitl/{INSTANCE}/vehicle/truth"]["encoding"] == "json"
        gps = by_topic[f"/sitl/{INSTANCE}/gps"]
        assert gps["schemaName"] == "foxglove.LocationFix"
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": 1, "channelId": scene["id"]}, {"id": 2, "channelId": tf["id"]},
            {"id": 3, "channelId": gps["id"]}]}))
        Scene, Tf = sdk_class("foxglove.SceneUpdate"), sdk_class("foxglove.FrameTransform")
        Fix = sdk_class("foxglove.LocationFix")
        entities, transforms, fixes = set(), 0, []
        end = time.monotonic() + 20
        while time.monotonic() < end and not ({"ground", "platform", "vehicle"} <= entities
                                              and transforms > 10 and fixes):
            msg = ws.recv()
            if isinstance(msg, bytes) and msg[0] == 1:              # messageData
                sub, = struct.unpack_from("<I", msg, 1)
                data = msg[1 + 4 + 8:]
                if sub == 1:
                    entities |= {e.id for e in Scene.FromString(data).entities}
                elif sub == 2:
                    t = Tf.FromString(data)
                    assert (t.parent_frame_id, t.child_frame_id) == ("world", "vehicle")
                    transforms += 1
                else:
                    fixes.append(Fix.FromString(data))          # the simulated GPS, off the GCS link
        assert {"ground", "platform", "vehicle"} <= entities
        assert transforms > 10
        assert fixes and abs(fixes[0].latitude - 47.397742) < 1e-3
    finally:
        ws.close()
