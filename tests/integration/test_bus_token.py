"""The simulation control on the bus (reset, pause, resume) answers only to a session that
presents the stack's token, kept in a file only its user can read; `state` stays open."""
import json
import stat
import time

import pytest

from landing_contract import bus
from landing_contract.ports import Ports, free_instance, release_instance
from sitl.stack import Stack

pytestmark = pytest.mark.integration


def session(ports: Ports):
    return bus.open_client(ports)


def ask(s, instance: int, verb: str, token: str | None = None) -> dict | None:
    for r in s.get(bus.control_key(instance, verb), payload=b"{}", timeout=3.0, attachment=token):
        if r.ok is not None:
            return json.loads(r.ok.payload.to_bytes())
    return None


def test_control_needs_the_token(tmp_path):
    n = free_instance(64)
    stack = Stack(n, "lockstep", "baseline", paused=True, quiet=True)
    stack.start()
    s = None
    try:
        f = bus.token_file(n)
        assert stat.S_IMODE(f.stat().st_mode) == 0o600 and bus.read_token(n) == stack.token
        s = session(Ports(n))
        end = time.monotonic() + 30
        state = None
        while state is None and time.monotonic() < end:
            state = ask(s, n, "state")                      # open: read-only
        assert state and state["ok"] and state["paused"]
        for verb in ("resume", "pause", "reset"):
            for token in (None, "0" * 32):
                reply = ask(s, n, verb, token)
                assert reply == {"ok": False, "error": f"'{verb}' needs the stack's token ({f})"}
        assert ask(s, n, "state")["paused"]                 # nothing changed
        assert ask(s, n, "resume", bus.read_token(n))["ok"]
        assert not ask(s, n, "state")["paused"]
        assert ask(s, n, "pause", bus.read_token(n))["ok"]
    finally:
        if s is not None:
            s.close()
        stack.stop()
        release_instance(n)
    assert not bus.token_file(n).exists()
