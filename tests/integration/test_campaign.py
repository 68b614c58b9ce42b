"""A campaign grid flown by parallel lockstep stacks into SQLite, resumable."""
import re
import sqlite3

import pytest

from gcs.campaign import Campaign, expand, report
from landing_contract.scenario import ScenarioError, defaults, merge

pytestmark = pytest.mark.integration


def test_grid_expansion_and_bad_axes():
    sc = merge(defaults(), {"campaign": {"world.incline_deg": [5.0, 10.0],
                                         "mission.impact_speed": {"start": 0.5, "stop": 1.5, "num": 3}}})
    flights = expand(sc)
    assert len(flights) == 6
    assert {(p["world.incline_deg"], p["mission.impact_speed"]) for p, _ in flights} == \
        {(a, v) for a in (5.0, 10.0) for v in (0.5, 1.0, 1.5)}
    assert all(s["world"]["incline_deg"] == p["world.incline_deg"] for p, s in flights)
    with pytest.raises(ScenarioError, match="unknown key .world.inclne."):
        expand(merge(defaults(), {"campaign": {"world.inclne": [1.0]}}))
    with pytest.raises(ScenarioError, match="must be one of"):
        expand(merge(defaults(), {"campaign": {"world.friction": ["icy"]}}))


def test_campaign_flies_in_parallel_and_resumes(tmp_path):
    f = tmp_path / "mini.toml"
    f.write_text('name = "mini"\n[campaign]\n"world.incline_deg" = [9.0]\nseed = [2, 3]\nworkers = 2\n')
    c = Campaign(f, log_dir=tmp_path)
    con = c.run(progress=lambda *_: None)
    rows = con.execute("SELECT key, success, reason, J, log, v_impact FROM flights").fetchall()
    assert len(rows) == 2 and all(r[1] == 1 and r[2] == "settled" for r in rows), rows
    assert all(r[5] == pytest.approx(1.0, rel=0.1) for r in rows), rows   # the requested 1 m/s
    table = report(con)
    assert "2/2 landed" in table
    lines = table.splitlines()                            # a row per seed, with the speed
    assert "seed" in lines[0] and all(re.search(r" @ (0\.9|1\.0|1\.1)$", ln) for ln in lines[1:3]), table
    again = Campaign(f, log_dir=tmp_path)
    assert again.pending(again.connect()) == []          # resumable: nothing left to fly
    assert sqlite3.connect(c.db_path).execute("SELECT COUNT(*) FROM flights").fetchone()[0] == 2


def test_a_flight_whose_stack_fails_is_flown_again(tmp_path):
    """The vehicle of the first attempt is stopped (SIGSTOP) for longer than the peer timeout:
    the autopilot gives up, the stack fails; the campaign flies the point a second time on a
    fresh stack and records the outcome, with why the first attempt failed."""
    import json
    import os
    import signal
    import threading
    import time
    from pathlib import Path

    run_dir = Path(os.environ["SITL_RUN_DIR"])
    run_dir.mkdir(parents=True, exist_ok=True)
    before = set(run_dir.glob("stack-*.json"))
    f = tmp_path / "retry.toml"
    f.write_text('name = "retry"\n[campaign]\n"world.incline_deg" = [9.0]\nworkers = 1\n')
    c = Campaign(f, log_dir=tmp_path)
    lines: list[str] = []
    t = threading.Thread(target=lambda: c.run(progress=lines.append), daemon=True)
    t.start()
    end = time.monotonic() + 60
    new = set()
    while not new and time.monotonic() < end:
        time.sleep(0.1)
        new = set(run_dir.glob("stack-*.json")) - before
    assert new, "the campaign's stack did not start"
    pids = json.loads(next(iter(new)).read_text())
    logs = tmp_path / "campaigns" / "retry"
    while not list(logs.glob("*.mcap")) and time.monotonic() < end:
        time.sleep(0.1)                                   # the recorder is up: the flight is next
    time.sleep(5.0)                                       # flying
    os.kill(pids["vehicle"], signal.SIGSTOP)
    time.sleep(3.0)
    os.kill(pids["vehicle"], signal.SIGCONT)
    t.join(timeout=240)
    assert not t.is_alive()
    con = sqlite3.connect(c.db_path)
    (success, reason, error, retried), = con.execute(
        "SELECT success, reason, error, retried FROM flights").fetchall()
    assert error is None and success == 1 and reason == "settled", (error, retried, lines)
    assert retried and "silent" in retried, retried
    assert "flown twice" in lines[-1] and "flown twice" in report(con)
    assert len(list(logs.glob("*.mcap"))) == 2            # both attempts' logs kept


def test_a_signed_campaign_signs_its_stacks_and_clients(tmp_path):
    """`gcs campaign --signing-key`: each worker's stack signs its GCS and HIL links and the
    flights' ground stations sign; the flights land as unsigned ones do."""
    from tests.integration.test_signing_stack import hil_link_counts, signed_frames
    key = tmp_path / "key"
    key.write_bytes(bytes(range(32)))
    f = tmp_path / "signed.toml"
    f.write_text('name = "signed"\n[campaign]\n"world.incline_deg" = [9.0]\nseed = [5]\nworkers = 1\n')
    con = Campaign(f, log_dir=tmp_path, signing_key=str(key)).run(progress=lambda *_: None)
    (ok, reason, log), = con.execute("SELECT success, reason, log FROM flights").fetchall()
    assert ok == 1 and reason == "settled"
    frames, signed = signed_frames(log)
    assert frames > 100 and signed == frames
    assert hil_link_counts(log).get("hil_signed") == 1
    with pytest.raises(Exception, match="cannot read the signing key"):
        Campaign(f, log_dir=tmp_path, signing_key=str(tmp_path / "missing"))


def test_paper_report_of_a_two_point_grid(tmp_path):
    """`gcs report --paper` on a real 2-point copy of the 5 x 5 grid with the four controllers:
    a row per controller with the database's figures, the ZMP error scored from each log
    (bounded, none for `baseline`, which publishes no estimate), and a verdict on every one of
    Task 1's orderings."""
    from gcs.paper import orderings, paper_report

    f = tmp_path / "grid2.toml"
    f.write_text('name = "grid2"\nseed = 7\n[world]\nfriction = "high"\n[mission]\napproach = "vertical"\n'
                 '[campaign]\n"world.incline_deg" = [22.5]\n"mission.impact_speed" = [0.5, 2.5]\n'
                 '"controller.variant" = ["baseline", "no_nn", "no_rules", "proposed"]\nworkers = 2\n')
    con = Campaign(f, log_dir=tmp_path).run(progress=lambda *_: None)
    text = paper_report(con, "grid2")
    assert text.startswith("### grid2: Task 1 (high friction, vertical approach)"), text
    rows = {ln.split(" | ")[0].lstrip("| "): ln.split(" | ") for ln in text.splitlines()
            if ln.startswith("| ") and ln.split(" | ")[0].lstrip("| ") in ("baseline", "no_nn", "no_rules", "proposed")}
    assert set(rows) == {"baseline", "no_nn", "no_rules", "proposed"}, text
    for c, cells in rows.items():
        J = [r[0] for r in con.execute("SELECT J FROM flights WHERE key LIKE ?", (f'%"{c}"%',))]
        assert len(J) == 2 and cells[4] == f"{sum(J):,.0f}", (c, cells, J)
        zmp_rmse, zmp_max = cells[11], cells[12]
        if c == "baseline":
            assert zmp_rmse == zmp_max == "-", cells
        else:
            assert 0.0 < float(zmp_rmse) < 0.5 and float(zmp_rmse) <= float(zmp_max) < 3.0, cells
    verdicts = [ln for ln in text.splitlines() if ln.endswith("|") and (" holds |" in ln or " does not hold |" in ln)]
    assert len(verdicts) == len(orderings(1)), text
    assert con.execute("SELECT COUNT(*) FROM zmp_scores").fetchone()[0] == 8    # scored once, kept
    assert paper_report(con, "grid2") == text
