"""A plant with an effect switched off gets the controller parameters that match it
(gcs.flight.EFFECT_PARAMS), flown in the real lockstep stack."""
import pytest

from gcs.flight import Flight
from landing_contract.scenario import defaults, merge

pytestmark = pytest.mark.integration


def test_a_plant_without_rotor_reaction_gets_no_yaw_prefilter(tmp_path, capsys):
    """`proposed` with the `gyroscopic` and `flapping` effects off: YAW_JR_COMP's pre-filter,
    which cancels the rotors' spin-up reaction, is switched off with them. With it on, the same
    flight yawed through ±150°, tipped over and fell off the platform (the filter is then a
    0.19 s lag in the yaw loop)."""
    sc = merge(defaults(), {"world": {"incline_deg": 8.0}, "mission": {"impact_speed": 0.8},
                            "plant": {"effects": {"gyroscopic": False, "flapping": False}},
                            "seed": 0})
    r = Flight(sc, log_dir=tmp_path, log_name="no-gyro.mcap").run()
    assert "gyroscopic is off in the plant: YAW_JR_COMP = 0" in capsys.readouterr().out
    assert r.outcome.success, r.outcome
