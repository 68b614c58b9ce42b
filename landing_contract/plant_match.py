"""Controller parameters matched to the plant: which parameters model an effect of the plant,
and the value that matches a plant with that effect switched off ([plant.effects]). The ground
station sets them unless the scenario sets them itself, as an airframe's parameters are matched
to its vehicle; declared here, beside the scenario, so `gcs` holds no controller gain.
"""
from __future__ import annotations

#: effect -> {parameter: value with the effect off}. YAW_JR_COMP's pre-filter cancels the rotors'
#: spin-up reaction J_r Ω̇ (App. B.2, A12, the `gyroscopic` effect); on a plant without it the
#: filter is a 0.19 s lag in the yaw loop, and with `gyroscopic` and `flapping` off `proposed`
#: and `no_nn` yawed through ±150°, tipped over in the air and fell off the platform (seed 0,
#: 8°, 0.8 m/s)
EFFECT_PARAMS: dict[str, dict[str, float]] = {"gyroscopic": {"YAW_JR_COMP": 0.0}}
