"""Campaign results: the heatmaps (a panel per controller, other axes summed) and the report."""
from __future__ import annotations

import json
import sqlite3
import xml.etree.ElementTree as ET

import pytest

from gcs.campaign import COLUMNS, SCHEMA
from gcs.heatmap import colour, heatmap_svg

NS = "{http://www.w3.org/2000/svg}"


def db(rows, scenario="{}"):
    con = sqlite3.connect(":memory:")
    con.execute(SCHEMA)
    for key, ok, J in rows:
        con.execute(f"INSERT INTO flights ({', '.join(COLUMNS)}) VALUES "
                    f"({', '.join('?' * len(COLUMNS))})",
                    (json.dumps(key), scenario, ok, "settled" if ok else "tilt", None, None, None,
                     J, *[None] * (len(COLUMNS) - 8)))
    con.commit()
    return con


def test_panels_cells_totals_and_failures():
    rows = []
    for v in ("baseline", "proposed"):
        for a in (10.0, 30.0):
            for s in (0.5, 1.5, 2.5):
                for seed in (1, 2):
                    fail = v == "baseline" and a == 30.0 and s == 2.5 and seed == 2
                    rows.append(({"controller.variant": v, "world.incline_deg": a,
                                  "mission.impact_speed": s, "seed": seed},
                                 0 if fail else 1, 20000.0 if fail else a + s))
    svg = ET.fromstring(heatmap_svg(db(rows)))
    cells = svg.findall(f".//{NS}rect[@class='cell']")
    assert len(cells) == 2 * 2 * 3                     # seeds are summed into one cell
    titles = [c.find(f"{NS}title").text for c in cells]
    assert any("baseline: world.incline_deg 30.0, mission.impact_speed 2.5: J = 20,032.5, 1/2"
               in t for t in titles), titles
    assert len(svg.findall(f".//{NS}path[@class='fail']")) == 1
    text = " ".join(t.text or "" for t in svg.iter(f"{NS}text"))
    j_base = sum(J for k, _, J in rows if k["controller.variant"] == "baseline")
    assert f"J_total = {j_base:,.1f} (11/12 landed)" in text
    assert "J_total = 258.0 (12/12 landed)" in text      # 2 seeds x (3 x 40 + 2 x 4.5)


def test_colour_scale_ends_and_order():
    assert colour(0.0) == colour(10.0) == "#440154"      # at or below J_LOW: the low end
    assert colour(20000.0) == colour(1e9) == "#fde725"   # J_fail and beyond: the high end
    assert colour(400.0, n=2) == colour(200.0)           # per flight
    greens = [int(colour(J)[3:5], 16) for J in (10, 50, 300, 3000, 20000)]
    assert greens == sorted(greens)                      # viridis' green rises monotonically


def test_no_grid_axes_is_one_sentence():
    con = db([({"controller.variant": "baseline", "seed": 1}, 1, 20.0)])
    with pytest.raises(ValueError, match="no flights with both"):
        heatmap_svg(con)


def test_gcs_report_svg(tmp_path, capsys):
    from gcs.cli import main
    path = tmp_path / "c.sqlite"
    con = sqlite3.connect(path)
    mem = db([({"controller.variant": "proposed", "world.incline_deg": 10.0,
                "mission.impact_speed": 1.0}, 1, 20.0)])
    mem.backup(con)
    con.close()
    out = tmp_path / "c.svg"
    assert main(["report", str(path), "--svg", str(out)]) == 0
    assert ET.parse(out).getroot().tag == f"{NS}svg"
    assert f"heatmaps in {out}" in capsys.readouterr().out
    assert main(["report", str(path), "--svg", str(tmp_path / "no" / "such" / "dir.svg")]) == 2
    assert "cannot write" in capsys.readouterr().err


def test_report_names_the_flights_that_ended_in_an_error():
    """A point whose stack failed has no outcome: shown as '-', left out of the totals, and named
    at the end so the user knows the totals are short (the campaign flies it again)."""
    from gcs.campaign import report
    con = db([({"controller.variant": "baseline", "world.incline_deg": 10.0}, 1, 20.0),
              ({"controller.variant": "proposed", "world.incline_deg": 10.0}, 1, 21.0)])
    assert "not flown" not in report(con)
    key = {"controller.variant": "baseline", "world.incline_deg": 22.5}
    con.execute(f"INSERT INTO flights ({', '.join(COLUMNS)}) VALUES ({', '.join('?' * len(COLUMNS))})",
                (json.dumps(key, sort_keys=True), "{}", 0, "error", None, None, None, None, None, None,
                 None, "autopilot: the vehicle went silent", None, None, "vehicle: killed"))
    out = report(con)
    assert "baseline: 1/1 landed" in out
    assert "1 flight(s) not flown to an outcome" in out and json.dumps(key, sort_keys=True) in out
    assert "flown twice" not in out                  # a failed retry is a flight not flown
    con.execute("UPDATE flights SET retried = 'vehicle: killed' WHERE J = 21.0")
    assert "1 flight(s) flown twice" in report(con)


def test_a_campaign_of_one_controller_is_labelled_with_it():
    """A campaign that does not vary the controller puts its flights under the scenario's
    controller, in the report's totals and the heatmap's panel, not under '-'."""
    from gcs.campaign import report

    rows = [({"world.incline_deg": a, "mission.impact_speed": v}, 1, a + v)
            for a in (10.0, 30.0) for v in (0.5, 1.5)]
    con = db(rows, scenario=json.dumps({"controller": {"variant": "no_rules"}}))
    assert "no_rules: 4/4 landed, J_total = 84.0" in report(con)
    titles = [t.text for t in ET.fromstring(heatmap_svg(con)).iter(f"{NS}title")]
    assert titles and all(t.startswith("no_rules: ") for t in titles), titles
