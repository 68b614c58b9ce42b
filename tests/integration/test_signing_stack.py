"""A stack started with a signing key: a ground station with the key commands it; one with
another key, an unsigned one, and a replay of a signed frame are refused, and the autopilot
says how many frames it refused."""
import time

import pytest

from gcs.client import GroundStation
from landing_contract.mavlink import incline_landing as d
from landing_contract.mavudp import MavUdp, load_key, local
from landing_contract.ports import Ports, free_instance, release_instance
from sitl.stack import Stack

pytestmark = pytest.mark.integration


def test_only_the_keys_holder_commands_a_signed_stack(tmp_path):
    keyfile = tmp_path / "key"
    keyfile.write_text("a passphrase for this stack\n")
    n = free_instance(62)
    stack = Stack(n, "lockstep", "baseline", paused=True, quiet=True, signing_key=str(keyfile))
    stack.start()
    gs = GroundStation(Ports(n), key=load_key(keyfile))
    wrong, plain = MavUdp.ephemeral(255, 191), MavUdp.ephemeral(255, 192)
    wrong.sign(load_key(keyfile)[::-1])
    try:
        gs.wait_heartbeat(30, lambda: None)
        gs.command(d.MAV_CMD_REQUEST_MESSAGE, d.MAVLINK_MSG_ID_SYS_STATUS)      # accepted
        arm = d.MAVLink_command_long_message(1, 1, d.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        to = local(Ports(n).autopilot_gcs)
        wrong.send([arm], to)
        plain.send([arm], to)
        replay = gs.link.pack([d.MAVLink_command_long_message(
            1, 1, d.MAV_CMD_REQUEST_MESSAGE, 0, d.MAVLINK_MSG_ID_SYS_STATUS, 0, 0, 0, 0, 0, 0)])
        gs.link.send_raw(replay, to)
        plain.send_raw(replay, to)                       # the same signed bytes again
        end = time.monotonic() + 5.0
        said = []                     # reported once a second: the three may come in parts
        while time.monotonic() < end and sum(int(t.split()[1]) for t in said) < 3:
            gs.poll(0.05)
            said = [t for t in gs.statustext if "badly signed" in t]
        assert said and sum(int(t.split()[1]) for t in said) == 3, said
        assert not gs.heartbeat.base_mode & d.MAV_MODE_FLAG_SAFETY_ARMED
        assert wrong.recv() == [] and plain.recv() == []          # nothing signed reached them
    finally:
        gs.close()
        wrong.close()
        plain.close()
        stack.stop()
        release_instance(n)


def signed_frames(log) -> tuple[int, int]:
    """(GCS-link frames in a log, how many of them signed), both directions."""
    import base64
    import json

    from mcap.reader import make_reader

    from gcs.recorder import MAVLINK_TOPIC
    n = signed = 0
    with open(log, "rb") as f:
        for _s, ch, m in make_reader(f).iter_messages():
            if ch.topic.endswith("/" + MAVLINK_TOPIC):
                frame = base64.b64decode(json.loads(m.data)["frame"])
                n += 1
                signed += frame[0] == 0xFD and bool(frame[2] & d.MAVLINK_IFLAG_SIGNED)
    return n, signed


def hil_link_counts(log) -> dict:
    """The vehicle's link counts of the flight's episode end (sitl/vehicle.py link_counts)."""
    import json

    from mcap.reader import make_reader
    with open(log, "rb") as f:
        for _s, ch, m in make_reader(f).iter_messages():
            if ch.topic.endswith("/vehicle/episode"):
                ev = json.loads(m.data)
                if ev.get("event") == "end":
                    return ev["link"]
    return {}


def test_a_signed_stack_flies_and_lands(tmp_path):
    """`gcs land --signing-key`: its own stack signs the GCS and the HIL link; the flight lands,
    every GCS frame is signed and the vehicle refused nothing of the autopilot's."""
    from gcs.flight import Flight
    from landing_contract.scenario import defaults, merge
    keyfile = tmp_path / "key"
    keyfile.write_text("another passphrase\n")
    n = free_instance(64)
    release_instance(n)
    sc = merge(defaults(), {"world": {"incline_deg": 9.0}, "seed": 4})
    r = Flight(sc, instance=n, log_dir=tmp_path, verbose=False, signing_key=str(keyfile)).run()
    assert r.outcome.success, r.outcome.reason
    frames, signed = signed_frames(r.log)
    assert frames > 100 and signed == frames
    counts = hil_link_counts(r.log)
    assert counts.get("hil_signed") == 1 and "dropped_signature" not in counts, counts
