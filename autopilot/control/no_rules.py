"""`no_rules` (§3.1.1 "Ablation without ZMP Rules"): a conventional MRAC under the ZMP anchoring.

The paper: "the Ablation without ZMP Rules operates precisely as a Conventional MRAC. By
utilizing standard neural adaptation but deactivating our proposed dynamic phase-locking and
bounding modifications, it proves that standard MRAC suffers from fatal parameter wind-up"
(§3.1.1), and in Task 1-2: "an Ablation without ZMP Rules (MRAC-ZMP operating without dynamic
gain expansion and phase-latch constraints)"; §1: "Standard static leakage modifications fail
to contain these escalating gradients".

Removed (`removes`, mapped in `proposed.PARTS`):
- the dynamic gain expansion (Eq. 12): K_nn_eff ≡ Z_B;
- the dynamic leakage κ = ĉ1/Z_B (Eq. 17-18), the bounding modification: the standard static
  leakage κ = KAPPA_STATIC instead (ĉ1 is still integrated by Eq. 19, for telemetry only);
- the phase latch with its modes (Alg. 1 lines 24-29, 38-40): L_snap never engages, so no snap
  and no reverse-idle hinge; Mode 1 runs while N_legs <= 2 and the kill-switch with C_max at
  N_legs >= 3 (lines 37, 42 do not need the latch).
Everything else is `proposed`: the network and its adaptation, the robustifier (Eq. 11), the
ZMP estimate, penetration, barrier and Mode-1 torque, the attitude-TD lock at touchdown (§2.3.1,
the outer loop's), α_pd and α_mrac (Remark 1: the contact flag's discrete expansion, not the
latch), the outer loop, the filters, the allocation.
"""
from __future__ import annotations

from .base import register
from .proposed import CascadeController, Features, defaults_for


@register("no_rules")
class NoRules(CascadeController):
    removes = frozenset({"dynamic_gain", "dynamic_leakage", "phase_latch"})
    features = Features.without(removes)
    defaults = defaults_for(features)
