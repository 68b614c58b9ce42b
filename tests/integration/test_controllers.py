"""The paper's controllers (`proposed`, `no_nn`) flown closed loop in the real lockstep stack.

Real processes, the full plant (per-flight perturbation, ESC, BEMT, ground effect, LuGre,
IMU and estimator noise and delays), five flights, each flown once per module and shared by the
tests (~2 min). Lockstep flights are deterministic for a seed; the figures measured when the
tests were written:

* hover above the platform with a 0.1 m CoM offset ([plant] com_offset = [0.1, 0, -0.03],
  seed 3, 6 s hold): RMS of truth p - control p_ref over the last 4 s of the hold 50.7 mm
  (`proposed`) vs 57.7 mm (`no_nn`), ratio 0.88 (before the mission's references were
  smoothed, modes.py: 52.6 vs 59.3 mm, the figures of the experiments below). Both are a
  steady x offset: the attitude loop has no integral, so the offset's ~1 N m is held by a ~4°
  attitude error whose thrust tilt the position loop holds with ~5 cm. The network does not learn it, and no learning rate makes it:
  Eq. 17's forcing is weighted by M̂_x (Î ≈ 0.01 kg m² on the attitude rows) and its leakage
  κ‖r̄_c‖ŴΓ_W is not, so the equilibrium Ŵ = Φ (M̂_x r̄_c)ᵀ / (κ‖r̄_c‖) does not depend on Γ_W
  and its output ‖Ŵᵀ Φ‖ ≲ ΣΦ² Î / κ with κ = ĉ1/Z_B ≈ (γ/σ_c1) ‖r̄_c‖ / Z_B stays a few rad/s²
  against the ~90 rad/s² the offset needs. Measured: GAMMA_W_SCALE ×10⁴, ×10⁵, ×10⁶ give
  51.9, 52.2, 50.3 mm (‖Ŵ‖_F 4.0, 7.1, 8.3); only a smaller κ helps (SIGMA_C1 = 300 with
  ×10⁴: 40.4 mm, but that flight crashed on landing). The 11 % that `proposed` gains comes from
  the attitude gain K_nn_eff K_d,in + K_z (‖Ẑ‖_F + Z_B), ~13 % higher with the network: the V̂ in
  Eq. 11's ‖Ẑ‖_F and Eq. 12's expansion (K_nn_eff ≈ 33 under the persistent error vs Z_B = 16.4
  in `no_nn`). With NN_LEAK_MX = 1 (Eq. 17's leakage weighted by M̂_x like its forcing, see
  mrac.py) and GAMMA_W_SCALE ×10⁵ the network does take part: its pitch output (telemetry
  `nn_theta`) reaches -6 rad/s² (43.2 mm) and with GAMMA_V ×10 -12 to -16 rad/s², ~15 % of
  the torque (38.4 mm, ratio 0.65); but V̂ then grows Hebbian-fashion, the larger ‖V̂‖ stiffens
  Eq. 11's robust gain until roll limit-cycles, ĉ1 and so κ rise and the output collapses (15 s
  hold: 50.4 vs 58.4 mm, 0.86). A larger V̂(0) (NN_V_INIT 0.3-1.0) gives 34-37 mm, through the
  robust gain alone (network output ~1 rad/s²) and with the same roll limit cycle. With V̂
  held at its draw (GAMMA_V = 0), NN_LEAK_MX = 1 and GAMMA_W_SCALE = 100 (×7·10⁴) a 15 s hold
  gives 39.3 mm against 58.0 mm (ratio 0.68) without the collapse, but the pitch output stays
  at -4.5 rad/s² (~5 % of the torque): the gain is ‖Ŵ‖_F (3.5) in Eq. 11's robust gain again.
  The bound behind all of these: with ĉ1 at Eq. 19's equilibrium (γ/σ_c1) ‖r̄_c‖, Eq. 17's
  steady output on a row is at most ΣΦ² M̂_jj Z_B σ_c1 / (γ ‖r̄_c‖) ≤ 30 · 2.19 · M̂_jj / ‖r̄_c‖,
  i.e. ≤ 0.66/‖r̄_c‖ rad/s² with Î ≈ 0.01 kg m², against ~90 rad/s² needed at ‖r̄_c‖ ≈ 0.8:
  Eq. 17 as printed cannot cancel the offset whatever Γ_W is (with NN_LEAK_MX the bound is
  66/‖r̄_c‖, reached only with every hidden unit saturated, which V̂(0) = ±0.1 does not give).
* m̂ after take-off against the drawn mass: +1.0 % (`proposed`), +0.3 % (`no_nn`).
* steep incline, 45°, 5 m/s (vertical approach, high friction). Single flights there are
  chaotic: the outcome flips with 0.1 m/s of impact speed, and with the last bits of the
  floating point, which differ between CPUs (numpy and OpenBLAS pick their kernels by CPU;
  a lockstep flight is the same on one machine, not across machines). The case kept before,
  seed 3, landed with `proposed` on the machine it was picked on and tips over with both on
  another (AMD EPYC, AVX2). What does carry from machine to machine is the rate: over seeds
  1-6 at 45°/5 m/s `proposed` lands 5 of 6 on both machines, `baseline` 4 of 6 on the first
  and 2 of 6 on the second (`gcs campaign`, 40°/45°/50° x 4/5/6 m/s x seeds 1-6 on the
  second: `baseline` 30/54, `proposed` 34/54; at 45° and seeds 2, 4, 5, impact speeds 4.8 to
  5.2 m/s: `baseline` lands 5 of 15, `proposed` 10 of 15). So the regression test keeps the
  sweep, not one draw: it flies seeds in a fixed order at 45°/5 m/s and requires a seed where
  `baseline` tips over and `proposed`, on the same plant draw, lands. Such a seed came up in 3
  of 6 seeds on the second machine (the first is seed 2) and in 1 of 6 on the first (seed 3);
  at that lower rate twenty seeds without one would happen about 3 % of the time, at the
  pooled rate (1 in 3) 0.03 %. Twenty without one signal a regression. With a forward idle
  on the approach the larger CoM-offset draws cannot descend fast (proposed.py, F_IDLE_LAND).
  Before the approach reference was leashed (modes.py) its reference ran up to 16 m ahead and
  the inner loop's z row reached -3600 m/s².
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from gcs.flight import Flight
from landing_contract.scenario import defaults, merge

pytestmark = pytest.mark.integration

SEED = 3
HOLD_S = 6.0
SETTLED_S = 4.0              # the last seconds of the hold that count as settled
COM_OFFSET = [0.1, 0.0, -0.03]

# the steep sweep: seeds in this order at 45°, 5 m/s until `baseline` tips over where `proposed`
# lands (see the module docstring); both with their defaults
STEEP = {"incline_deg": 45.0, "impact_speed": 5.0}
STEEP_SEEDS = (2, 3, 4, 5, 1, *range(6, 21))
NONE_FOUND = "no seed where baseline tips over and proposed lands (outcomes flown: {})"


def scenario(variant: str, **sections) -> dict:
    s = merge(defaults(), {"world": {"incline_deg": 10.0, "friction": "high"},
                           "mission": {"impact_speed": 1.0, "approach": "vertical"},
                           "controller": {"variant": variant}, "seed": SEED})
    return merge(s, sections)


def read_log(path: Path) -> dict[str, list[dict]]:
    """Channel suffix ("vehicle/truth", "autopilot/control", ...) -> its JSON messages."""
    out: dict[str, list[dict]] = {}
    with open(path, "rb") as f:
        for _s, ch, m in make_reader(f).iter_messages(log_time_order=True):
            if not ch.topic.startswith("/sitl/"):
                continue
            try:
                msg = json.loads(m.data)
            except ValueError:
                continue
            out.setdefault(ch.topic.split("/", 3)[-1], []).append(msg)
    return out


def hold_window(control: list[dict]) -> tuple[float, float]:
    """(t0, t1) of the longest stretch with a constant position reference before the landing:
    the mode's hold above the platform (it starts when the reference arrives, so the vehicle's
    arrival transient is inside it)."""
    t = np.array([c["t"] for c in control])
    p = np.array([c["p_ref"] for c in control])
    same = np.all(np.abs(np.diff(p, axis=0)) < 1e-9, axis=1)
    best, start = (0, 0), None
    for i, s in enumerate(np.r_[same, False]):
        if s and start is None:
            start = i
        elif not s and start is not None:
            if i - start > best[1] - best[0]:
                best = (start, i)
            start = None
    return float(t[best[0]]), float(t[best[1]])


def hover_rms(log: dict) -> float:
    """RMS of truth p - control p_ref over the last SETTLED_S of the hold [m]."""
    ctl = log["autopilot/control"]
    t0, t1 = hold_window(ctl)
    assert t1 - t0 >= HOLD_S, (t0, t1)
    ts = np.array([c["t"] for c in ctl])
    keep = (ts >= t1 - SETTLED_S) & (ts <= t1)
    ref = {round(c["t"], 4): c["p_ref"] for c, k in zip(ctl, keep) if k}
    err = [np.subtract(m["p"], ref[round(m["t"], 4)]) for m in log["vehicle/truth"]
           if round(m["t"], 4) in ref]
    assert len(err) > 100, len(err)
    err = np.array(err)
    return float(math.sqrt(np.mean(np.sum(err * err, axis=1))))


def true_mass(log: dict) -> float:
    start = [e for e in log["vehicle/episode"] if e["event"] == "start"][-1]
    return float(start["info"]["plant"]["draw"]["mass"])


@pytest.fixture(scope="module")
def hover(tmp_path_factory):
    """`proposed` and `no_nn` with a 0.1 m CoM offset, holding above the platform, then landing."""
    d = tmp_path_factory.mktemp("hover")
    out = {}
    for v in ("proposed", "no_nn"):
        sc = scenario(v, plant={"com_offset": COM_OFFSET}, mission={"hold_s": HOLD_S})
        r = Flight(sc, log_dir=d, log_name=f"hover-{v}.mcap", verbose=False).run()
        out[v] = (r, read_log(r.log))
    return out


def steep_scenario(variant: str, case: dict) -> dict:
    return scenario(variant, world={"incline_deg": case["incline_deg"]},
                    mission={"impact_speed": case["impact_speed"]}, seed=case["seed"])


def impact_speed(r) -> float:
    return float(np.linalg.norm(r.outcome.v_impact))


@pytest.fixture(scope="module")
def steep(tmp_path_factory):
    """The first seed of STEEP_SEEDS where `baseline` tips over and `proposed` lands, with both
    flights; {"seed": None, "flown": ...} if there is none."""
    d = tmp_path_factory.mktemp("steep")
    flown = {}
    for seed in STEEP_SEEDS:
        case = {**STEEP, "seed": seed}
        run = {}
        for v in ("baseline", "proposed"):
            run[v] = Flight(steep_scenario(v, case), log_dir=d, log_name=f"steep-{v}-s{seed}.mcap",
                            verbose=False).run()
            flown[(seed, v)] = run[v].outcome.reason
            if v == "baseline" and run[v].outcome.reason != "tilt":
                break                                   # baseline did not tip: next seed
        if len(run) == 2 and run["proposed"].outcome.success:
            return {"seed": seed, **run, "flown": flown}
    return {"seed": None, "flown": flown}


def test_hover_flights_land(hover):
    for v, (r, _log) in hover.items():
        assert r.outcome.success, (v, r.outcome)


def test_proposed_holds_position_better_than_no_nn(hover):
    """§3.1.1: the ablation without the network holds a CoM offset less well (measured ratio
    0.88, see the module docstring for why it is not larger)."""
    rms = {v: hover_rms(log) for v, (_r, log) in hover.items()}
    assert rms["proposed"] < 0.06, rms
    assert rms["proposed"] < 0.95 * rms["no_nn"], rms


@pytest.mark.parametrize("variant", ["proposed", "no_nn"])
def test_mass_estimate_within_3_percent(hover, variant):
    """§2.3.5: m̂ after take-off (its value once the learning window has locked it, read at
    the end of the hold) against the plant's drawn mass."""
    _r, log = hover[variant]
    ctl = log["autopilot/control"]
    _t0, t1 = hold_window(ctl)
    m_hat = [c["internals"]["m_hat"] for c in ctl if c["t"] <= t1][-1]
    assert m_hat == pytest.approx(true_mass(log), rel=0.03)


@pytest.mark.timeout(1800)                  # the sweep's fixture: up to 40 flights
def test_baseline_tips_over_on_a_steep_incline(steep):
    """§3.2, Task 1: unconditional symmetric reverse thrust at a fast one-leg touchdown on a
    steep high-friction incline rolls the vehicle over its downhill legs."""
    assert steep["seed"] is not None, NONE_FOUND.format(steep["flown"])
    b = steep["baseline"]
    assert not b.outcome.success and b.outcome.reason == "tilt", b.outcome
    assert impact_speed(b) == pytest.approx(STEEP["impact_speed"], rel=0.1)


@pytest.mark.timeout(1800)
def test_proposed_lands_where_baseline_tips_over(steep):
    """§3.2: on the same incline, at the same commanded impact speed and plant draw."""
    assert steep["seed"] is not None, NONE_FOUND.format(steep["flown"])
    p = steep["proposed"]
    assert impact_speed(p) == pytest.approx(STEEP["impact_speed"], rel=0.1), p.outcome.v_impact
    assert p.outcome.success, p.outcome
