"""`no_nn` (§3.1.1 "Ablation without Neural Network"): ZMP anchoring on a non-adaptive PD.

The paper: "the Ablation without Neural Network functions as a classical linear PID/PD
controller. By attempting to execute ZMP anchoring using strictly proportional-derivative
feedback without adaptive learning, it isolates the failure modes of linear controllers" (§3.1.1),
and in Task 1-2: "an Ablation without Neural Network (ZMP anchoring governed by a non-adaptive
PD controller)".

Removed (`removes`, mapped in `proposed.PARTS`): the network -- Ŵ, V̂ and the adaptive bound ĉ1
with their laws (Eq. 10, 17-19), the Ŵᵀ Φ of Eq. 13, ‖Ẑ‖ of Eq. 11, α_mrac of Remark 1. The
inner loop is then u_base = K_nn_eff K_d r̄_c + K_z Z_B r̄_c, with no learned state: Eq. 12 at
ĉ1 ≡ 0 is a fixed function of ‖r̄_c‖ (the paper names the dynamic gain expansion among the
rules, which this ablation keeps). Everything else is `proposed`: the ZMP anchoring with its
phase latch, modes and hinge, the TD lock, α_pd, the outer loop, the filters, the allocation.
"""
from __future__ import annotations

from .base import register
from .proposed import CascadeController, Features, defaults_for


@register("no_nn")
class NoNN(CascadeController):
    removes = frozenset({"network"})
    features = Features.without(removes)
    defaults = defaults_for(features)
