"""Logs: a flight never writes over an earlier flight's log, and its integrity is reported truly."""
from __future__ import annotations

from gcs.flight import Flight, unused_path
from landing_contract.scenario import defaults


def test_unused_path_counts_up(tmp_path):
    p = tmp_path / "seed7.mcap"
    assert unused_path(p) == p
    p.write_bytes(b"earlier flight")
    assert unused_path(p) == tmp_path / "seed7-2.mcap"
    (tmp_path / "seed7-2.mcap").write_bytes(b"")
    assert unused_path(p) == tmp_path / "seed7-3.mcap"


def test_flight_keeps_an_existing_log(tmp_path):
    (tmp_path / "a.mcap").write_bytes(b"earlier flight")
    f = Flight(defaults(), instance=99, log_dir=tmp_path, log_name="a.mcap", verbose=False)
    assert f.log_path == tmp_path / "a-2.mcap"
    assert (tmp_path / "a.mcap").read_bytes() == b"earlier flight"


def test_log_files_are_created_exclusively(tmp_path, monkeypatch):
    """Two flights given one name at the same moment (two `gcs land` started within a second):
    a name taken between the look and the open is skipped; neither file is shared."""
    import gcs.recorder as rec

    look = rec.unused_path

    def racing(path):                  # another flight creates the name just after our look
        out = look(path)
        if out.name == "same.mcap":
            out.write_bytes(b"the other flight")
        return out

    monkeypatch.setattr(rec, "unused_path", racing)
    f, p = rec.open_new(tmp_path / "same.mcap")
    f.close()
    assert p == tmp_path / "same-2.mcap"
    assert (tmp_path / "same.mcap").read_bytes() == b"the other flight"


def test_integrity_note_speaks_only_of_real_problems():
    from gcs.cli import integrity_note
    whole = {"complete": True, "sequence_gaps": {}, "missing_at_end": {}, "end_of_stream": ["autopilot", "vehicle"]}
    assert integrity_note(whole, False) == ""
    running = {"complete": False, "sequence_gaps": {}, "missing_at_end": {}, "end_of_stream": []}
    assert integrity_note(running, True) == ""               # `sitl up` goes on: no end of stream
    assert integrity_note(running, False) == "; log integrity: no end of stream from autopilot, vehicle"
    gaps = {**running, "sequence_gaps": {"vehicle/truth": 3}}
    assert integrity_note(gaps, True) == '; log integrity: samples lost {"vehicle/truth": 3}'
