"""A campaign worker's stack, kept across flights and reset over the bus, flies a flight exactly
as a fresh stack does: what came before leaves nothing in the next flight's log."""
import json

import pytest

from gcs.flight import Flight
from landing_contract.ports import free_instance, release_instance
from sitl.stack import Stack

from .test_lockstep_flight import payloads, scenario

pytestmark = pytest.mark.integration


def flight_channels(log, seed: int) -> dict[str, list]:
    """A flight's bus channels as they are, but for its episode events: only its own (a fresh
    stack's log also holds the start of the vehicle's default episode), without the stack's
    episode counter; and no end-of-stream samples (a kept stack's processes do not close)."""
    out = {k: v for k, v in payloads(log).items() if not k.endswith("/eos")}
    events = []
    for raw in out.pop("vehicle/episode"):
        e = json.loads(raw)
        if e["event"] == "start" and e["info"]["scenario"]["seed"] != seed:
            continue
        del e["episode"], e["seq"]
        events.append(e)
    out["vehicle/episode"] = events
    return out


def test_a_kept_stack_flies_bit_identical_to_a_fresh_one(tmp_path):
    fresh = Flight(scenario(), log_dir=tmp_path, log_name="fresh.mcap", verbose=False).run()
    inst = free_instance(70)
    st = Stack(inst, "lockstep", paused=True, quiet=True)
    st.start()
    try:
        # another controller, world and seed first, then the fresh flight's own scenario
        other = scenario(controller={"variant": "proposed", "params": {"ALPHA_MRAC": 20.0}},
                         world={"incline_deg": 14.0, "friction": "low"}, seed=4)
        first = Flight(other, log_dir=tmp_path, log_name="kept1.mcap", verbose=False, stack=st).run()
        again = Flight(scenario(), log_dir=tmp_path, log_name="kept2.mcap", verbose=False, stack=st).run()
        assert st.dead() is None, "the kept stack must still run after its flights"
    finally:
        st.stop()
        release_instance(inst)
    assert first.integrity["complete"] and again.integrity["complete"], (first.integrity, again.integrity)
    assert again.outcome == fresh.outcome and again.J == fresh.J
    seed = scenario()["seed"]
    a, b = flight_channels(fresh.log, seed), flight_channels(again.log, seed)
    assert len(a["vehicle/episode"]) == 3                 # start, impact, end
    assert sorted(a) == sorted(b)
    for topic in a:
        assert a[topic] == b[topic], f"{topic} differs between a fresh and a kept stack"
