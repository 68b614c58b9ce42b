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
