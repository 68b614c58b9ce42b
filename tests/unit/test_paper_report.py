"""`gcs report --paper`: figures per controller and the paper's orderings, on constructed rows."""
import pytest

from gcs.paper import FIG_J, Row, figures, orderings, verdicts


def row(c, ok, reason="settled", J=None, zmp=(0.1, 0.5), task=1):
    return Row(task, c, ok, reason, J if J is not None else (100.0 if ok else 20000.0), 1.0,
               0.5 if ok else None, 0.1 if ok else None, *zmp)


def test_figures_count_failures_by_reason_and_average_the_landings():
    fs = figures([row("proposed", True, J=50.0), row("proposed", False, "tilt"),
                  row("proposed", False, "separation", zmp=(0.3, 2.0)), row("baseline", True, zmp=(None, None))])
    p = fs["proposed"]
    assert (p.n, p.landed, p.tilt, p.separation, p.unsettled) == (3, 1, 1, 1, 0)
    assert p.J_total == pytest.approx(40050.0) and p.J_worst == 20000.0
    assert p.t_stab == 0.5 and p.drift == 0.1                     # over the landing only
    assert p.zmp_rmse == pytest.approx((0.1 + 0.1 + 0.3) / 3) and p.zmp_max == 2.0
    assert fs["baseline"].zmp_rmse is None
    assert list(fs) == ["baseline", "proposed"]                   # the paper's order


def test_task_orderings_follow_the_figures_and_are_judged_on_the_numbers():
    # Task 3 ranks baseline first (Fig. 6): its neighbours' orderings say so
    claims = [o.claim for o in orderings(3)]
    assert claims[0] == "baseline has a lower penalty than no_nn"
    assert "proposed tips over less than baseline (trading rollover for sliding)" in claims
    # the ranking's 3 neighbours and the headline, baseline against proposed
    assert [c for c in claims if "penalty" in c][3] == "baseline has a lower penalty than proposed"
    assert sorted(FIG_J[1], key=FIG_J[1].get) == ["proposed", "no_rules", "no_nn", "baseline"]
    rs = ([row("proposed", True, J=10.0, zmp=(0.10, 0.4))] * 2 + [row("no_rules", True, J=20.0, zmp=(0.11, 0.6))] * 2
          + [row("no_nn", False, "tilt", zmp=(0.30, 0.9)), row("no_nn", True, J=30.0, zmp=(0.30, 0.9))]
          + [row("baseline", True, J=5.0, zmp=(None, None))] * 2)
    v = {o.claim: (holds, numbers) for o, holds, numbers in verdicts(figures(rs), 1)}
    assert v["proposed has a lower penalty than no_rules"][0] is True
    assert v["no_nn has a lower penalty than baseline"] == (False, "J_mean no_nn 10,015 vs baseline 5 (+200200.00%)")
    assert v["proposed survives more of the grid than no_nn"][0] is True
    assert v["proposed survives more of the grid than no_rules"][0] is False     # a tie is no expansion
    assert v["proposed's worst ZMP estimate error is below no_nn's"][0] is True
    assert v["the three ZMP controllers' mean ZMP errors differ negligibly"][0] is False   # 0.20 m apart
    partial = verdicts(figures([row("proposed", True)]), 1)
    assert all(holds is None and numbers.startswith("not flown") for _, holds, numbers in partial)
