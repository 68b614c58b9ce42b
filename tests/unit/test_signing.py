"""MAVLink 2 signing on the GCS link's endpoint (landing_contract/mavudp.py), as the signing
spec says: only correctly signed frames, time stamps newer than the stream's last, a new
stream at most a minute behind the receiver's clock; a forged frame changes nothing."""
import time

import pytest

from landing_contract.mavlink import incline_landing as d
from landing_contract.mavudp import MavUdp, SigningKeyError, load_key, local, signing_now

KEY, OTHER = bytes(range(32)), bytes(range(1, 33))


@pytest.fixture
def pair():
    a = MavUdp.ephemeral(255, 190)
    b = MavUdp.ephemeral(1, 1)
    a.sign(KEY)
    b.sign(KEY)
    yield a, b
    a.close()
    b.close()


def hb():
    return d.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)


def got(b: MavUdp) -> list:
    b.wait(0.5)
    time.sleep(0.02)
    return [m.get_type() for m, _a, _r in b.recv()]


def test_signed_frames_pass_and_others_are_counted(pair):
    a, b = pair
    a.send([hb()], local(b.port))
    assert got(b) == ["HEARTBEAT"]
    wrong = MavUdp.ephemeral(255, 190)
    wrong.sign(OTHER)
    plain = MavUdp.ephemeral(255, 191)
    wrong.send([hb()], local(b.port))
    plain.send([hb()], local(b.port))
    assert got(b) == [] and b.dropped["signature"] == 2
    wrong.close()
    plain.close()


def test_a_replayed_frame_is_refused_also_from_another_address(pair):
    a, b = pair
    frame = a.pack([hb()])
    a.send_raw(frame, local(b.port))
    assert got(b) == ["HEARTBEAT"]
    other = MavUdp.ephemeral(255, 190)
    other.send_raw(frame, local(b.port))
    a.send_raw(frame, local(b.port))
    assert got(b) == [] and b.dropped["signature"] == 2
    other.close()


def test_a_new_stream_more_than_a_minute_old_is_refused(pair):
    a, b = pair
    a.mav.signing.timestamp = signing_now() - 2 * 6_000_000
    old = b"".join(m.pack(a.mav) for m in [hb()])          # (pack() would bring it up to now)
    a.send_raw(old, local(b.port))
    assert got(b) == [] and b.dropped["signature"] == 1
    a.send([hb()], local(b.port))
    assert got(b) == ["HEARTBEAT"]


def test_a_forged_frame_with_a_late_time_stamp_does_not_lock_the_sender_out(pair):
    a, b = pair
    forger = MavUdp.ephemeral(255, 190)
    forger.sign(OTHER)
    forger.mav.signing.timestamp = signing_now() + 10 ** 12     # far in the future
    forger.send_raw(b"".join(m.pack(forger.mav) for m in [hb()]), local(b.port))
    a.send([hb()], local(b.port))
    assert got(b) == ["HEARTBEAT"]
    forger.close()


def test_key_files(tmp_path):
    raw, hexed, phrase = tmp_path / "raw", tmp_path / "hex", tmp_path / "phrase"
    raw.write_bytes(KEY)
    hexed.write_text(KEY.hex() + "\n")
    phrase.write_text("correct horse\n")
    assert load_key(raw) == KEY and load_key(hexed) == KEY
    import hashlib
    assert load_key(phrase) == hashlib.sha256(b"correct horse").digest()
    with pytest.raises(SigningKeyError, match="cannot read the signing key"):
        load_key(tmp_path / "missing")
