"""The contract's controller declaration (landing_contract/controllers.py) against the
autopilot's controllers, and the scenario checked whole against it before anything starts."""
import math
import subprocess
import sys

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.control import load_variants
from autopilot.gcs_link import ParamTable
from landing_contract import controllers
from landing_contract.scenario import ScenarioError, defaults, load, merge, validate


def test_the_autopilots_parameters_are_the_declared_ones():
    registry = load_variants()
    assert sorted(registry) == controllers.variant_names()      # CTRL_VARIANT numbering
    for name, cls in registry.items():
        table = controllers.VARIANTS[name]
        assert set(cls.defaults) == set(table), name
        for k, v in cls.defaults.items():
            assert table[k].default == v, (name, k)
            assert v in table[k].range, (name, k)
            assert len(k) <= 16                                  # a MAVLink param_id


def _table(variant="baseline"):
    registry = load_variants()
    box = {"ctl": registry[variant]()}

    def switch(n):
        box["ctl"] = registry[n]()
    return ParamTable(sorted(registry), lambda: box["ctl"], switch), box


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf, 1e30, -1.0])
def test_param_set_outside_the_declared_range_is_refused(value):
    params, box = _table()
    before = dict(box["ctl"].params)
    ok, why = params.set("PD_KP_XY", value, armed=False)
    assert not ok and "PD_KP_XY" in why
    ok, why = params.set("CTRL_VARIANT", value, armed=False)
    assert not ok and box["ctl"].name == "baseline"
    assert box["ctl"].params == before


def test_param_set_inside_the_range_is_applied():
    params, box = _table()
    assert params.set("PD_KP_XY", 3.0, armed=False) == (True, "")
    assert box["ctl"].params["PD_KP_XY"] == 3.0
    assert params.set("CTRL_VARIANT", controllers.variant_names().index("proposed"), armed=False)[0]
    assert box["ctl"].name == "proposed"


# every number of the default scenario, by its dotted key
def _number_keys(node, key=""):
    if isinstance(node, bool):
        return []
    if isinstance(node, (int, float)):
        return [key]
    if isinstance(node, dict):
        return [k for kk, v in node.items() for k in _number_keys(v, f"{key}.{kk}" if key else kk)]
    if isinstance(node, list):
        return [k for i, v in enumerate(node) for k in _number_keys(v, f"{key}[{i}]")]
    return []


def _set(s, dotted, value):
    parts = dotted.replace("[", ".[").split(".")
    node = s
    for p in parts[:-1]:
        node = node[int(p[1:-1])] if p.startswith("[") else node[p]
    last = parts[-1]
    if last.startswith("["):
        node[int(last[1:-1])] = value
    else:
        node[last] = value


_BASE = merge(defaults(), {"plant": {"com_offset": [0.01, 0.0, 0.0], "airframe": {"mass": 1.5}},
                           "controller": {"params": {"K_Z": 4.0}}, "world": {"platform_height": 1.0}})
KEYS = [k for k in _number_keys(_BASE) if k != "seed"]


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(KEYS), st.sampled_from([math.nan, math.inf, -math.inf]))
def test_a_non_finite_number_anywhere_is_one_sentence_naming_file_and_key(key, value):
    import copy
    s = copy.deepcopy(_BASE)
    _set(s, key, value)
    with pytest.raises(ScenarioError) as e:
        validate(s, "my.toml")
    msg = str(e.value)
    assert msg.startswith("my.toml:") and "\n" not in msg and key.split("[")[0] in msg


@pytest.mark.parametrize("over, words", [
    ({"controller": {"variant": "nope"}}, ["controller.variant", "baseline", "proposed"]),
    ({"controller": {"params": {"NOPE": 1.0}}}, ["controller.params.NOPE", "no parameter"]),
    ({"controller": {"variant": "baseline", "params": {"K_Z": 1.0}}}, ["K_Z", "baseline"]),
    ({"controller": {"params": {"K_Z": -2.0}}}, ["K_Z", "[0, 1e+06]"]),
    ({"mission": {"altitude": -1.0}}, ["mission.altitude"]),
    ({"episode": {"horizon_s": 0.0}}, ["episode.horizon_s"]),
    ({"seed": -1}, ["seed"]),
])
def test_controller_and_ranges_are_checked(over, words):
    with pytest.raises(ScenarioError) as e:
        merge(defaults(), over, "my.toml")
    for w in words:
        assert w in str(e.value)


def test_every_shipped_scenario_is_valid():
    from pathlib import Path

    from gcs.campaign import expand
    for f in sorted(Path(__file__).resolve().parents[2].glob("scenarios/*.toml")):
        s = load(f)
        if "campaign" in s:
            assert expand(s, str(f))


def test_a_bad_file_starts_nothing_and_leaves_no_log(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[mission]\naltitude = nan\n")
    logs = tmp_path / "logs"
    r = subprocess.run([sys.executable, "-m", "gcs.cli", "land", "--scenario", str(bad),
                        "--log-dir", str(logs)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [f"gcs: {bad}: key 'mission.altitude' must be a finite"
                                             " number, not nan"]
    assert not logs.exists()
    r = subprocess.run([sys.executable, "-m", "gcs.cli", "land", "--param", "NOPE=1",
                        "--log-dir", str(logs)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "NOPE" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not logs.exists()


def test_a_campaign_with_a_bad_point_flies_nothing(tmp_path):
    from gcs.campaign import Campaign
    f = tmp_path / "c.toml"
    f.write_text('[campaign]\n"controller.variant" = ["baseline", "proposed"]\n'
                 '"controller.params.K_Z" = [1.0]\n')
    with pytest.raises(ScenarioError, match="controller.variant = 'baseline'.*K_Z"):
        Campaign(f, log_dir=tmp_path / "logs")
    assert not (tmp_path / "logs").exists()
