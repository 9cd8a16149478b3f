"""Graded alerts (core.alerts, docs/math.md section 14): the raw levels from the tubes, the
hysteresis and persistence filter, the avoider's alerts on real encounters and the campaign's
lead times and nuisance counts."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from reach_ca.campaign.flight import alert_columns
from reach_ca.campaign.statistics import NEAR_FACTOR, alert_summary
from reach_ca.core.online.alerts import ALERT_LEVELS, Alert, AlertFilter, AlertSettings, Assessment, assess, level_rank
from reach_ca.core.sim.closed_loop import avoider_for
from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.scenarios.scenario import load_scenario
from reach_ca.core.design.verify import SeparationReport

SCENARIOS = Path(__file__).resolve().parents[1] / "config" / "scenarios"


def report(times, margins):
    m = np.asarray(margins, dtype=float)
    i, j = np.unravel_index(np.argmin(m), m.shape)
    return SeparationReport(np.asarray(times, float), m, np.zeros(m.shape + (3,)), float(m[i, j]), times[i], int(j),
                            1e-6)


def raw(level, ttl=None):
    return Assessment("a", level, ttl, 0.0, None, None)


# -- raw levels --------------------------------------------------------------------------------

def test_assess_grades_each_track_from_its_own_margins():
    t = [0.0, 1.0, 2.0, 3.0]
    bound = report(t, [[1.0, 1.0, 1.0], [0.5, -0.1, 1.0], [-0.2, -0.3, 1.0], [-0.4, -0.5, 1.0]])
    design = report(t, [[1.0, 1.0, 1.0], [0.5, 0.2, 1.0], [0.1, -0.01, 1.0], [0.1, -0.2, 1.0]])
    big = assess(["a", "b", "c"], bound, design, mean_alpha=0.9)
    assert [big[k].level for k in "abc"] == ["preventive", "warning", "none"]
    assert big["a"].time_to_loss == 2.0            # the full-bound tube's first negative margin
    assert big["b"].time_to_loss == 2.0            # the best design's first negative margin
    assert big["c"].time_to_loss is None
    small = assess(["a", "b", "c"], bound, design, mean_alpha=0.2, settings=AlertSettings(corrective_fraction=0.5))
    assert [small[k].level for k in "abc"] == ["corrective", "warning", "none"]
    no_design = assess(["a", "b", "c"], bound, None, None)
    assert no_design["b"].level == "preventive" and no_design["b"].time_to_loss == 1.0


def test_assess_and_settings_reject_bad_input():
    with pytest.raises(InvalidInput, match="2 track ids"):
        assess(["a", "b"], report([0.0], [[1.0]]))
    with pytest.raises(InvalidInput, match="corrective_fraction"):
        AlertSettings(corrective_fraction=0.0)
    with pytest.raises(InvalidInput, match="hysteresis"):
        AlertSettings(hysteresis=-1.0)


# -- hysteresis and persistence -----------------------------------------------------------------

def run(filt, seq, dt=0.25):
    shown = []
    for k, lv in enumerate(seq):
        out = filt.update(k * dt, {"a": raw(lv)} if lv else {}, tracked=["a"] if lv else [])
        shown.append(out[0].level if out else "none")
    return shown


def test_hysteresis_holds_a_level_through_a_short_drop():
    f = AlertFilter(AlertSettings(hysteresis=1.0))
    shown = run(f, ["none", "warning", "none", "none", "warning"] + ["preventive"] * 6)
    assert shown[:5] == ["none", "warning", "warning", "warning", "warning"]
    # Lowered one hysteresis (4 updates of 0.25 s) after the computed level dropped for good.
    assert shown[5:] == ["warning", "warning", "warning", "warning", "preventive", "preventive"]


def test_persistence_ignores_a_one_update_spike_and_shows_a_lasting_level():
    f = AlertFilter(AlertSettings(hysteresis=0.0, persistence=0.5))
    assert run(f, ["none", "warning", "none", "none"]) == ["none"] * 4
    f = AlertFilter(AlertSettings(hysteresis=0.0, persistence=0.5))
    assert run(f, ["warning"] * 4) == ["none", "none", "warning", "warning"]


def test_a_track_that_is_gone_is_cleared_after_the_hysteresis():
    f = AlertFilter(AlertSettings(hysteresis=0.5))
    f.update(0.0, {"a": raw("corrective")}, ["a"])
    assert f.update(0.25, {}, ["a"])[0].level == "corrective"      # still tracked, not assessed: held
    assert f.update(0.5, {}, [])[0].level == "corrective"          # gone: computed none, held
    assert f.update(1.0, {}, []) == ()                             # lowered to none and forgotten


@settings(max_examples=60, deadline=None)
@given(st.lists(st.sampled_from(ALERT_LEVELS), min_size=1, max_size=40),
       st.lists(st.floats(0.05, 0.5), min_size=40, max_size=40), st.floats(0.0, 2.0))
def test_shown_level_is_between_the_computed_one_and_the_recent_maximum(levels, gaps, hysteresis):
    """With no persistence the shown level is never below the computed one (an alert is never
    late), and never above the highest level computed within the last hysteresis (plus the one
    update before it: the hold starts at the first lower update)."""
    f = AlertFilter(AlertSettings(hysteresis=hysteresis))
    times = np.cumsum([0.0] + gaps[:len(levels) - 1])
    for k, (t, lv) in enumerate(zip(times, levels)):
        out = f.update(float(t), {"a": raw(lv)}, ["a"])
        shown = level_rank(out[0].level)
        assert shown >= level_rank(lv)
        recent = [level_rank(levels[i]) for i in range(k + 1) if times[i] >= t - hysteresis - 1e-9]
        before = [level_rank(levels[i]) for i in range(k + 1) if times[i] < t - hysteresis - 1e-9][-1:]
        assert shown <= max(recent + before)


# -- the avoider --------------------------------------------------------------------------------

def plan_at_start(name, **track_changes):
    sc = load_scenario(SCENARIOS / f"{name}.yaml")
    av = avoider_for(sc)
    av.update_ego(sc.ego)
    for tr in sc.design_tracks if sc.yaw == 0 else sc.tracks:
        av.update_track(replace(tr, **track_changes))
    return av, av.plan(0.0)


def test_avoider_warns_with_the_time_to_loss_when_no_safe_set_exists():
    av, plan = plan_at_start("infeasible")
    (alert,) = plan.alerts
    assert plan.level == "ERROR" and alert.level == "warning" and alert.track_id == "intruder_1"
    # The loss comes at the first time the designed tube's verified margin is negative.
    sep = plan.check.separation
    first = sep.times[np.argmax(sep.margins[:, 0] < -1e-6)]
    assert alert.time_to_loss == pytest.approx(first)


def test_avoider_grades_a_designed_encounter_and_a_far_track():
    av, plan = plan_at_start("head_on")
    (alert,) = plan.alerts
    assert plan.level == "OK"
    # Held at Ubar the ego's tube meets the intruder's (margin before design -3.9 m): at least
    # preventive, and corrective exactly when the designed sets' mean size is below the fraction.
    expect = "corrective" if plan.tube.alpha.mean() < av.settings.alerts.corrective_fraction else "preventive"
    assert alert.level == expect and 0 < alert.time_to_loss <= 5.0
    av2, far = plan_at_start("head_on", position=np.array([30.0, 20.0, 0.0]))
    assert [a.level for a in far.alerts] == ["none"] and far.alerts[0].time_to_loss is None


# -- the campaign's numbers ----------------------------------------------------------------------

def alert(level):
    return Alert("j1", level, level, None, 0.0)


def test_alert_columns_measure_the_lead_of_each_level_before_the_loss():
    times = np.arange(0.0, 6.01, 0.5)
    ego = np.zeros((len(times), 3))
    gap = 5.0 - times                               # closes at 1 m/s: below 1 m after t = 4 s
    intr = np.stack([gap, np.zeros_like(gap), np.zeros_like(gap)], axis=1)[None]
    plans = [{"t": t, "alerts": (alert(lv),)} for t, lv in
             [(0.0, "none"), (1.0, "preventive"), (2.0, "corrective"), (2.5, "preventive"), (3.0, "warning")]]
    row = alert_columns(plans, times, ego, intr, ["j1"], 1.0)
    assert row["loss_time"] == pytest.approx(4.0)   # the segment [4, 4.5] s goes below 1 m
    assert row["preventive_lead_s"] == pytest.approx(3.0)
    assert row["corrective_lead_s"] == pytest.approx(2.0)
    assert row["warning_lead_s"] == pytest.approx(1.0)
    assert row["max_alert"] == "warning"
    # Raised to >= preventive once (never back to none), to corrective twice, to warning once.
    assert (row["preventive_raises"], row["corrective_raises"], row["warning_raises"]) == (1, 2, 1)
    never = alert_columns(plans, times, ego, intr + 10.0, ["j1"], 1.0)
    assert never["loss_time"] == "" and never["warning_lead_s"] == ""


def test_alert_summary_lists_late_warnings_and_counts_nuisance_only_far_from_conflict():
    def row(i, nominal, loss="", warning="", raises=(0, 0, 0)):
        return {"index": i, "seed": 0, "separation": 1.0, "nominal_min_distance": nominal, "loss_time": loss,
                "loss_intruder": "j1" if loss != "" else "", "max_alert": "warning" if any(raises) else "none",
                "preventive_lead_s": warning, "corrective_lead_s": warning, "warning_lead_s": warning,
                "preventive_raises": raises[0], "corrective_raises": raises[1], "warning_raises": raises[2]}
    rows = [row(0, 0.2, 3.0, 2.0, (1, 1, 1)), row(1, 0.3, 3.0, 0.5, (1, 1, 1)), row(2, 0.4, 3.0, "", (1, 0, 0)),
            row(3, NEAR_FACTOR * 1.0 + 0.1, raises=(2, 1, 0)), row(4, 0.9, raises=(3, 3, 3)), row(5, 9.0)]
    s = alert_summary(rows)
    assert s["losses"] == 3 and s["warned_ahead"] == 1
    assert [d["index"] for d in s["not_warned_ahead"]] == [1, 2]
    assert s["lead_s"]["warning"]["losses_with_it"] == 2 and s["lead_s"]["warning"]["min"] == 0.5
    far = s["never_near"]
    assert far["encounters"] == 2                                    # rows 3 and 5
    assert far["alerts_raised"] == {"preventive": 2, "corrective": 1, "warning": 0}
    assert far["encounters_with_alert"] == {"preventive": 1, "corrective": 1, "warning": 0}


def test_a_design_report_grades_its_intruders():
    import reach_ca

    report = reach_ca.design(load_scenario(SCENARIOS / "infeasible.yaml"), nonlinear_samples=0)
    (a,) = report.alerts.values()
    after = report.after
    assert report.status == "unsafe" and a.level == "warning"
    assert a.time_to_loss == pytest.approx(after.times[np.argmax(after.margins[:, 0] < -1e-6)])
    assert report.to_dict()["alerts"] == {"intruder_1": {"level": "warning", "time_to_loss_s": a.time_to_loss}}
