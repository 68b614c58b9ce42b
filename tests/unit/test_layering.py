"""The ground station stands on the contract: scoring, exporting and drawing a log import
nothing of the autopilot (what both need lives in landing_contract/)."""
import subprocess
import sys


def test_gcs_score_tlog_and_foxglove_do_not_import_the_autopilot():
    code = ("import sys, gcs.score, gcs.tlog, gcs.foxglove_scene, gcs.events, gcs.recorder;"
            "bad = sorted(m for m in sys.modules if m == 'autopilot' or m.startswith('autopilot.'));"
            "print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr


def test_the_autopilots_filter_is_the_contracts():
    from autopilot.control import filters
    from landing_contract import fhan
    assert filters.TrackingDifferentiator is fhan.TrackingDifferentiator and filters.fhan is fhan.fhan
