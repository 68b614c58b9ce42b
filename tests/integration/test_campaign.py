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
