"""`baseline` (§3.1.1, "Baseline (NonZMP)"): the industry heuristic the paper compares against.

The paper: "the Baseline (NonZMP) evaluates a prevalent industry-standard heuristic (e.g., [5])
that blindly commands unconditional symmetric 100% reverse thrust without ZMP-guided geometric
awareness" (§3.1.1).

Free flight on the cascade PD (`pd.CascadePD`); once the landing-gear limit switches report
touchdown during a landing, every rotor is commanded to full reverse thrust (f_min, symmetric,
100 %) and held there, unconditionally, without any ZMP awareness. It flies on the same state
estimate as the cascade variants: the estimator stream through the same `StateFilter` with the
same parameters (SF_*), so all four meet the surface on the same estimate.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from landing_contract.airframe import NOMINAL

from .base import Controller, Estimate, Inputs, Output, register
from .estimation import StateFilter
from .pd import DEFAULTS as PD_DEFAULTS
from .pd import CascadePD


@register("baseline")
class Baseline(Controller):
    defaults = {**PD_DEFAULTS, **StateFilter.defaults,
                "BL_REV_FRAC": 1.0}   # fraction of f_min commanded at touchdown

    def reset(self) -> None:
        self.pd = CascadePD(self.params, NOMINAL)
        self.state_filter = StateFilter(self.params)
        self.touched_down = False

    def on_params_changed(self) -> None:
        self.state_filter.configure(self.params)

    def _filtered(self, x: Inputs) -> Inputs:
        """The inputs with the estimate replaced by the state filter's (as `proposed._filter`)."""
        est, imu = x.est, x.imu
        p, v, R, omega = self.state_filter.update(est.p, est.v, est.q, est.omega,
                                                  imu.specific_force, imu.gyro, x.dt)
        return replace(x, est=Estimate(t=est.t, p=p, v=v, q=self.state_filter.q, omega=omega, R=R))

    def update(self, x: Inputs) -> Output:
        x = self._filtered(x)
        if x.ref.landing and any(x.switches):
            self.touched_down = True
        if self.touched_down:
            F = np.full(4, NOMINAL.f_min * self.params["BL_REV_FRAC"])
            return Output(F, {"touchdown": 1.0})
        F, tel = self.pd.update(x)
        tel["touchdown"] = 0.0
        return Output(F, tel)
