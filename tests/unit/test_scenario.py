"""Scenario files: bad keys and values get one sentence naming file, key and expectation."""
import pytest

from landing_contract.scenario import ScenarioError, defaults, load, merge


def test_defaults_are_valid_and_overrides_merge():
    s = merge(defaults(), {"world": {"incline_deg": 25}, "seed": 4})
    assert s["world"]["incline_deg"] == 25.0 and s["seed"] == 4 and s["world"]["friction"] == "high"


@pytest.mark.parametrize("bad, words", [
    ({"world": {"inclne_deg": 5}}, ["world.inclne_deg", "incline_deg"]),
    ({"world": {"friction": "icy"}}, ["world.friction", "'high'", "'low'"]),
    ({"mission": {"impact_speed": "fast"}}, ["mission.impact_speed", "float"]),
    ({"colour": 1}, ["colour"]),
    ({"world": {"incline_deg": 95}}, ["incline_deg"]),
])
def test_bad_scenarios_name_the_key(tmp_path, bad, words):
    with pytest.raises(ScenarioError) as e:
        merge(defaults(), bad, "my.toml")
    msg = str(e.value)
    assert msg.startswith("my.toml:") and "\n" not in msg
    for w in words:
        assert w in msg


def test_load_reports_file_and_toml_errors(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text("[world]\nincline_deg = = 3\n")
    with pytest.raises(ScenarioError, match="s.toml: not valid TOML"):
        load(f)
    with pytest.raises(ScenarioError, match="no such scenario file"):
        load(tmp_path / "missing.toml")
    f.write_text('seed = 7\n[world]\nincline_deg = 30\nfriction = "low"\n')
    s = load(f)
    assert s["seed"] == 7 and s["world"]["friction"] == "low"


def test_tables_merge_key_by_key():
    """A table (controller.params, plant.params.<effect>) given again adds to the base's keys
    instead of replacing the table; a key given again wins."""
    base = merge(defaults(), {"controller": {"params": {"TD_ATT_R": 50.0, "PHI_MAX": 1.0}},
                              "plant": {"params": {"esc": {"eta_brake": 0.5}}}})
    s = merge(base, {"controller": {"params": {"PHI_MAX": 0.6}},
                     "plant": {"params": {"esc": {"cutoff_hz": 50.0}, "imu": {"seed": 1}}}})
    assert s["controller"]["params"] == {"TD_ATT_R": 50.0, "PHI_MAX": 0.6}
    assert s["plant"]["params"] == {"esc": {"eta_brake": 0.5, "cutoff_hz": 50.0}, "imu": {"seed": 1}}
    assert base["controller"]["params"] == {"TD_ATT_R": 50.0, "PHI_MAX": 1.0}   # not mutated


def test_campaign_axis_on_a_parameter_keeps_the_scenarios_parameters():
    from gcs.campaign import expand
    sc = merge(defaults(), {"controller": {"variant": "proposed", "params": {"TD_ATT_R": 50.0}},
                            "campaign": {"controller.params.PHI_MAX": [0.6, 0.8]}})
    flights = expand(sc)
    assert [p for p, _ in flights] == [{"controller.params.PHI_MAX": 0.6},
                                       {"controller.params.PHI_MAX": 0.8}]
    assert [s["controller"]["params"] for _, s in flights] == [
        {"TD_ATT_R": 50.0, "PHI_MAX": 0.6}, {"TD_ATT_R": 50.0, "PHI_MAX": 0.8}]


def test_every_shipped_scenario_file_loads_and_expands():
    from pathlib import Path

    from gcs.campaign import expand
    files = sorted((Path(__file__).parents[2] / "scenarios").glob("*.toml"))
    assert len(files) >= 7
    for f in files:
        flights = expand(load(f), str(f))
        assert flights, f
