"""An encounter that stops when it is over (docs/campaign.md, "When an encounter is over"): the
ended flight is the prefix of the flight flown on to the goal, classified the same, and a fixed
slice of encounters keeps its recorded classification."""

import csv
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from reach_ca.campaign import CampaignSettings, run_encounter, sample_encounter
from reach_ca.campaign.cost import COST_COLUMNS
from reach_ca.campaign.flight import _base_of
from reach_ca.campaign.slice import CLASS_COLUMNS, classification, classify_cut, reference_row

SLICE = Path(__file__).parent / "data" / "campaign_slice_seed0.csv"
# Cheaper than the campaign's settings (2 Hz plans, no refinement), the same code path.
CHEAP = CampaignSettings(rate=2.0, refine_iterations=0)


def _ended_and_reference(seed: int, index: int, settings: CampaignSettings):
    b = _base_of(settings, None)
    ref = reference_row(seed, index, settings)
    ended = run_encounter(sample_encounter(seed, index, b.separation, settings), settings, (b.data, b.directory),
                          keep_logs=True)
    assert ref["error"] == "" and ended["error"] == ""
    return b, ref, ended


@pytest.mark.slow
def test_the_ended_flight_is_the_reference_prefix_and_is_classified_the_same():
    b, ref, ended = _ended_and_reference(0, 0, CHEAP)
    t, ego, intr = ended["logs"]["mitigated"]
    t_ref, ego_ref, intr_ref = ref["logs"]["mitigated"]
    # It ended early, when the reference flight (until both ends) says the encounter was over.
    assert ended["ended_early"] == 1 and ended["flight_time"] < ref["logs"]["goal_time"] - 1.0
    assert ended["logs"]["over_time"] == pytest.approx(ref["logs"]["over_time"])
    assert t[-1] == pytest.approx(ended["logs"]["over_time"])
    # The watch only observes: the ended flight is the reference flight's prefix, bit for bit.
    assert np.array_equal(ego, ego_ref[:len(t)]) and np.array_equal(intr, intr_ref[:, :len(t)])
    assert [p["t"] for p in ended["logs"]["plans"]] == [p["t"] for p in ref["logs"]["plans"][:len(ended["logs"]["plans"])]]
    # At its end every intruder is receding, past its closest approach and beyond the reach of the
    # ego's full-bound tube (the last plan computed 'none' for every track).
    rel = intr[:, -1] - ego[-1]
    assert np.all(np.einsum("ij,ij->i", rel, (intr[:, -1] - intr[:, -2]) - (ego[-1] - ego[-2])) > 0)
    assert np.all(np.linalg.norm(rel, axis=1) > b.separation)
    assert {a.computed for a in ended["logs"]["plans"][-1]["alerts"]} == {"none"}
    # Classified as the reference, and as the cut of the reference flight.
    cut, end = classify_cut(ref, b.separation, ref["logs"]["over_time"])
    assert classification(ended) == cut and end == pytest.approx(t[-1])
    goal = replace(CHEAP, fly_to_goal=True)
    to_goal = run_encounter(sample_encounter(0, 0, b.separation, goal), goal, (b.data, b.directory), keep_logs=True)
    assert classify_cut(ref, b.separation, ref["logs"]["goal_time"]) == (classification(to_goal),
                                                                         to_goal["flight_time"])
    assert classification(to_goal) == classification(ended)
    # Not flown to the goal: no goal statistics; the reference has them.
    assert all(ended[c] == "" for c in COST_COLUMNS)
    assert to_goal["cost_closest_ratio"] != "" and to_goal["cost_goal_time"] != ""


@pytest.mark.slow
def test_a_fixed_slice_keeps_its_recorded_classification():
    """The first encounters of the recorded slice (seed 0 from index 0, the default realistic base,
    the campaign's settings), flown with the default rule, are classified as the recorded file
    (flown on to the goal) says. The whole slice is checked by `python -m reach_ca.campaign.slice
    --encounters N --check test/data/campaign_slice_seed0.csv` (docs/campaign.md)."""
    with open(SLICE, newline="") as fh:
        recorded = {int(r["index"]): {c: r[c] for c in CLASS_COLUMNS} for r in csv.DictReader(fh)}
    assert sorted(recorded) == list(range(len(recorded))) and len(recorded) >= 2
    s = CampaignSettings()
    b = _base_of(s, None)
    for i in (0, 1):
        row = run_encounter(sample_encounter(0, i, b.separation, s), s, (b.data, b.directory))
        assert row["error"] == ""
        assert classification(row) == recorded[i], i
